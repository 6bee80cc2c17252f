import numpy as np
import pytest

from services.robot_bridge.sim import placements as PL
from services.robot_bridge.sim.cell import SimCell
from services.robot_bridge.sim.config import SimConfig


@pytest.mark.parametrize("task", ["cpu", "ram"])
def test_scene_loads_and_steps_without_warnings(cell, task):
    for placement in (PL.paper8()[0], PL.sample("test", 3)):
        cell.reset(task, placement)
        cell.set_gripper(1.0)
        cell.step(1000)
        assert cell.warnings() == {}
        truth = cell.truth()
        assert not truth["component_out_of_seat"] and not truth["component_held"]
        assert np.all(np.isfinite(cell.data.qpos))


def test_scene_options_are_set_at_scene_level(cell):
    m = cell.model
    assert m.opt.timestep == pytest.approx(0.002)
    assert m.opt.cone == 1 and m.opt.impratio == pytest.approx(10.0)
    assert m.vis.quality.shadowsize == 0 and m.vis.quality.offsamples == 0


def test_reset_does_not_move_the_component(cell):
    cell.reset("cpu", PL.paper8()[2])
    before = cell.truth()["component_pose"].copy()
    cell.step(1000)
    assert np.linalg.norm(cell.truth()["component_pose"][:3] - before[:3]) < 2e-4


@pytest.mark.parametrize("camera", ["wrist", "side"])
def test_cameras_render_non_constant_images(cell, camera):
    cell.reset("cpu", PL.paper8()[0])
    for size in (128, 256):
        img = cell.render(camera, size, size)
        assert img.shape == (size, size, 3) and img.dtype == np.uint8
        assert img.std() > 10.0


def test_visual_render_mode():
    visual = SimCell(SimConfig(render_mode="visual"))
    try:
        visual.reset("ram", PL.paper8()[1])
        assert visual.render("side", 128, 128).std() > 10.0
    finally:
        visual.close()


def test_home_is_reached_physically(cell):
    cell.reset("ram", PL.paper8()[0])
    cell.set_joint_target(cell.home_q + 0.2)
    cell.step(1500)
    assert cell.home()


def test_unreachable_target_is_reported_and_the_arm_holds(cell):
    cell.reset("ram", PL.paper8()[0])
    before = cell.commanded_tcp_pose()
    far = before.copy()
    far[:3] = [2.0, 0.0, 0.5]
    assert not cell.set_tcp_target(far)
    cell.step(200)
    assert np.linalg.norm(cell.tcp_pose()[:3] - before[:3]) < 2e-3


@pytest.mark.parametrize("accel", [0.5, 3.0])
def test_tracking_lag_is_small(cell, accel):
    """Velocity feed-forward + gravity compensation: the TCP follows the executor's moving setpoint
    within mm. At 0.5 m/s, twice the bridge's speed cap (the limit is raised for this test only)."""
    from services.robot_bridge.motion import MotionLimits

    from .executor import Executor

    cell.reset("ram", PL.paper8()[0])
    ex = Executor(cell, MotionLimits(max_linear_speed=0.5))
    target = cell.tcp_pose()
    target[0] += 0.15
    errors = []

    def lag(_):
        errors.append(np.linalg.norm(cell.tcp_pose()[:3] - cell.commanded_tcp_pose()[:3]))

    path = ex.move(target, 0.5, accel, on_step=lag)
    assert path.state == "done"
    assert max(errors) < 5e-3
    ex.hold(0.05)
    assert np.linalg.norm(cell.tcp_pose()[:3] - target[:3]) < 2.5e-3  # 50 ms after the end of the move
