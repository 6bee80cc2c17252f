"""Servo chunks: summed deltas, limits, continuity across chunks, resync, gripper, validation."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from geometry import pose as P
from services.robot_bridge.motion import InvalidChunk, MotionExecutor, MotionLimits, MotionState
from tests.robot_bridge.recording import run, same_pose

LIMITS = MotionLimits()
START = np.array([0.4, 0.0, 0.3, np.pi, 0.0, 0.0])
STEP = 0.1  # s, a 10 Hz policy


def chunks(n_max=6):
    step = st.tuples(*[st.floats(-0.008, 0.008)] * 3, *[st.floats(-0.05, 0.05)] * 3)
    return st.lists(step, min_size=1, max_size=n_max).map(np.array)


def summed(start, deltas):
    pose = start
    for d in deltas:
        pose = P.apply_delta(pose, d)
    return pose


def executor():
    ex = MotionExecutor(LIMITS)
    ex.reset(START)
    return ex


@given(chunks())
@settings(max_examples=40, deadline=None)
def test_chunk_ends_at_summed_delta_within_limits(deltas):
    ex = executor()
    ex.start_servo(deltas, np.zeros(len(deltas)), STEP, START)
    rec = run(ex)
    assert same_pose(rec.poses[-1], summed(START, deltas), tol=1e-9)
    v, a, j = rec.linear_derivatives()
    assert v.max() <= LIMITS.max_linear_speed * (1 + 1e-6)
    assert a.max() <= LIMITS.max_linear_accel * (1 + 1e-6)
    assert j.max() <= LIMITS.max_linear_jerk * (1 + 1e-3)
    assert rec.angular_speeds().max() <= LIMITS.max_angular_speed * 1.01  # log-chart approximation


@given(chunks(), chunks(), st.integers(1, 3))
@settings(max_examples=40, deadline=None)
def test_next_chunk_continues_from_reference_with_continuous_velocity(first, second, steps_done):
    ex = executor()
    ex.start_servo(first, np.zeros(len(first)), STEP, START)
    rec = run(ex, ticks=round(steps_done * STEP / ex.dt))
    ex.start_servo(second, np.zeros(len(second)), STEP, rec.poses[-1])
    rec = run(ex, rec)
    reference = summed(START, first[:steps_done])
    assert same_pose(rec.poses[-1], summed(reference, second), tol=1e-6)
    _, a, _ = rec.linear_derivatives()
    assert a.max() <= LIMITS.max_linear_accel * (1 + 1e-6)  # bounded accel: velocity never jumps


def test_large_tracking_error_resyncs_to_measured():
    ex = executor()
    measured = START + [0.05, 0, 0, 0, 0, 0]
    deltas = np.array([[0.0, 0.0, 0.005, 0.0, 0.0, 0.0]])
    ex.start_servo(deltas, [0.0], STEP, measured)
    assert same_pose(run(ex).poses[-1], summed(measured, deltas))


def test_gripper_commands_issued_when_they_change():
    ex = executor()
    ex.start_servo(np.zeros((4, 6)), [0.0, 0.0, 1.0, 1.0], STEP, START)
    events = run(ex).gripper_events()
    assert [g for _, g in events] == [0.0, 1.0]
    assert events[1][0] == pytest.approx(2 * STEP / ex.dt, abs=1)


def test_servo_state_and_watchdog_flag():
    ex = executor()
    ex.start_servo(np.zeros((2, 6)), [0.0, 0.0], STEP, START)
    assert ex.state is MotionState.SERVO and ex.servo_active
    run(ex)
    assert ex.state is MotionState.IDLE and not ex.servo_active


@pytest.mark.parametrize("deltas, gripper, step_dt", [
    (np.zeros((3, 5)), np.zeros(3), STEP),
    (np.zeros((3, 6)), np.zeros(2), STEP),
    (np.zeros((0, 6)), np.zeros(0), STEP),
    (np.full((1, 6), np.nan), np.zeros(1), STEP),
    (np.zeros((1, 6)), np.array([1.2]), STEP),
    (np.zeros((1, 6)), np.zeros(1), 0.0),
    (np.zeros((1, 6)), np.zeros(1), 5.0),
    (np.array([[0.5, 0, 0, 0, 0, 0]]), np.zeros(1), STEP),
    (np.array([[0, 0, 0, 1.0, 0, 0]]), np.zeros(1), STEP),
])
def test_invalid_chunks_are_rejected(deltas, gripper, step_dt):
    with pytest.raises(InvalidChunk):
        executor().start_servo(deltas, gripper, step_dt, START)
