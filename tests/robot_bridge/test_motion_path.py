"""Blended paths: limits, geometry at waypoints, gripper actions, validation."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from geometry import pose as P
from services.robot_bridge.motion import InvalidPath, MotionExecutor, MotionLimits, MotionState, PathWaypoint
from tests.robot_bridge.recording import run, same_pose

LIMITS = MotionLimits()
START = np.array([0.4, 0.0, 0.3, np.pi, 0.0, 0.0])
TOL = 1e-6  # relative tolerance on finite-difference checks


def waypoint_strategy():
    offset = st.tuples(*[st.floats(-0.08, 0.08)] * 3, *[st.floats(-0.4, 0.4)] * 3).map(np.array)
    return st.builds(
        lambda off, speed, accel, blend, grip: (off, speed, accel, blend, grip),
        offset, st.floats(0.02, 0.25), st.floats(0.2, 1.5),
        st.one_of(st.just(0.0), st.floats(0.0005, 0.03)), st.one_of(st.none(), st.floats(0.0, 1.0)),
    )


def make_path(raw) -> list[PathWaypoint]:
    pose, out = START, []
    for off, speed, accel, blend, grip in raw:
        pose = P.apply_delta(pose, off)
        out.append(PathWaypoint(pose, speed, accel, blend, grip))
    return out


def execute(waypoints):
    ex = MotionExecutor(LIMITS)
    ex.reset(START)
    ex.start_path(waypoints, START)
    return run(ex)


@given(st.lists(waypoint_strategy(), min_size=1, max_size=5))
@settings(max_examples=40, deadline=None)
def test_path_respects_limits(raw):
    wps = make_path(raw)
    rec = execute(wps)
    v, a, j = rec.linear_derivatives()
    assert v.max() <= max(w.speed for w in wps) * (1 + TOL) + 1e-9
    assert a.max() <= max(w.accel for w in wps) * (1 + TOL) + 1e-6
    assert j.max() <= LIMITS.max_linear_jerk * (1 + 1e-3) + 1e-3
    assert rec.angular_speeds().max() <= LIMITS.max_angular_speed * (1 + 1e-6) + 1e-6


@given(st.lists(waypoint_strategy(), min_size=1, max_size=5))
@settings(max_examples=40, deadline=None)
def test_path_geometry_at_waypoints(raw):
    wps = make_path(raw)
    rec = execute(wps)
    poses = rec.poses
    assert same_pose(poses[-1], wps[-1].pose)
    for w in wps[:-1]:
        gaps = np.linalg.norm(poses[:, :3] - w.pose[:3], axis=1)
        if w.is_stop:
            assert any(same_pose(p, w.pose) for p in poses[gaps < 1e-9])
        else:
            assert gaps.min() <= w.blend + w.speed * rec.dt


@given(st.lists(waypoint_strategy(), min_size=1, max_size=5))
@settings(max_examples=40, deadline=None)
def test_gripper_actions_at_their_waypoints_in_order(raw):
    wps = make_path(raw)
    rec = execute(wps)
    events = rec.gripper_events()
    expected = [w for w in wps if w.gripper is not None]
    assert [g for _, g in events] == [w.gripper for w in expected]
    for (i, _), w in zip(events, expected, strict=True):
        assert same_pose(rec.setpoints[i].pose, w.pose)
        assert np.all(rec.setpoints[i].velocity == 0.0)


def test_waits_for_gripper_settle_then_continues():
    wps = [PathWaypoint(START + [0.05, 0, 0, 0, 0, 0], 0.1, 1.0, gripper=1.0), PathWaypoint(START, 0.1, 1.0)]
    ex = MotionExecutor(LIMITS)
    ex.reset(START)
    ex.start_path(wps, START)
    rec = run(ex, settle_gripper=False, ticks=5000)
    assert ex.state is MotionState.WAITING_GRIPPER and rec.setpoints[-1].active
    held = rec.poses[-1]
    assert same_pose(ex.tick().pose, held)
    ex.gripper_settled()
    rest = run(ex)
    assert same_pose(rest.poses[-1], START) and ex.state is MotionState.IDLE


def test_gripper_dwell_continues_without_settle_report():
    limits = MotionLimits(gripper_dwell=0.1)
    ex = MotionExecutor(limits)
    ex.reset(START)
    ex.start_path([PathWaypoint(START + [0.02, 0, 0, 0, 0, 0], 0.1, 1.0, gripper=0.0),
                   PathWaypoint(START, 0.1, 1.0)], START)
    rec = run(ex, settle_gripper=False)
    assert same_pose(rec.poses[-1], START)


def test_blend_keeps_speed_through_corner():
    corner = START + [0.1, 0, 0, 0, 0, 0]
    wps = [PathWaypoint(corner, 0.1, 1.0, blend=0.02), PathWaypoint(corner + [0, 0.1, 0, 0, 0, 0], 0.1, 1.0)]
    rec = execute(wps)
    v, _, _ = rec.linear_derivatives()
    near = np.linalg.norm(rec.poses[1:, :3] - corner[:3], axis=1) < 0.02
    assert v[: len(near)][near].min() > 0.02


def test_waypoint_progress_is_monotone_and_complete():
    wps = [PathWaypoint(START + [0.03 * k, 0, 0, 0, 0, 0], 0.1, 1.0, blend=0.005) for k in range(1, 5)]
    rec = execute(wps)
    index = [s.waypoint_index for s in rec.setpoints]
    assert index == sorted(index) and index[-1] == len(wps) - 1
    assert rec.setpoints[-1].progress == pytest.approx(1.0)


def test_pure_rotation_uses_rotation_radius():
    turned = P.apply_delta(START, [0, 0, 0, 0, 0, 0.6])
    rec = execute([PathWaypoint(turned, 0.05, 1.0)])
    assert same_pose(rec.poses[-1], turned)
    assert rec.angular_speeds().max() <= 0.05 / LIMITS.rotation_radius * (1 + 1e-6)
    assert np.abs(rec.poses[:, :3] - START[:3]).max() < 1e-12


def test_duplicates_are_merged_and_keep_their_gripper_action():
    a = START + [0.05, 0, 0, 0, 0, 0]
    wps = [PathWaypoint(START, 0.1, 1.0), PathWaypoint(a, 0.1, 1.0, 0.01), PathWaypoint(a, 0.1, 1.0, gripper=1.0),
           PathWaypoint(START, 0.1, 1.0)]
    rec = execute(wps)
    assert [g for _, g in rec.gripper_events()] == [1.0]
    assert same_pose(rec.poses[-1], START) and rec.setpoints[-1].waypoint_index == 3


def test_path_to_where_we_are_finishes_at_once():
    rec = execute([PathWaypoint(START, 0.1, 1.0)])
    assert len(rec.setpoints) <= 2 and same_pose(rec.poses[-1], START)


@pytest.mark.parametrize("kwargs", [
    dict(pose=[np.nan] * 6, speed=0.1, accel=1.0),
    dict(pose=[0.0] * 5, speed=0.1, accel=1.0),
    dict(pose=[0.0] * 6, speed=-0.1, accel=1.0),
    dict(pose=[0.0] * 6, speed=0.1, accel=0.0),
    dict(pose=[0.0] * 6, speed=0.1, accel=1.0, blend=-0.01),
    dict(pose=[0.0] * 6, speed=0.1, accel=1.0, blend=np.inf),
    dict(pose=[0.0] * 6, speed=0.1, accel=1.0, gripper=1.5),
])
def test_invalid_waypoints_are_rejected(kwargs):
    with pytest.raises(InvalidPath):
        PathWaypoint(**kwargs)


def test_empty_path_is_rejected():
    ex = MotionExecutor(LIMITS)
    with pytest.raises(InvalidPath):
        ex.start_path([], START)
    with pytest.raises(ValueError):  # every motion error is also a ValueError
        ex.start_path([{"pose": START}], START)
