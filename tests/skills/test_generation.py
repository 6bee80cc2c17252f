import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from geometry import pose as P
from services.skills.generation import full_path, remaining_path

from .factory import make_skill, skill_fields, waypoint

coordinate = st.floats(-0.8, 0.8, allow_nan=False)
angle_component = st.floats(-1.8, 1.8, allow_nan=False)
tcp_poses = st.tuples(coordinate, coordinate, st.floats(0.0, 0.8), angle_component, angle_component,
                      angle_component).map(np.array)
relative_poses = st.tuples(*[st.floats(-0.1, 0.1)] * 3, *[st.floats(-1.0, 1.0)] * 3).map(np.array)


def _poses(segments):
    return [np.array(w.pose) for s in segments for w in s.waypoints]


def _same_pose(a, b, tol=1e-9):
    return np.allclose(a[:3], b[:3], atol=tol) and P.rotation_angle(P.orientation_error(a, b)) < 1e-8


def test_segments_split_at_the_pickup():
    segments = full_path(make_skill(), np.array([0.4, 0.0, 0.2, 3.14159, 0, 0]))
    assert [s.phase for s in segments] == ["pick", "lift", "place"]
    assert [len(s.waypoints) for s in segments] == [2, 2, 4]
    assert [s.first_index for s in segments] == [0, 2, 4]
    assert segments[0].waypoints[-1].gripper == 1.0
    assert all(s.waypoints[-1].blend == 0.0 for s in segments)


def test_no_lift_segment_when_the_pickup_is_the_last_relative_waypoint():
    fields = skill_fields()
    skill = make_skill(relative=fields["relative"][:2])
    assert [s.phase for s in full_path(skill, np.zeros(6))] == ["pick", "place"]


@settings(max_examples=200, deadline=None)
@given(tcp_poses, relative_poses)
def test_resolved_waypoints_expressed_back_in_the_tcp_frame_are_the_recorded_ones(tcp, rel):
    skill = make_skill(relative=[waypoint(rel), waypoint(rel, gripper=1.0)])
    resolved = _poses(full_path(skill, tcp))[:2]
    for pose in resolved:
        assert _same_pose(P.relative(tcp, pose), rel, tol=1e-9)


@settings(max_examples=100, deadline=None)
@given(tcp_poses, tcp_poses)
def test_absolute_waypoints_do_not_depend_on_the_start_pose(a, b):
    skill = make_skill()
    place_a, place_b = full_path(skill, a)[-1], full_path(skill, b)[-1]
    assert place_a == place_b
    assert [w.pose for w in place_a.waypoints] == [list(w.pose) for w in skill.absolute]


@settings(max_examples=100, deadline=None)
@given(tcp_poses)
def test_resume_path_is_the_tail_of_the_full_path(tcp):
    skill = make_skill()
    assert remaining_path(skill) == full_path(skill, tcp)[-1:]


@settings(max_examples=100, deadline=None)
@given(tcp_poses)
def test_motion_parameters_are_carried_over(tcp):
    skill = make_skill()
    recorded = [*skill.relative, *skill.absolute]
    sent = [w for s in full_path(skill, tcp) for w in s.waypoints]
    assert [(w.speed, w.accel, w.blend, w.gripper) for w in sent] == \
        [(w.speed, w.accel, w.blend, w.gripper) for w in recorded]
