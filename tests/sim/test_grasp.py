"""Grasp holding through the skill's accelerations, and the physical perturbations."""

import numpy as np
import pytest

from geometry import pose as P
from services.robot_bridge.motion import MotionLimits
from services.robot_bridge.sim import placements as PL

from .episodes import approach, resolved_waypoints
from .executor import Executor

SLIP_LIMIT = 1e-3  # m
HOLD_MOVES = ((0.5, 0.2), (1.0, 0.4), (3.0, 0.6))  # (accel m/s^2, speed m/s)
TRAVEL = 0.12  # m, length of each back-and-forth move
# The moves go faster than the bridge's speed cap (0.25 m/s): under the executor's jerk limit
# (15 m/s^3) a 0.13 m move at 0.25 m/s peaks at 1.9 m/s^2 whatever its accel, below the skill's
# 2 m/s^2. At the moves' own speeds the hardest one peaks at ~2.5 m/s^2 (the 3 m/s^2 of the waypoint
# would need 0.24 m of travel), so the grasp is tried beyond anything a path or servo chunk can ask.
HOLD_LIMITS = MotionLimits(max_linear_speed=max(speed for _, speed in HOLD_MOVES))
SKILL_MAX_ACCEL = 2.0  # m/s^2, the reference skills' highest waypoint accel (the transport)


def _pick(cell, task: str, placement, limits: MotionLimits | None = None) -> Executor:
    cell.reset(task, placement)
    ex = Executor(cell, limits)
    start = cell.pregrasp_pose()
    assert approach(ex, start).state == "done"
    wps, pick, _ = resolved_waypoints(cell, placement, start)
    ex.run(wps[: pick + 2])  # through the pick-up and the lift to transit height
    return ex


def _in_tool(cell) -> np.ndarray:
    return P.relative(cell.tcp_pose(), cell.truth()["component_pose"])


@pytest.mark.parametrize("task", ["cpu", "ram"])
def test_grasp_holds_through_accelerations(cell, task):
    ex = _pick(cell, task, PL.paper8()[3], HOLD_LIMITS)
    assert cell.truth()["component_held"] and cell.object_detected()
    before = _in_tool(cell)
    home = cell.tcp_pose()
    setpoints = []

    def record(_):
        setpoints.append(ex.commanded_pose()[:3])

    for accel, speed in HOLD_MOVES:
        for dx in (TRAVEL, 0.0):
            target = home.copy()
            target[0] += dx
            target[1] -= dx / 2
            assert ex.move(target, speed, accel, on_step=record).state == "done"
    after = _in_tool(cell)
    assert np.linalg.norm(after[:3] - before[:3]) < SLIP_LIMIT
    assert cell.truth()["component_held"]
    accel = np.linalg.norm(np.diff(np.asarray(setpoints), 2, axis=0), axis=1) / ex.dt**2
    assert accel.max() > SKILL_MAX_ACCEL  # the test shook the part harder than the skill does


@pytest.mark.parametrize("task", ["cpu", "ram"])
def test_knock_out_makes_the_component_leave_the_gripper(cell, task):
    ex = _pick(cell, task, PL.paper8()[1])
    assert cell.object_detected()
    cell.knock_out()
    ex.hold(1.0)
    assert not cell.truth()["component_held"]
    assert not cell.object_detected()
    assert cell.gripper_width() < cell.config.gripper_empty_width


@pytest.mark.parametrize("task", ["cpu", "ram"])
def test_induced_grasp_failure_drops_the_component_at_pick_up(cell, task):
    cell.reset(task, PL.paper8()[2])
    ex = Executor(cell)
    cell.induce_grasp_failure()
    start = cell.pregrasp_pose()
    approach(ex, start)
    wps, pick, _ = resolved_waypoints(cell, cell.placement, start)
    # CPU: the pusher close at waypoint 0 is also a close; the failure fires when the CPU leaves its seat.
    ex.run(wps[: pick + 2])
    assert not cell.truth()["component_held"]
    assert not cell.object_detected()
