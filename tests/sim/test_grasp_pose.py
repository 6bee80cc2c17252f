"""grasp_pose(): the reference pick pose while the component sits in its seat; a tool-down grasp at
its centre (closing across a grippable side, the yaw option nearest the pre-grasp; shifted along the pads
where the gripper would meet an obstacle at the centre) once it lies free."""

import mujoco
import numpy as np
import pytest

from geometry import pose as P
from services.robot_bridge.sim import frames
from services.robot_bridge.sim import placements as PL
from services.robot_bridge.sim.cell import REGRASP_OPEN_MARGIN
from services.robot_bridge.sim.observation import truth_message
from services.robot_bridge.sim.scene import FLOOR_Z, fingertip_below_tcp
from services.robot_bridge.sim.tasks.grasp import TIP_CLEARANCE, free_grasp_candidates, free_grasp_pose

MM = 1e-3


def _yaw(tool_pose: np.ndarray) -> float:
    y = P.rotvec_to_matrix(tool_pose[3:6])[:, 1]
    return float(np.rad2deg(np.arctan2(y[0], -y[1])))


@pytest.mark.parametrize("task", ["cpu", "ram"])
def test_in_seat_grasp_pose_is_the_reference_pick_pose(cell, task):
    placement = PL.paper8()[3]
    cell.reset(task, placement)
    skill = cell.task.reference_skill(placement)
    grasp_wp = skill.waypoints[skill.pick_index - 1]  # the close before the pick-up
    assert grasp_wp.gripper == 1.0
    assert np.allclose(cell.grasp_pose(), np.array(grasp_wp.pose), atol=1e-9)


def test_square_plate_takes_the_yaw_option_nearest_the_reference():
    plate = np.concatenate([[0.3, -0.4, 0.003], P.matrix_to_rotvec(frames.yaw_matrix(np.deg2rad(50.0)))])
    reference = frames.tool_down(frames.fixture_pose(0.0, 0.0, 0.0, 0.0), [0.3, -0.4, 0.07])
    pose = free_grasp_pose(plate, (0.02, 0.02, 0.003), reference)
    assert _yaw(pose) == pytest.approx(-40.0)
    assert np.allclose(pose[:2], plate[:2])
    assert pose[2] == pytest.approx(TIP_CLEARANCE + fingertip_below_tcp(0.04))
    assert P.rotvec_to_matrix(pose[3:6])[2, 2] == pytest.approx(-1.0)  # tool down


def test_flat_dimm_is_grasped_across_its_height_not_its_length():
    # Lying on its face (thickness vertical): close across the 30 mm height, pads along the 36 mm length.
    flat = np.array([0.3, -0.4, 0.002, np.pi / 2, 0.0, 0.0])  # body y (thickness) -> base z
    reference = frames.tool_down(frames.fixture_pose(0.0, 0.0, 0.0, np.deg2rad(170.0)), [0.3, -0.4, 0.07])
    pose = free_grasp_pose(flat, (0.018, 0.002, 0.015), reference)
    closing = P.rotvec_to_matrix(pose[3:6])[:, 1]
    assert abs(closing @ np.array([0.0, 0.0, 1.0])) < 1e-9
    assert abs(abs(closing @ P.rotvec_to_matrix(flat[3:6])[:, 2]) - 1.0) < 1e-9  # along the module's height
    assert abs(_yaw(pose) - 180.0) < 1e-6 or abs(_yaw(pose) + 180.0) < 1e-6


def test_dropped_cpu_grasp_pose_is_at_its_centre(cell):
    from .test_grasp import _pick

    ex = _pick(cell, "cpu", PL.paper8()[1])
    aside = ex.commanded_pose()
    aside[0] += 0.10  # off the socket (knocked above it, the CPU falls back into its seat)
    ex.move(aside, 0.2, 1.0)
    cell.knock_out()
    ex.hold(1.5)
    truth = cell.truth()
    assert truth["component_out_of_seat"] and not truth["component_held"]
    pose, comp = cell.grasp_pose(), truth["component_pose"]
    # At its centre, or shifted along the pads (tool x) where the centre grasp's gripper would meet
    # something: here the CPU lies beside the opened lever, which stands ~75 mm tall.
    tool = P.rotvec_to_matrix(pose[3:6])
    offset = pose[:3] - comp[:3]
    assert abs(offset @ tool[:, 1]) < 1e-9  # closing across the plate's centre
    shift = float(offset @ tool[:, 0])
    assert min(abs(shift - s) for s in (0.0, 0.004, -0.004, 0.008, -0.008)) < 1e-9
    body = cell.model.body(cell.task.component_body).id
    assert cell._fingers_clear(pose, 0.04, body)
    if abs(shift) > 1e-9:
        centre = pose.copy()
        centre[:3] -= tool[:, 0] * shift
        assert not cell._fingers_clear(centre, 0.04, body)
    assert tool[2, 2] == pytest.approx(-1.0)
    assert pose[2] - fingertip_below_tcp(0.04) > comp[2] - 0.003  # closed tips above the plate's bottom
    plan = cell.grasp_plan()  # the regrasp opens only the margin wider than the plate, and it is clear
    assert plan.clear and plan.open_width_m == pytest.approx(0.04 + REGRASP_OPEN_MARGIN)
    assert np.allclose(plan.pose, pose)


def test_a_part_out_of_the_arms_reach_has_no_clear_grasp(cell):
    cell.reset("cpu", PL.paper8()[0])
    in_seat = cell.grasp_plan()
    assert in_seat.clear and in_seat.open_width_m is None  # the reference pick, fully open
    body = cell.model.body(cell.task.component_body)
    joint = cell.model.joint(body.jntadr[0])
    assert joint.type == mujoco.mjtJoint.mjJNT_FREE
    # lying on the table's far corner, 1.1 m from the base: beyond a UR5e's reach with the gripper down
    qpos = cell.data.qpos[joint.qposadr[0]:joint.qposadr[0] + 7]
    qpos[:3] = [0.70, -0.90, 0.01]
    qpos[3:] = [1.0, 0.0, 0.0, 0.0]
    mujoco.mj_forward(cell.model, cell.data)
    cell.step(500)
    assert cell.truth()["component_out_of_seat"]
    assert cell.grasp_plan().clear is False
    # the ground truth plans the regrasp only when asked (the bridge asks while the corrector holds control)
    assert truth_message(cell, 1, plan_grasp=True).grasp_clear is False
    unplanned = truth_message(cell, 2, plan_grasp=False)
    assert unplanned.grasp_clear is None and unplanned.grasp_open_width_m is None
    assert np.allclose(unplanned.grasp_pose, cell.task.grasp_pose(cell.data))


def test_tilted_plate_is_grasped_with_the_tool_along_its_up_axis_first():
    # Leaning 15 deg about its x axis (on the socket's wall, say): pads flush on its faces, the closed
    # fingertips as deep along its up axis as a level grasp's; the tool-down options follow.
    tilt = P.matrix_to_rotvec(frames.yaw_matrix(np.deg2rad(30.0)) @ P.rotvec_to_matrix([np.deg2rad(15.0), 0.0, 0.0]))
    plate = np.concatenate([[0.3, -0.4, 0.02], tilt])
    reference = frames.tool_down(frames.fixture_pose(0.0, 0.0, 0.0, 0.0), [0.3, -0.4, 0.07])
    candidates = free_grasp_candidates(plate, (0.02, 0.02, 0.003), reference)
    assert len(candidates) == 8  # 4 yaws aligned, then 4 tool-down
    box = P.rotvec_to_matrix(plate[3:6])
    for pose, width in candidates[:4]:
        tool = P.rotvec_to_matrix(pose[3:6])
        assert np.allclose(tool[:, 2], -box[:, 2], atol=1e-9)  # approach along -up
        assert abs(abs(tool[:, 1] @ box[:, 0]) + abs(tool[:, 1] @ box[:, 1]) - 1.0) < 1e-9  # closing along a side
        tips = pose[:3] + tool[:, 2] * fingertip_below_tcp(width)
        assert (tips - plate[:3]) @ box[:, 2] == pytest.approx(-0.003 + TIP_CLEARANCE)
    for pose, _ in candidates[4:]:
        assert P.rotvec_to_matrix(pose[3:6])[2, 2] == pytest.approx(-1.0)
    assert _yaw(candidates[0][0]) == pytest.approx(_yaw(candidates[4][0]), abs=1.0)  # same yaw option first


@pytest.mark.parametrize("tilt_deg", [0.5, 40.0])
def test_nearly_level_or_steep_plates_get_tool_down_grasps_only(tilt_deg):
    plate = np.array([0.3, -0.4, 0.02, np.deg2rad(tilt_deg), 0.0, 0.0])
    reference = frames.tool_down(frames.fixture_pose(0.0, 0.0, 0.0, 0.0), [0.3, -0.4, 0.07])
    candidates = free_grasp_candidates(plate, (0.02, 0.02, 0.003), reference)
    assert all(P.rotvec_to_matrix(p[3:6])[2, 2] == pytest.approx(-1.0) for p, _ in candidates)


def test_cpu_leaning_in_its_cavity_is_out_of_its_seat(cell):
    # A CPU fallen back onto the socket, leaning on a wall: not seated, so its grasp is a free grasp
    # at where it lies, not the reference pick pose of the seated CPU.
    from services.robot_bridge.sim.tasks.base import set_free_body
    from services.robot_bridge.sim.tasks.cpu import CPU_HALF

    placement = PL.paper8()[2]
    cell.reset("cpu", placement)
    task, model, data = cell.task, cell.model, cell.data
    seated = task.grasp_pose(data)
    lean = P.compose(task._frame, np.array([0.0, 0.0, CPU_HALF[2] + 0.002, np.deg2rad(12.0), 0.0, 0.0]))
    set_free_body(model, data, task._free, lean)
    mujoco.mj_forward(model, data)
    assert task.out_of_seat(data)
    assert not np.allclose(cell.grasp_pose(), seated)


def test_a_part_knocked_off_the_table_rests_on_the_floor_out_of_reach(cell):
    cell.reset("ram", PL.paper8()[0])
    before = cell.render("side", 128, 128)
    floor = cell.model.geom("floor").id
    cell.model.geom_rgba[floor] = [1.0, 0.0, 0.0, 1.0]  # were the floor drawn, the side view would change
    assert np.array_equal(cell.render("side", 128, 128), before)
    body = cell.model.body(cell.task.component_body)
    joint = cell.model.joint(body.jntadr[0])
    qpos = cell.data.qpos[joint.qposadr[0]:joint.qposadr[0] + 7]
    qpos[:3] = [0.85, -0.30, 0.05]  # just past the table's +x edge (0.75 m)
    qpos[3:] = [1.0, 0.0, 0.0, 0.0]
    mujoco.mj_forward(cell.model, cell.data)
    cell.step(1000)  # 2 s: long enough to fall 0.8 m and settle
    z = cell.data.xpos[body.id][2]
    assert FLOOR_Z < z < FLOOR_Z + 0.05
    assert np.linalg.norm(cell.data.cvel[body.id][3:]) < 0.01  # at rest there
    assert truth_message(cell, 1).component_pose[2] == pytest.approx(z)
    assert cell.grasp_plan().clear is False
