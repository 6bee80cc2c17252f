"""Offscreen rendering of the cell's cameras, one reused ``mujoco.Renderer`` per image size."""

from __future__ import annotations

import mujoco
import numpy as np

from .config import RenderMode
from .errors import SimError

VISUAL_GROUP = 2
COLLISION_GROUP = 3


class CameraRenderer:
    def __init__(self, model: mujoco.MjModel, cameras: tuple[str, ...]):
        self._model = model
        self._cameras = cameras
        self._renderers: dict[tuple[int, int], mujoco.Renderer] = {}
        self._options = {mode: _scene_option(mode) for mode in ("collision", "visual")}

    def render(self, data: mujoco.MjData, camera: str, width: int, height: int, mode: RenderMode) -> np.ndarray:
        if camera not in self._cameras:
            raise SimError(f"unknown camera {camera!r}; have {self._cameras}")
        renderer = self._renderers.get((width, height))
        if renderer is None:
            renderer = mujoco.Renderer(self._model, height=height, width=width)
            self._renderers[(width, height)] = renderer
        renderer.update_scene(data, camera=camera, scene_option=self._options[mode])
        return renderer.render().copy()  # (H, W, 3) uint8

    def close(self) -> None:
        for renderer in self._renderers.values():
            renderer.close()
        self._renderers.clear()


def _scene_option(mode: RenderMode) -> mujoco.MjvOption:
    option = mujoco.MjvOption()
    option.geomgroup[VISUAL_GROUP] = int(mode == "visual")
    option.geomgroup[COLLISION_GROUP] = int(mode == "collision")
    return option
