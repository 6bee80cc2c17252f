"""Grasp holding through the skill's accelerations, and the physical perturbations."""

import numpy as np
import pytest

from geometry import pose as P
from services.robot_bridge.sim import placements as PL

from .driver import move_linear, run_skill
from .episodes import approach, resolved_waypoints

SLIP_LIMIT = 1e-3  # m
HOLD_MOVES = ((0.5, 0.2), (1.0, 0.4), (3.0, 0.6))  # (accel m/s^2, speed m/s)
TRAVEL = 0.12  # m, length of each back-and-forth move


def _pick(cell, task: str, placement) -> None:
    cell.reset(task, placement)
    start = cell.pregrasp_pose()
    approach(cell, start)
    wps, pick, _ = resolved_waypoints(cell, placement, start)
    run_skill(cell, wps, 0, pick + 2)  # through the pick-up and the lift to transit height


def _in_tool(cell) -> np.ndarray:
    return P.relative(cell.tcp_pose(), cell.truth()["component_pose"])


@pytest.mark.parametrize("task", ["cpu", "ram"])
def test_grasp_holds_through_accelerations(cell, task):
    _pick(cell, task, PL.paper8()[3])
    assert cell.truth()["component_held"] and cell.object_detected()
    before = _in_tool(cell)
    home = cell.tcp_pose()
    for accel, speed in HOLD_MOVES:
        for dx in (TRAVEL, 0.0):
            target = home.copy()
            target[0] += dx
            target[1] -= dx / 2
            move_linear(cell, target, speed, accel)
    after = _in_tool(cell)
    assert np.linalg.norm(after[:3] - before[:3]) < SLIP_LIMIT
    assert cell.truth()["component_held"]


@pytest.mark.parametrize("task", ["cpu", "ram"])
def test_knock_out_makes_the_component_leave_the_gripper(cell, task):
    _pick(cell, task, PL.paper8()[1])
    assert cell.object_detected()
    cell.knock_out()
    cell.step(int(1.0 / cell.config.timestep))
    assert not cell.truth()["component_held"]
    assert not cell.object_detected()
    assert cell.gripper_width() < cell.config.gripper_empty_width


@pytest.mark.parametrize("task", ["cpu", "ram"])
def test_induced_grasp_failure_drops_the_component_at_pick_up(cell, task):
    cell.reset(task, PL.paper8()[2])
    cell.induce_grasp_failure()
    start = cell.pregrasp_pose()
    approach(cell, start)
    wps, pick, _ = resolved_waypoints(cell, cell.placement, start)
    # CPU: the pusher close at waypoint 0 is also a close; the failure fires when the CPU leaves its seat.
    run_skill(cell, wps, 0, pick + 2)
    assert not cell.truth()["component_held"]
    assert not cell.object_detected()
