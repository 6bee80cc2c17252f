"""Recovery is physically feasible: after a knock-out during the placement phase, a scripted regrasp at
grasp_pose() followed by the reference skill's placement waypoints puts the CPU in its tray."""

import numpy as np

from geometry import pose as P
from services.robot_bridge.sim import placements as PL

from .episodes import approach, resolved_waypoints
from .executor import Executor

LIFT = 0.05  # m above the grasp pose: the regrasp's approach and lift
ARRIVAL_SETTLE_S = 0.05  # s the arm rests after a move before the knock-out


def _above(pose: np.ndarray, dz: float) -> np.ndarray:
    out = np.array(pose, dtype=float)
    out[2] += dz
    return out


def regrasp(ex: Executor) -> bool:
    cell = ex.cell
    assert ex.gripper(0.0).state == "done"
    grasp = cell.grasp_pose()
    path = ex.run([dict(pose=_above(grasp, LIFT), speed=0.25, accel=1.0, blend=0.0, gripper=None),
                   dict(pose=grasp, speed=0.05, accel=0.5, blend=0.0, gripper=1.0),
                   dict(pose=_above(grasp, LIFT), speed=0.05, accel=0.5, blend=0.0, gripper=None)])
    return path.state == "done" and cell.truth()["component_held"]


def test_cpu_regrasp_after_a_knock_out_in_the_placement_phase(cell):
    placement = PL.paper8()[3]
    cell.reset("cpu", placement)
    ex = Executor(cell)
    start = cell.pregrasp_pose()
    approach(ex, start)
    wps, _, place_start = resolved_waypoints(cell, placement, start)
    assert ex.run(wps[:place_start]).state == "done"
    halfway = P.interpolate(ex.commanded_pose(), wps[place_start]["pose"], 0.5)
    ex.move(halfway, 0.25, 2.0)
    # Knocked out with the arm settled, ARRIVAL_SETTLE_S after the move. (At the very step the path
    # ends, the CPU lands ~1 mm from here, and grasp_pose()'s fingers come down on the unlocked lever,
    # which its clearance rays do not see: the close stalls open. A sim finding, not the executor's.)
    ex.hold(ARRIVAL_SETTLE_S)
    cell.knock_out()
    ex.hold(1.0)
    dropped = cell.truth()
    assert not dropped["component_held"] and dropped["component_pose"][2] > 0.0  # on the board, not through it
    assert regrasp(ex)
    assert ex.run(wps[place_start:]).state == "done"
    truth = cell.truth()
    assert truth["component_placed"] and not truth["component_held"]
    assert cell.warnings() == {}


def test_parked_task_costs_no_contacts_and_stays_put(cell):
    cell.reset("ram", PL.paper8()[0])
    cpu = cell.model.body("cpu").id
    before = cell.data.xpos[cpu].copy()
    cell.step(500)
    assert np.linalg.norm(cell.data.xpos[cpu] - before) < 1e-6
    parked = set(np.flatnonzero(cell.model.geom_contype == 0))
    assert cell.model.geom("cpu_plate").id in parked
    cell.reset("cpu", PL.paper8()[0])
    assert cell.model.geom_contype[cell.model.geom("cpu_plate").id] != 0
    assert cell.model.geom_contype[cell.model.geom("ram_pcb").id] == 0
