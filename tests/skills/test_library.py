import json

import pytest

from schemas.errors import SelfVlaError
from services.skills.library import SkillError, load_library, parse_skill, skill_to_json

from .factory import make_skill, skill_fields, waypoint


def _write(directory, name, fields):
    (directory / name).write_text(json.dumps(fields))


def test_valid_skill_properties():
    skill = make_skill()
    assert skill.waypoint_count == 8
    assert skill.release_index == 2  # the first opening action in the placement


def test_json_round_trip():
    skill = make_skill()
    assert parse_skill(skill_to_json(skill)) == skill


@pytest.mark.parametrize("overrides, fragment", [
    ({"pickup_index": 4}, "beyond"),
    ({"pickup_index": 0}, "no close action"),
    ({"relative": []}, "at least 1"),
    ({"absolute": []}, "at least 1"),
    ({"task": "gpu"}, "task"),
    ({"grasp_threshold_m": 0.0}, "greater than 0"),
    ({"drop_monitor_from": 0}, "Extra inputs"),
    ({"drop_monitor_until": 9}, "beyond"),
])
def test_invalid_skills_raise_typed_errors(overrides, fragment):
    with pytest.raises(SkillError, match=fragment) as info:
        make_skill(**overrides)
    assert isinstance(info.value, SelfVlaError)


def test_non_finite_numbers_are_rejected():
    fields = skill_fields()
    fields["relative"][0] = waypoint([float("nan"), 0, 0, 0, 0, 0])
    with pytest.raises(SkillError):
        make_skill(relative=fields["relative"])


def test_blend_must_be_zero_at_gripper_actions_and_segment_ends():
    fields = skill_fields()
    fields["relative"][1]["blend"] = 0.001  # the pick-up
    with pytest.raises(SkillError, match="relative waypoint 1: blend"):
        make_skill(relative=fields["relative"])
    fields = skill_fields()
    fields["absolute"][3]["blend"] = 0.001  # the last waypoint
    with pytest.raises(SkillError, match="absolute waypoint 3: blend"):
        make_skill(absolute=fields["absolute"])


def test_load_library(tmp_path):
    _write(tmp_path, "ram.json", skill_fields())
    _write(tmp_path, "cpu.json", skill_fields(name="cpu_extraction", task="cpu"))
    library = load_library(tmp_path)
    assert sorted(library) == ["cpu_extraction", "ram_removal"]


def test_a_bad_file_is_an_error_naming_it(tmp_path):
    _write(tmp_path, "good.json", skill_fields())
    (tmp_path / "broken.json").write_text("{not json")
    with pytest.raises(SkillError, match="broken.json"):
        load_library(tmp_path)


def test_duplicate_names_and_empty_libraries_are_errors(tmp_path):
    with pytest.raises(SkillError, match="no skill files"):
        load_library(tmp_path)
    with pytest.raises(SkillError, match="not found"):
        load_library(tmp_path / "missing")
    _write(tmp_path, "a.json", skill_fields())
    _write(tmp_path, "b.json", skill_fields())
    with pytest.raises(SkillError, match="b.json.*already defined"):
        load_library(tmp_path)


def test_unknown_fields_are_rejected(tmp_path):
    _write(tmp_path, "x.json", {**skill_fields(), "extra": 1})
    with pytest.raises(SkillError, match="x.json"):
        load_library(tmp_path)
