"""RAM removal driven through the robot bridge (its Zenoh edge, the ruckig executor, IK, MuJoCo): the
scripted sequence computed from ground truth succeeds from the pre-grasp pose on every training
placement and on 20 held-out ones, fails physically from 10 mm off (3 mm across the slot), and a
knocked-out component is reported by the drop monitor."""

import pytest

from .bridge_driver import HELD_OUT, bridge_driver, knock_out_is_reported, run_task

TASK = "ram"


@pytest.fixture(scope="module")
def driver():
    with bridge_driver() as d:
        yield d


@pytest.mark.parametrize("index", range(8))
def test_training_placements_succeed(driver, index):
    truth = run_task(driver, TASK, "paper8", index)
    assert truth.flags["component_placed"], truth.flags


@pytest.mark.parametrize("seed", range(HELD_OUT))
def test_held_out_placements_succeed(driver, seed):
    truth = run_task(driver, TASK, "test", 1000 + seed)
    assert truth.flags["component_placed"], truth.flags


@pytest.mark.parametrize("dx,dy", [(0.010, 0.0), (0.0, 0.003), (0.0, -0.003)])
def test_offset_start_fails_physically(driver, dx, dy):
    truth = run_task(driver, TASK, "paper8", 2, dx, dy)
    assert not truth.flags["component_placed"], truth.flags


def test_knocked_out_component_is_reported_by_the_drop_monitor(driver):
    knock_out_is_reported(driver, TASK)
