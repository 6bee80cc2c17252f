"""The simulated 2F-85's drive in the physics: the fingers run at the speed setting, hold a part with the
full force at any width, and move on at once when the part leaves them, so the echo shows a lost part
within a few milliseconds (the drop monitor's latency is then its own period, not the fingers')."""

import numpy as np
import pytest

from geometry import pose as P
from services.robot_bridge.sim import placements as PL
from services.robot_bridge.sim.scene import GRIPPER_ACTUATOR
from services.robot_bridge.ur.robotiq import ObjectStatus

from .episodes import approach, resolved_waypoints
from .executor import Executor

SPEED_SETTING = 0.150  # m/s of pad gap: the 2F-85 at rSP 255, the bridge's setting
ECHO_SHOWS_LOSS_S = 0.010  # 0.66 mm (the latch band, 2 counts) at 150 mm/s is 4.4 ms, plus the fingers' start


def test_free_fingers_close_and_open_at_the_speed_setting(cell):
    cell.reset("ram", PL.paper8()[0])
    for command in (1.0, 0.0):
        start = cell.pad_gap()
        cell.set_gripper(command)
        gaps = []
        for _ in range(500):  # 1 s
            cell.step(1)
            gaps.append(cell.pad_gap())
        speed = np.abs(np.diff(gaps)) / cell.config.timestep
        assert speed.max() == pytest.approx(SPEED_SETTING, rel=0.15)
        travelled = abs(gaps[-1] - start)
        assert travelled > 0.08  # the whole stroke, in the time the speed setting gives it (plus start/stop)
        settled = next(i for i, g in enumerate(gaps) if abs(g - gaps[-1]) < 5e-4) * cell.config.timestep
        assert travelled / SPEED_SETTING < settled < travelled / SPEED_SETTING + 0.1


def _carried(cell, task: str) -> Executor:
    """Picked and carried halfway to the tray, the arm at rest."""
    placement = PL.paper8()[3]
    cell.reset(task, placement)
    ex = Executor(cell)
    start = cell.pregrasp_pose()
    approach(ex, start)
    wps, _, place_start = resolved_waypoints(cell, placement, start)
    assert ex.run(wps[:place_start]).state == "done"
    ex.move(P.interpolate(ex.commanded_pose(), wps[place_start]["pose"], 0.5), 0.25, 2.0)
    ex.hold(0.05)
    return ex


@pytest.mark.parametrize("task", ["ram", "cpu"])
def test_a_held_part_gets_the_full_force_and_its_loss_shows_in_the_echo_within_milliseconds(cell, task):
    _carried(cell, task)
    act = cell.model.actuator(GRIPPER_ACTUATOR).id
    assert cell.truth()["component_held"] and cell.gripper_echo.object_status == ObjectStatus.STOPPED_CLOSING
    # the RAM module is held 3.3 mm wide, the CPU 40 mm: both with the force limit, as the 2F-85 holds
    assert abs(cell.data.actuator_force[act]) == pytest.approx(cell.model.actuator_forcerange[act][1], rel=0.02)
    assert cell.truth()["component_touched"] and not cell.truth()["component_perturbed"]
    cell.knock_out()
    assert cell.truth()["component_perturbed"]
    last_contact = shown = None
    for _ in range(250):  # 0.5 s, physics step by physics step (the echo's own rate), the arm holding still
        cell.step(1)
        pads = cell._grasp_contacts()
        if pads.left or pads.right:
            last_contact = cell.time
        assert cell.truth()["component_touched"] == (pads.left or pads.right)
        if shown is None and cell.gripper_echo.object_status != ObjectStatus.STOPPED_CLOSING:
            shown = cell.time
    assert not cell.truth()["component_held"] and last_contact is not None and shown is not None
    assert not cell.truth()["component_touched"] and cell.truth()["component_perturbed"]
    assert shown <= last_contact + ECHO_SHOWS_LOSS_S, (shown, last_contact)
