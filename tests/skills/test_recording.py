import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from geometry import pose as P
from services.skills.generation import full_path
from services.skills.library import SkillError, load_library
from services.skills.recording import RecordingConfig, SkillInfo, save_skill, simplify, skill_from_recording

START = np.array([0.45, 0.1, 0.25, np.pi, 0.0, 0.0])
DOWN = START[3:]
INFO = SkillInfo(name="ram_removal", description="Remove the RAM module", task="ram")


def _point(xyz, gripper=None, blend=0.002):
    return {"pose": np.array([*xyz, *DOWN]), "speed": 0.05, "accel": 0.5, "blend": blend, "gripper": gripper}


def _reference():
    """Descend, close, pull out, lift (extraction); above the tray, lower, release, retreat (placement)."""
    x, y, z = START[:3]
    return [_point((x, y, z - 0.05)), _point((x, y, z - 0.05), 1.0), _point((x, y, z - 0.02)),
            _point((x, y, z + 0.05)), _point((0.3, -0.3, 0.3)), _point((0.3, -0.3, 0.1)),
            _point((0.3, -0.3, 0.1), 0.0), _point((0.3, -0.3, 0.3))]


def test_recording_makes_relative_extraction_and_absolute_placement():
    points = _reference()
    skill = skill_from_recording(points, START, place_start=4, info=INFO)
    assert skill.pickup_index == 1 and len(skill.relative) == 4 and len(skill.absolute) == 4
    assert np.allclose(skill.relative[0].pose, [0, 0, 0.05, 0, 0, 0], atol=1e-12)  # tool z points down
    assert np.allclose(skill.absolute[0].pose, points[4]["pose"])


def test_replaying_from_the_recording_start_reproduces_the_recorded_poses():
    points = _reference()
    skill = skill_from_recording(points, START, place_start=4, info=INFO)
    sent = [np.array(w.pose) for s in full_path(skill, START) for w in s.waypoints]
    for pose, point in zip(sent, points, strict=True):
        assert np.allclose(pose[:3], point["pose"][:3], atol=1e-12)


def test_blend_is_forced_to_zero_at_gripper_events_and_segment_ends():
    skill = skill_from_recording(_reference(), START, place_start=4, info=INFO)
    assert [w.blend for w in skill.relative] == [0.002, 0.0, 0.002, 0.0]
    assert [w.blend for w in skill.absolute] == [0.002, 0.002, 0.0, 0.0]


def test_explicit_pickup_and_bad_splits():
    points = _reference()
    with pytest.raises(SkillError, match="no close action"):
        skill_from_recording(points, START, place_start=4, info=INFO, pickup_index=2)
    with pytest.raises(SkillError, match="place_start"):
        skill_from_recording(points, START, place_start=0, info=INFO)
    with pytest.raises(SkillError, match="no close action to pick up"):
        skill_from_recording(points[2:], START, place_start=2, info=INFO)


def test_simplification_drops_collinear_points_and_keeps_gripper_events():
    x, y, z = START[:3]
    dense = [_point((x, y, z - 0.05 * s)) for s in np.linspace(0.0, 1.0, 21)]
    dense.append(_point((x, y, z - 0.05), 1.0))
    dense += [_point((x, y, z - 0.05 + 0.1 * s)) for s in np.linspace(0.05, 1.0, 20)]
    dense += _reference()[4:]
    config = RecordingConfig(simplify=True)
    skill = skill_from_recording(dense, START, place_start=42, info=INFO, config=config)
    assert len(skill.relative) == 3  # start, close (where the descent ends), end of lift
    assert skill.relative[skill.pickup_index].gripper == 1.0
    assert [w.gripper for w in skill.absolute] == [None, 0.0, None]  # "lower" is where "release" is


@settings(max_examples=100, deadline=None)
@given(st.lists(st.tuples(*[st.floats(-0.3, 0.3)] * 3), min_size=3, max_size=30),
       st.floats(0.0005, 0.01))
def test_every_dropped_point_lies_within_tolerance_of_the_kept_path(xyz, tolerance):
    poses = np.array([[*p, *DOWN] for p in xyz])
    kept = simplify(poses, {len(poses) // 2}, tolerance, 0.01)
    assert {0, len(poses) // 2, len(poses) - 1} <= set(kept)
    for a, b in zip(kept, kept[1:], strict=False):
        for i in range(a + 1, b):
            assert _distance_to_segment(poses[i][:3], poses[a][:3], poses[b][:3]) <= tolerance + 1e-12


def _distance_to_segment(x, a, b):
    ab = b - a
    s = 0.0 if ab @ ab == 0 else np.clip((x - a) @ ab / (ab @ ab), 0.0, 1.0)
    return float(np.linalg.norm(x - (a + s * ab)))


def test_save_and_load(tmp_path):
    skill = skill_from_recording(_reference(), START, place_start=4, info=INFO)
    path = save_skill(skill, tmp_path / "lib" / "ram_removal.json")
    assert path.read_text().startswith("{\n  ")
    assert load_library(tmp_path / "lib") == {"ram_removal": skill}


def test_relative_poses_use_the_pose_algebra():
    points = _reference()
    skill = skill_from_recording(points, START, place_start=4, info=INFO)
    for w, p in zip(skill.relative, points, strict=False):
        assert np.allclose(w.pose, P.relative(START, p["pose"]))
