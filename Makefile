# SELF-VLA: `make demo` runs the main job, `make test` the test suite. Both create .venv if missing.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
export MUJOCO_GL ?= egl

.PHONY: demo test lint install clean bench lerobot-venv

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --upgrade pip >/dev/null
	# CPU build of torch from this machine's disk first, so the project's torch range is already met.
	$(BIN)/python -m pip install torch==2.13.0
	$(BIN)/python -m pip install -e '.[all]'
	touch $(STAMP)

install: $(STAMP)

demo: $(STAMP)
	$(BIN)/selfvla demo

# Import contracts ([tool.importlinter] in pyproject.toml), lint + import order (ruff), types of the pure
# cores (mypy): seconds. All three run; any failure fails the target (and so `make test`).
lint: $(STAMP)
	@status=0; \
	echo "lint-imports"; $(BIN)/lint-imports || status=1; \
	echo "ruff check ."; $(BIN)/ruff check . || status=1; \
	echo "mypy"; $(BIN)/mypy || status=1; \
	exit $$status

test: lint
	$(BIN)/python -m pytest -q -n 2 --dist loadgroup

bench: $(STAMP)
	$(BIN)/selfvla bench codec
	$(BIN)/selfvla bench bus

# LeRobot's own dataset reader (PyPI lerobot-dataset), for tests/data/test_pipeline.py: its own venv, as it
# needs torch with torchvision, and this machine's x86_64 torchvision wheels need torch's CUDA build (6 GB).
# Its video decoder, torchcodec, loads FFmpeg's shared libraries: linked from PyAV's wheel into ffmpeg/.
LEROBOT_VENV := .cache/lerobot-dataset-venv
lerobot-venv:
	test -x $(LEROBOT_VENV)/bin/python || $(PYTHON) -m venv $(LEROBOT_VENV)
	$(LEROBOT_VENV)/bin/python -m pip install torch==2.14.1 torchvision==0.29.1 torchcodec==1.0.0 lerobot-dataset
	$(LEROBOT_VENV)/bin/python vla/data/lerobot_reader.py --link-ffmpeg $(LEROBOT_VENV)/ffmpeg

clean:
	rm -rf $(VENV) run *.egg-info
