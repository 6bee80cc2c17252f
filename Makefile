# SELF-VLA: `make demo` runs the main job, `make test` the test suite. Both create .venv if missing.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
export MUJOCO_GL ?= egl

.PHONY: demo test install clean bench

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --upgrade pip >/dev/null
	# CPU build of torch from this machine's disk first, so the project's torch range is already met.
	$(BIN)/python -m pip install torch==2.13.0
	$(BIN)/python -m pip install -e .
	touch $(STAMP)

install: $(STAMP)

demo: $(STAMP)
	$(BIN)/selfvla demo

test: $(STAMP)
	$(BIN)/python -m pytest -q -n 2

bench: $(STAMP)
	$(BIN)/selfvla bench codec
	$(BIN)/selfvla bench bus

clean:
	rm -rf $(VENV) run *.egg-info
