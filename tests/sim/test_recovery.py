"""Recovery is physically feasible: after a knock-out during the placement phase, a scripted regrasp at
grasp_pose() followed by the reference skill's placement waypoints puts the CPU in its tray."""

import numpy as np

from geometry import pose as P
from services.robot_bridge.sim import placements as PL

from .driver import move_linear, run_skill
from .episodes import approach, resolved_waypoints

LIFT = 0.05  # m above the grasp pose: the regrasp's approach and lift


def _above(pose: np.ndarray, dz: float) -> np.ndarray:
    out = np.array(pose, dtype=float)
    out[2] += dz
    return out


def regrasp(cell) -> bool:
    cell.set_gripper(0.0)
    cell.step(int(0.8 / cell.config.timestep))
    grasp = cell.grasp_pose()
    move_linear(cell, _above(grasp, LIFT), 0.25, 1.0)
    move_linear(cell, grasp, 0.05, 0.5)
    cell.set_gripper(1.0)
    cell.step(int(0.8 / cell.config.timestep))
    move_linear(cell, _above(grasp, LIFT), 0.05, 0.5)
    return cell.truth()["component_held"]


def test_cpu_regrasp_after_a_knock_out_in_the_placement_phase(cell):
    placement = PL.paper8()[3]
    cell.reset("cpu", placement)
    start = cell.pregrasp_pose()
    approach(cell, start)
    wps, _, place_start = resolved_waypoints(cell, placement, start)
    run_skill(cell, wps, 0, place_start)
    halfway = P.interpolate(cell.commanded_tcp_pose(), wps[place_start]["pose"], 0.5)
    move_linear(cell, halfway, 0.25, 2.0)
    cell.knock_out()
    cell.step(int(1.0 / cell.config.timestep))
    dropped = cell.truth()
    assert not dropped["component_held"] and dropped["component_pose"][2] > 0.0  # on the board, not through it
    assert regrasp(cell)
    run_skill(cell, wps, place_start)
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
