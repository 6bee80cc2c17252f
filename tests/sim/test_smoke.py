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
