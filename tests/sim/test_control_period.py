"""The bridge's control period in the simulation: each period runs whole 2 ms physics steps, the joint
servo moving its reference on from the period's target at the target's joint velocity in between, so the
arm follows a 4 ms setpoint stream (the UR5e config's 250 Hz) as it follows one setpoint per physics step."""

import numpy as np
import pytest

from services.robot_bridge.sim import placements as PL
from services.robot_bridge.sim.errors import SimError

SPEED = 0.1  # m/s along x, then held
MOVE_S = 0.5


def _stream_a_line(cell, period_s: float) -> tuple[np.ndarray, np.ndarray]:
    """TCP positions (N, 3) after each period of a streamed straight line, and the commanded ones."""
    cell.reset("ram", PL.paper8()[0])
    cell.set_control_period(period_s)
    start = cell.tcp_pose()
    reached, commanded = [], []
    for k in range(int(round(MOVE_S / period_s))):
        target = start.copy()
        target[0] += SPEED * (k + 1) * period_s  # the setpoint one period ahead, as the executor sends it
        assert cell.set_tcp_target(target, np.array([SPEED, 0.0, 0.0, 0.0, 0.0, 0.0]))
        cell.step()
        reached.append(cell.tcp_pose()[:3])
        commanded.append(target[:3])
    return np.array(reached), np.array(commanded)


def test_a_4_ms_setpoint_stream_is_followed_as_a_2_ms_one(cell):
    try:
        fine, fine_cmd = _stream_a_line(cell, 0.002)
        coarse, coarse_cmd = _stream_a_line(cell, 0.004)
    finally:
        cell.set_control_period(cell.config.timestep)
    # at the same instants (every 4 ms) the arm is where the 2 ms stream put it (the same reference at every
    # physics step), and on the line
    np.testing.assert_allclose(coarse, fine[1::2], atol=5e-5)
    lag = np.linalg.norm(coarse - coarse_cmd, axis=1)
    assert lag[len(lag) // 2:].max() < 2e-4  # the servo's tracking lag at 0.1 m/s (0.05 mm), not a 4 ms stair
    off_line = np.abs(coarse[:, 1:] - coarse_cmd[:, 1:])
    assert off_line.max() < 1e-4


def test_a_control_period_is_whole_physics_steps(cell):
    with pytest.raises(SimError):
        cell.set_control_period(0.003)
    with pytest.raises(SimError):
        cell.set_control_period(0.0)
