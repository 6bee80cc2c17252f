"""Privileged grasp of a box-shaped component lying free (after a drop): at its centre, the fingers
closing across its smallest grippable dimension, the fingertips clear of what it rests on. A part lying
tilted (leaning on the socket or the open bracket) is first tried with the tool tilted with it, the pads
flush on its faces: a tool-down grasp holds such a part on two edges, and it rolls out of the fingers
in the transport's accelerations."""

from __future__ import annotations

import numpy as np

from geometry import pose as P

from .. import frames
from ..scene import fingertip_below_tcp

MM = 1e-3
TIP_CLEARANCE = 1.5 * MM  # closed fingertips this far above the component's lowest point
MAX_TIP_DEPTH = 15 * MM  # and at most this far below its top (tall parts: grasp the upper part)
MAX_GRASP_WIDTH = 80 * MM  # a dimension wider than this is not grippable (2F-85 opens to 85 mm)
SAME_WIDTH = 1 * MM  # dimensions within this count as equally good (square parts: 4 yaw options)
MIN_TILT = np.deg2rad(1.0)  # a part tilted less than this is grasped tool-down only
MAX_TILT = np.deg2rad(30.0)  # and one tilted more than this too (the wrist and the descent stay simple)


def free_grasp_pose(component: np.ndarray, half: tuple[float, float, float], reference: np.ndarray) -> np.ndarray:
    """TCP pose (6,) grasping a box of half extents ``half`` at ``component`` (6,); among the symmetric
    options, the yaw closest to the tool pose ``reference`` (6,)."""
    return free_grasp_candidates(component, half, reference)[0][0]


def free_grasp_candidates(component: np.ndarray, half: tuple[float, float, float],
                          reference: np.ndarray) -> list[tuple[np.ndarray, float]]:
    """All grasps (TCP pose (6,), grasp width m) of a box of half extents ``half`` lying at ``component``
    (6,), across each of its narrowest grippable dimensions crossing its up axis and both tool yaws,
    best first: the yaw closest to the tool pose ``reference`` (6,). Of a tilted part, the grasps with
    the tool along its up axis come first, then the tool-down ones."""
    rot = P.rotvec_to_matrix(component[3:6])  # (3, 3), columns: the box axes in the base frame
    half_arr = np.asarray(half, dtype=float)
    up = int(np.argmax(np.abs(rot[2])))
    sides = [i for i in range(3) if i != up and 2 * half_arr[i] < MAX_GRASP_WIDTH]
    if not sides:
        sides = [i for i in range(3) if i != up]
    narrowest = min(half_arr[i] for i in sides)
    axes = [i for i in sides if 2 * (half_arr[i] - narrowest) <= SAME_WIDTH]
    ref_y = P.rotvec_to_matrix(reference[3:6])[:, 1]
    ref_yaw = np.arctan2(ref_y[0], -ref_y[1])
    options = []
    for i in axes:
        a = rot[:, i]
        base_yaw = np.arctan2(a[0], -a[1])  # tool y (closing axis) along the box axis
        for yaw in (base_yaw, base_yaw + np.pi):
            options.append((abs(np.angle(np.exp(1j * (yaw - ref_yaw)))), float(yaw), i))
    options.sort(key=lambda o: o[0])
    extent = float(np.abs(rot[2]) @ half_arr)  # half height of the box along base z
    bottom, top = component[2] - extent, component[2] + extent
    tip_z = max(bottom + TIP_CLEARANCE, top - MAX_TIP_DEPTH)
    level = []
    for _, yaw, i in options:
        width = 2 * half_arr[i]
        tcp_z = tip_z + fingertip_below_tcp(width)
        level.append((frames.tool_down(frames.fixture_pose(component[0], component[1], 0.0, yaw), [0.0, 0.0, tcp_z]),
                      float(width)))
    up_axis = rot[:, up] * np.sign(rot[2, up])
    tilt = float(np.arccos(np.clip(up_axis[2], -1.0, 1.0)))
    if not MIN_TILT <= tilt <= MAX_TILT:
        return level
    # Along the up axis, the closed fingertips sit where the tool-down rule puts them for a level part.
    tip = max(-half_arr[up] + TIP_CLEARANCE, half_arr[up] - MAX_TIP_DEPTH)
    z = -up_axis
    aligned = []
    for _, yaw, i in options:
        # The closing axis, the same way round as the level option's tool y, (sin yaw, -cos yaw, 0).
        y = rot[:, i] * np.sign(rot[0, i] * np.sin(yaw) - rot[1, i] * np.cos(yaw))
        width = 2 * half_arr[i]
        position = component[:3] + up_axis * (tip + fingertip_below_tcp(width))
        tool = np.column_stack([np.cross(y, z), y, z])
        aligned.append((np.concatenate([position, P.matrix_to_rotvec(tool)]), float(width)))
    return aligned + level
