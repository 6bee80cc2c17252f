"""Controlled stop and estop, and switching between commands."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from geometry import pose as P
from services.robot_bridge.motion import MotionExecutor, MotionLimits, MotionState, PathWaypoint
from services.robot_bridge.motion.timing import change_distance
from tests.robot_bridge.recording import run, same_pose

LIMITS = MotionLimits()
START = np.array([0.4, 0.0, 0.3, np.pi, 0.0, 0.0])
GOAL = START + [0.2, 0.05, -0.05, 0, 0, 0]


def moving_path(ticks: int, speed=0.2, accel=1.0):
    ex = MotionExecutor(LIMITS)
    ex.reset(START)
    ex.start_path([PathWaypoint(GOAL, speed, accel)], START)
    return ex, run(ex, ticks=ticks)


def stopping_distance_bound(v: float, a0: float, amax: float, jmax: float) -> float:
    ramp = abs(a0) / jmax  # time to bring the acceleration back to zero
    v_peak = v + a0 * a0 / (2.0 * jmax)
    return v_peak * ramp + change_distance(v_peak, 0.0, amax, jmax)


@given(st.integers(5, 600))
@settings(max_examples=30, deadline=None)
def test_controlled_stop_halts_within_stopping_distance(ticks):
    ex, before = moving_path(ticks)
    p = before.poses[-3:, :3]  # (3, 3) last positions: the acceleration at the stop command
    accel = np.linalg.norm(p[2] - 2 * p[1] + p[0]) / ex.dt**2 + 2 * LIMITS.max_linear_jerk * ex.dt
    speed = float(np.linalg.norm(before.velocities[-1][:3]))
    ex.stop(controlled=True)
    after = run(ex)
    travelled = np.sum(np.linalg.norm(np.diff(after.poses[:, :3], axis=0), axis=1))
    travelled += np.linalg.norm(after.poses[0, :3] - before.poses[-1, :3])
    assert travelled <= stopping_distance_bound(speed, accel, 1.0, LIMITS.max_linear_jerk) + 1e-6
    assert np.all(after.velocities[-1] == 0.0) and ex.state is MotionState.IDLE
    _, a_stop, j_stop = after.linear_derivatives()
    assert a_stop.max() <= 1.0 * (1 + 1e-6) and j_stop.max() <= LIMITS.max_linear_jerk * (1 + 1e-3)
    direction = (GOAL - START)[:3] / np.linalg.norm((GOAL - START)[:3])
    offsets = after.poses[:, :3] - START[:3]
    assert np.allclose(offsets - np.outer(offsets @ direction, direction), 0.0, atol=1e-12)  # on the path


def test_estop_holds_at_once_and_stays():
    ex, before = moving_path(200)
    ex.stop(controlled=False)
    held = [ex.tick() for _ in range(50)]
    assert all(same_pose(s.pose, before.poses[-1], 0.0) and not s.velocity.any() for s in held)
    assert ex.state is MotionState.IDLE and not held[-1].active


def test_controlled_stop_of_servo():
    ex = MotionExecutor(LIMITS)
    ex.reset(START)
    ex.start_servo(np.tile([0.008, 0, 0, 0, 0, 0], (5, 1)), np.zeros(5), 0.1, START)
    run(ex, ticks=100)
    ex.stop(controlled=True)
    assert ex.state is MotionState.STOPPING
    after = run(ex)
    _, a, _ = after.linear_derivatives()
    assert a.max() <= LIMITS.max_linear_accel * (1 + 1e-6)
    assert not after.velocities[-1].any() and ex.state is MotionState.IDLE


def test_path_while_moving_stops_first_then_runs():
    ex, before = moving_path(300)
    ex.start_path([PathWaypoint(START, 0.2, 1.0)], before.poses[-1])
    assert ex.state is MotionState.STOPPING
    after = run(ex)
    assert same_pose(after.poses[-1], START)
    _, a, _ = after.linear_derivatives()
    assert a.max() <= 1.0 * (1 + 1e-6)


def test_servo_takes_over_a_moving_path_smoothly():
    ex, before = moving_path(300)
    ex.start_servo(np.zeros((2, 6)), np.zeros(2), 0.1, before.poses[-1])
    after = run(ex, before)
    v, _, _ = after.linear_derivatives()
    assert np.abs(np.diff(v[:-3])).max() <= LIMITS.max_linear_accel * ex.dt * (1 + 1e-3) * 2
    assert ex.state is MotionState.IDLE


def test_no_motion_after_stop_until_new_command():
    ex, before = moving_path(100)
    ex.stop(controlled=True)
    run(ex)
    rest = ex.tick().pose
    assert all(same_pose(ex.tick().pose, rest, 0.0) for _ in range(20))
    ex.start_path([PathWaypoint(START, 0.2, 1.0)], rest)
    assert same_pose(run(ex).poses[-1], START)


def test_path_orientation_turns_about_base_axes():
    goal = P.apply_delta(START, [0.05, 0, 0, 0.3, 0, 0])
    ex = MotionExecutor(LIMITS)
    ex.reset(START)
    ex.start_path([PathWaypoint(goal, 0.1, 1.0)], START)
    rec = run(ex)
    mid = rec.poses[len(rec.poses) // 2]
    axis = P.orientation_error(START, mid)
    assert np.allclose(axis / np.linalg.norm(axis), [1, 0, 0], atol=1e-9)
