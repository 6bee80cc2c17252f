"""Each camera's frame drawn without the geoms it cannot see: the same pixels as the frame drawn whole,
in poses all over the workspace, and fewer geoms for the wrist camera (its own gripper beside it)."""

import mujoco
import numpy as np

from services.robot_bridge.sim.cell import SimCell
from services.robot_bridge.sim.config import SimConfig
from services.robot_bridge.sim.render import FrustumCull, outside_frustum
from services.robot_bridge.sim.scene import ARM_JOINTS, SIDE_CAMERA, WRIST_CAMERA
from services.robot_bridge.sim.setup import reset_sim


def _cube(center, half):
    return np.array(center) + half * np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])


def test_boxes_outside_a_camera_frustum():
    # a camera at the origin looking along -z (MuJoCo's convention), 90 deg field of view, square image
    boxes = np.array([_cube([0.0, 0.0, -1.0], 0.1),   # ahead
                      _cube([0.0, 0.0, 1.0], 0.1),    # behind
                      _cube([2.0, 0.0, -1.0], 0.1),   # right of the view
                      _cube([0.0, -2.0, -1.0], 0.1),  # below it
                      _cube([1.05, 0.0, -1.0], 0.1),  # straddles the right edge
                      _cube([0.0, 0.0, -9.0], 0.1),   # beyond the far plane
                      _cube([0.0, 0.0, -0.05], 0.01),  # nearer than the near plane
                      _cube([0.0, 0.0, 0.0], 0.5)])   # around the camera
    out = outside_frustum(boxes, np.zeros(3), np.eye(3).ravel(), 90.0, 1.0, near=0.1, far=5.0)
    assert out.tolist() == [False, True, True, True, False, True, True, False]
    wide = outside_frustum(boxes[2:3], np.zeros(3), np.eye(3).ravel(), 90.0, 2.5, near=0.1, far=5.0)
    assert not wide[0]  # a wider image sees it


def test_culled_frames_are_the_frames_drawn_whole_all_over_the_workspace():
    cell = SimCell(SimConfig())
    try:
        reset_sim(cell, "cpu", "test", 2)
        m, d = cell.model, cell.data
        arm = [m.joint(n).qposadr[0] for n in ARM_JOINTS]
        start = d.qpos[arm].copy()
        cull = FrustumCull(m)
        wrist = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_CAMERA, WRIST_CAMERA)
        side = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_CAMERA, SIDE_CAMERA)
        rng = np.random.default_rng(0)
        culled = {WRIST_CAMERA: [], SIDE_CAMERA: []}
        for k in range(10):
            d.qpos[arm] = start + (0 if k == 0 else rng.uniform(-0.8, 0.8, len(arm)))
            mujoco.mj_forward(m, d)
            hidden_wrist, hidden_side = cull.hidden(d, [wrist, side], 1.0)
            culled[WRIST_CAMERA].append(len(hidden_wrist))
            culled[SIDE_CAMERA].append(len(hidden_side))
            whole = {c: cell.render(c, 128, 128) for c in (WRIST_CAMERA, SIDE_CAMERA)}  # not culled
            cell.render_async(k, 128, 128)
            [(payload, frames)] = cell.rendered(wait=True)
            assert payload == k
            for camera, image in whole.items():
                np.testing.assert_array_equal(frames[camera], image, err_msg=f"{camera}, pose {k}")
        assert min(culled[WRIST_CAMERA]) > 0, culled  # the check above compared culled frames
        assert np.mean(culled[WRIST_CAMERA]) > np.mean(culled[SIDE_CAMERA])
    finally:
        cell.close()
