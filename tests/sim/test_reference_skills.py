"""The reference skills succeed from the nominal pre-grasp on the paper's placements and on held-out
ones, and fail *physically* when started off the pre-grasp or when a step is skipped."""

import pytest

from services.robot_bridge.sim import placements as PL
from services.robot_bridge.sim.tasks.ram import TOWER_HALF_WIDTH

from .episodes import approach, episode, offset_pose, resolved_waypoints, run_episode
from .executor import Executor

MM = 1e-3
CI_TEST_PLACEMENTS = 3  # the benchmark script runs 20


def _success(truth: dict) -> bool:
    return truth["component_placed"] and truth["component_out_of_seat"] and not truth["component_held"]


@pytest.mark.parametrize("index", range(8))
def test_ram_paper8(cell, index):
    truth, path = episode(cell, "ram", PL.paper8()[index])
    assert path.state == "done", path
    assert _success(truth), truth
    assert cell.warnings() == {}


@pytest.mark.parametrize("index", range(8))
def test_cpu_paper8(cell, index):
    truth, path = episode(cell, "cpu", PL.paper8()[index])
    assert path.state == "done", path
    assert truth["lever_unlocked"] and truth["bracket_open"], truth
    assert _success(truth), truth
    assert cell.warnings() == {}


@pytest.mark.parametrize("task", ["cpu", "ram"])
@pytest.mark.parametrize("seed", range(CI_TEST_PLACEMENTS))
def test_held_out_placements(cell, task, seed):
    placement = PL.sample("test", seed)
    assert PL.split_of(placement) == "test"
    truth, path = episode(cell, task, placement)
    assert path.state == "done", path
    assert _success(truth), truth


@pytest.mark.parametrize("dx, dy", [(10 * MM, 0.0), (0.0, 10 * MM)])
def test_cpu_fails_from_10mm_off(cell, dx, dy):
    truth = run_episode(cell, "cpu", PL.paper8()[4], dx=dx, dy=dy)
    assert not _success(truth)


@pytest.mark.parametrize("dy", [10 * MM, -10 * MM])
def test_ram_fails_from_off_pregrasp_across_the_slot(cell, dy):
    """10 mm across the slot closes on one side only. (3 mm across still succeeds: the closing fingers
    push the compliant arm and centre on the module; 3.5 mm jams it, tests/integration/test_bridge_tasks.py.)"""
    truth = run_episode(cell, "ram", PL.paper8()[4], dy=dy)
    assert not truth["component_out_of_seat"] and not truth["component_placed"]


def test_ram_fingers_closed_on_a_latch_tower_slide_off_it_onto_the_module(cell):
    """10 mm along the slot the fingers close on a latch tower and stall at its width; the lift slides them
    up off it, and a 2F-85 that holds its force and runs on at its speed closes on the module's end and
    pulls it out: along the slot the skill needs no accuracy the towers do not give it."""
    placement = PL.paper8()[4]
    cell.reset("ram", placement)
    ex = Executor(cell)
    start = offset_pose(cell.pregrasp_pose(), dx=10 * MM)
    approach(ex, start)
    wps, pick, _ = resolved_waypoints(cell, placement, start)
    ex.run(wps[:pick])  # down to the grasp, fingers closed
    assert cell.pad_gap() > 2 * TOWER_HALF_WIDTH - 1 * MM and not cell.truth()["component_held"]
    ex.run(wps[pick:])
    assert _success(cell.truth()), cell.truth()

def test_bracket_is_blocked_while_the_lever_is_locked(cell):
    placement = PL.paper8()[0]
    cell.reset("cpu", placement)
    ex = Executor(cell)
    start = cell.pregrasp_pose()
    approach(ex, start)
    wps, _, _ = resolved_waypoints(cell, placement, start)
    ex.run(wps[:1] + wps[7:19])  # skip the lever: push the bracket, then try to pick
    truth = cell.truth()
    assert not truth["lever_unlocked"] and not truth["bracket_open"]
    assert truth["bracket_angle_deg"] < 5.0
    assert not truth["component_out_of_seat"]


def test_cpu_is_blocked_by_the_closed_bracket(cell):
    placement = PL.paper8()[0]
    cell.reset("cpu", placement)
    ex = Executor(cell)
    start = cell.pregrasp_pose()
    approach(ex, start)
    wps, _, _ = resolved_waypoints(cell, placement, start)
    ex.run(wps[:7] + wps[15:19])  # unlock the lever, skip the bracket, try to pick
    truth = cell.truth()
    assert truth["lever_unlocked"] and not truth["bracket_open"]
    assert not truth["component_out_of_seat"]


def test_ram_sideways_pull_jams(cell):
    """Grasped, then dragged across the slot instead of up: the module stays in the slot."""
    import numpy as np

    placement = PL.paper8()[0]
    cell.reset("ram", placement)
    ex = Executor(cell)
    start = cell.pregrasp_pose()
    approach(ex, start)
    wps, _, _ = resolved_waypoints(cell, placement, start)
    assert ex.run(wps[:2]).state == "done"
    side = cell.tcp_pose().copy()
    across = np.array([0.0, 1.0, 0.0])  # slot y axis in the fixture frame
    yaw = np.deg2rad(placement.yaw_deg)
    side[:3] += 0.015 * np.array([-np.sin(yaw), np.cos(yaw), 0.0]) * across[1]
    side[2] += 0.004
    ex.move(side, 0.02, 0.5)
    assert not cell.truth()["component_out_of_seat"]
