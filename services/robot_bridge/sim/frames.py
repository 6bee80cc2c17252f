"""Frames of the cell. The world frame *is* the robot base frame (the arm is attached so that its
``base`` body sits at the world origin with identity orientation), so every pose here is a UR base
frame pose ``[x, y, z, rx, ry, rz]``.

A fixture frame has z up and sits on the board surface; its yaw is the placement's yaw. The tool
(TCP) frame has z along the approach direction and y along the fingers' closing axis, so the
"pointing down, aligned with the fixture" tool orientation is ``R_fixture @ Rx(pi)``.
"""

from __future__ import annotations

import numpy as np

from geometry import pose as P

_TOOL_DOWN = np.diag([1.0, -1.0, -1.0])  # Rx(pi): tool z down, tool y opposite to fixture y


def yaw_matrix(yaw_rad: float) -> np.ndarray:
    c, s = np.cos(yaw_rad), np.sin(yaw_rad)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def fixture_pose(x: float, y: float, z: float, yaw_rad: float) -> np.ndarray:
    """Pose (6,) of a fixture frame in the base frame."""
    return np.concatenate([[x, y, z], P.matrix_to_rotvec(yaw_matrix(yaw_rad))])


def tool_down_in_fixture(point: np.ndarray) -> np.ndarray:
    """Tool pose (6,) in fixture coordinates: at ``point`` (3,), pointing down, aligned with the fixture."""
    return np.concatenate([np.asarray(point, dtype=float), P.matrix_to_rotvec(_TOOL_DOWN)])


def tool_down(fixture: np.ndarray, point: np.ndarray) -> np.ndarray:
    """Base-frame tool pose (6,) at ``point`` (3,) given in the fixture frame ``fixture`` (6,)."""
    return P.compose(fixture, tool_down_in_fixture(point))


def yaw_quat(yaw_rad: float) -> np.ndarray:
    """MuJoCo quaternion ``[w, x, y, z]`` of a yaw rotation."""
    return np.array([np.cos(yaw_rad / 2.0), 0.0, 0.0, np.sin(yaw_rad / 2.0)])


def look_at_xyaxes(eye: np.ndarray, target: np.ndarray, up: np.ndarray | None = None) -> list[float]:
    """MuJoCo camera ``xyaxes`` so that a camera at ``eye`` looks at ``target`` (cameras look along -z)."""
    up = np.array([0.0, 0.0, 1.0]) if up is None else up
    forward = np.asarray(target, dtype=float) - np.asarray(eye, dtype=float)
    forward /= np.linalg.norm(forward)
    x_axis = np.cross(forward, up)
    x_axis /= np.linalg.norm(x_axis)
    y_axis = np.cross(x_axis, forward)
    return [*x_axis, *y_axis]
