"""A placement tray: an open box on the table at a fixed base-frame position."""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

_BOX = mujoco.mjtGeom.mjGEOM_BOX


@dataclass(frozen=True)
class Tray:
    name: str
    center: tuple[float, float]  # base frame, on the table (z = 0)
    inner_half: float = 0.05  # m, half side of the square floor
    wall_height: float = 0.015
    wall_thickness: float = 0.004
    floor_thickness: float = 0.004
    rgba: tuple[float, float, float, float] = (0.3, 0.3, 0.6, 1.0)

    @property
    def floor_z(self) -> float:
        return self.floor_thickness

    def build(self, spec: mujoco.MjSpec) -> None:
        body = spec.worldbody.add_body(name=self.name, pos=[*self.center, 0.0])
        half, t, h = self.inner_half, self.wall_thickness / 2.0, self.wall_height / 2.0
        body.add_geom(type=_BOX, size=[half + 2 * t, half + 2 * t, self.floor_thickness / 2.0],
                      pos=[0, 0, self.floor_thickness / 2.0], rgba=list(self.rgba))
        z = self.floor_thickness + h
        for sx, sy in ((1, 0), (-1, 0), (0, 1), (0, -1)):
            size = [t, half + 2 * t, h] if sx else [half, t, h]
            body.add_geom(type=_BOX, size=size, pos=[sx * (half + t), sy * (half + t), z], rgba=list(self.rgba))

    def contains(self, position: np.ndarray) -> bool:
        """A component centre inside the walls and below their top (it rests in the tray)."""
        dx, dy = np.abs(np.asarray(position[:2]) - np.array(self.center))
        return bool(dx < self.inner_half and dy < self.inner_half
                    and position[2] < self.floor_z + self.wall_height + 0.02)
