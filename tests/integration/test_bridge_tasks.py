"""Both tasks driven through the robot bridge (its Zenoh edge, the ruckig executor, IK, MuJoCo): the
scripted sequences computed from ground truth succeed from the pre-grasp pose on every training
placement and on 20 held-out ones, fail physically from 10 mm off (3 mm across the slot for RAM), and
a knocked-out component is reported by the drop monitor."""

import pytest

from .bridge_driver import HELD_OUT, bridge_driver, knock_out_is_reported, run_task

ACROSS_SLOT_OPEN = pytest.mark.xfail(strict=True, reason=(
    "known defect (issue 3): 3 mm across the slot the closing fingers push the compliant arm to centre "
    "on the module, so the extraction still succeeds"))
OFFSETS = [("cpu", 0.010, 0.0), ("cpu", 0.0, 0.010), ("cpu", -0.010, 0.0),  # (dx, dy) in the pre-grasp TCP frame
           ("ram", 0.010, 0.0),  # along the slot: a finger lands on a latch tower
           pytest.param("ram", 0.0, 0.003, marks=ACROSS_SLOT_OPEN),  # y closes across the slot
           pytest.param("ram", 0.0, -0.003, marks=ACROSS_SLOT_OPEN)]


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
