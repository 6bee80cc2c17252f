"""The render thread: images of the instant they were captured, in submission order, while physics
steps on; closing it ends the thread."""

import threading

import numpy as np

from services.robot_bridge.sim.cell import SimCell
from services.robot_bridge.sim.config import SimConfig
from services.robot_bridge.sim.setup import reset_sim


def test_frames_show_the_captured_instant_in_order_while_physics_steps_on():
    cell = SimCell(SimConfig())
    try:
        reset_sim(cell, "ram", "test", 1)
        cell.set_gripper(1.0)  # the fingers close: every captured instant looks different
        expected = []
        for k in range(4):
            expected.append({c: cell.render(c, 96, 96) for c in ("wrist", "side")})
            cell.render_async(("frame", k), 96, 96)
            for _ in range(25):
                cell.step(1)
        frames = cell.rendered(wait=True)
        assert [payload for payload, _ in frames] == [("frame", k) for k in range(4)]
        for (_, images), want in zip(frames, expected, strict=True):
            for camera in ("wrist", "side"):
                assert images[camera].shape == (96, 96, 3)
                np.testing.assert_array_equal(images[camera], want[camera])
        wrist = [images["wrist"].astype(int) for _, images in frames]
        assert np.abs(wrist[-1] - wrist[0]).sum() > 0  # not one image four times
        assert cell.rendered() == []
    finally:
        cell.close()
    assert not any(t.name == "camera-render" for t in threading.enumerate())


def test_a_warmed_renderer_has_drawn_its_first_frame_and_hands_nothing_back():
    cell = SimCell(SimConfig())
    try:
        cell.warm_render(64, 64)
        assert any(t.name == "camera-render" for t in threading.enumerate())
        assert cell.rendered() == []  # the warm-up frame is not an observation
        cell.render_async("first", 64, 64)
        [(payload, images)] = cell.rendered(wait=True)
        assert payload == "first" and images["wrist"].shape == (64, 64, 3)
    finally:
        cell.close()
    assert not any(t.name == "camera-render" for t in threading.enumerate())
