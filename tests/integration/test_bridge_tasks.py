"""Both tasks driven through the robot bridge (its Zenoh edge, the ruckig executor, IK, MuJoCo): the
scripted sequences computed from ground truth succeed from the pre-grasp pose on every training
placement and on 20 held-out ones, fail physically from 10 mm off (3 mm across the slot for RAM), and
a knocked-out component is reported by the drop monitor."""

import time

import numpy as np
import pytest

from schemas.messages import ControlReply, SimReset
from selfvla.bus_client import query

from .bridge_driver import HELD_OUT, bridge_driver, knock_out_is_reported, release_is_not_a_drop, run_task

OFFSETS = [("cpu", 0.010, 0.0), ("cpu", 0.0, 0.010), ("cpu", -0.010, 0.0),  # (dx, dy) in the pre-grasp TCP frame
           # y closes across the slot: the module tilts and jams. Placement 2, either side: placed at 3 mm,
           # not at 3.5, 4, 5 and 6 mm (the same on placement 4 at 3, 4 and 5 mm). Along the slot fingers that
           # close on a latch tower slide off it in the lift onto the module (placed from 10 to 28 mm off;
           # tests/sim/test_reference_skills.py).
           ("ram", 0.0, 0.004), ("ram", 0.0, -0.004)]


@pytest.fixture
def driver():
    with bridge_driver() as d:  # a fresh bridge per test: one failure cannot leave state for the next
        yield d


@pytest.mark.parametrize("task", ["cpu", "ram"])
@pytest.mark.parametrize("index", range(8))
def test_training_placements_succeed(driver, task, index):
    truth = run_task(driver, task, "paper8", index)
    assert truth.flags["component_placed"], truth.flags


@pytest.mark.parametrize("task", ["cpu", "ram"])
@pytest.mark.parametrize("seed", range(HELD_OUT))
def test_held_out_placements_succeed(driver, task, seed):
    truth = run_task(driver, task, "test", 1000 + seed)
    assert truth.flags["component_placed"], truth.flags


@pytest.mark.parametrize("task,dx,dy", OFFSETS)
def test_offset_start_fails_physically(driver, task, dx, dy):
    truth = run_task(driver, task, "paper8", 2, dx, dy)
    assert not truth.flags["component_placed"], truth.flags


@pytest.mark.parametrize("task", ["cpu", "ram"])
def test_knocked_out_component_is_reported_by_the_drop_monitor(driver, task):
    knock_out_is_reported(driver, task)


@pytest.mark.parametrize("task", ["cpu", "ram"])
def test_the_release_disarms_the_drop_monitor(driver, task):
    release_is_not_a_drop(driver, task)


def test_reset_publishes_the_new_placements_truth_at_once(driver):
    """A reset restarts the simulation clock; the new placement's truth must not wait for the old
    clock's schedule (a scripted operator would approach the previous placement meanwhile)."""
    driver.reset("cpu", "paper8", 0)
    while driver.truth().t < 2.0:  # let the clock run well past the settling time
        pass
    before = np.asarray(driver.truth().pregrasp_pose)
    reply = query(driver.session, driver.keys.sim_reset, SimReset(task="cpu", split="paper8", seed=5), ControlReply, 30)
    assert reply.ok, reply.message
    deadline = time.monotonic() + 30.0
    while True:
        truth = driver.truth()
        if truth.t < 1.0:  # the new clock (a reset settles for 0.3 s)
            break
        assert time.monotonic() < deadline, "no truth on the new clock"
    assert np.linalg.norm(np.asarray(truth.pregrasp_pose)[:3] - before[:3]) > 0.01
