"""One waypoint of a blended path, with UR ``moveL`` semantics."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from services.robot_bridge.motion.errors import InvalidPath


@dataclass(frozen=True)
class PathWaypoint:
    """Move to ``pose`` at up to ``speed`` with ``accel``, blending the corner by ``blend``.

    A waypoint with a ``gripper`` action is a stop point: the arm stops exactly there, the action is
    emitted, and the path continues once the gripper has settled.
    """

    pose: np.ndarray  # (6,) UR pose [x, y, z, rx, ry, rz] in the base frame
    speed: float  # m/s of path metric (tool speed; rotation counts through rotation_radius)
    accel: float  # m/s^2 of path metric
    blend: float = 0.0  # m of path metric; 0 stops exactly at the waypoint
    gripper: float | None = None  # 0 = open .. 1 = closed, executed on arrival

    def __post_init__(self) -> None:
        pose = np.asarray(self.pose, dtype=float).reshape(-1)
        if pose.shape != (6,) or not np.all(np.isfinite(pose)):
            raise InvalidPath(f"waypoint pose must be 6 finite numbers, got {self.pose!r}")
        object.__setattr__(self, "pose", pose)
        _require_positive("speed", self.speed)
        _require_positive("accel", self.accel)
        if not (math.isfinite(self.blend) and self.blend >= 0.0):
            raise InvalidPath(f"blend must be finite and >= 0, got {self.blend!r}")
        if self.gripper is not None and not (math.isfinite(self.gripper) and 0.0 <= self.gripper <= 1.0):
            raise InvalidPath(f"gripper action must be in [0, 1], got {self.gripper!r}")

    @property
    def is_stop(self) -> bool:
        """True when the arm must come to rest here (zero blend or a gripper action)."""
        return self.blend == 0.0 or self.gripper is not None


def _require_positive(name: str, value: float) -> None:
    if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0.0):
        raise InvalidPath(f"{name} must be finite and > 0, got {value!r}")
