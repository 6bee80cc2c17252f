"""The shipped skill files are what `selfvla skills record` makes from the scripted operator (not typed
by hand), with the paper's waypoint counts."""

import json

import pytest

pytest.importorskip("mujoco")

from selfvla.skills_cli import LIBRARY, SKILLS, record  # noqa: E402
from services.skills.library import load_library  # noqa: E402


def test_library_loads_with_the_papers_waypoint_counts():
    library = load_library(LIBRARY)
    assert library["cpu_extraction"].waypoint_count == 23
    assert library["ram_removal"].waypoint_count == 8


@pytest.mark.parametrize("task", ["cpu", "ram"])
def test_shipped_file_equals_a_fresh_recording(tmp_path, task):
    fresh = record(task, "sim", str(tmp_path / f"{task}.json"))
    shipped = LIBRARY / f"{SKILLS[task].name}.json"
    assert json.loads(fresh.read_text()) == json.loads(shipped.read_text()), \
        f"{shipped.name} is stale: re-run `selfvla skills record --task {task}`"
