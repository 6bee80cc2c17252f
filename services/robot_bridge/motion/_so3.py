"""Scalar quaternion helpers for the 500 Hz hot path (plain floats: numpy costs more on 4-vectors).

Quaternions are ``(w, x, y, z)`` tuples, as in :mod:`geometry.pose`; planning uses geometry.pose and
these helpers only evaluate what it prepared. tests/robot_bridge/test_so3.py checks them against it.
"""

from __future__ import annotations

import math

Quat = tuple[float, float, float, float]
Vec3 = tuple[float, float, float]

_SMALL_ANGLE = 1e-12


def exp(wx: float, wy: float, wz: float) -> Quat:
    """Rotation vector -> unit quaternion."""
    angle = math.sqrt(wx * wx + wy * wy + wz * wz)
    if angle < _SMALL_ANGLE:
        return (1.0, 0.5 * wx, 0.5 * wy, 0.5 * wz)
    k = math.sin(0.5 * angle) / angle
    return (math.cos(0.5 * angle), k * wx, k * wy, k * wz)


def scaled_exp(axis: Vec3, scale: float) -> Quat:
    """``exp(axis * scale)``."""
    return exp(axis[0] * scale, axis[1] * scale, axis[2] * scale)


def mul(a: Quat, b: Quat) -> Quat:
    """Hamilton product ``a * b`` (apply b, then a)."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    )


def rotate(q: Quat, v: Vec3) -> Vec3:
    """Rotate vector v by unit quaternion q."""
    w, x, y, z = q
    tx = 2.0 * (y * v[2] - z * v[1])
    ty = 2.0 * (z * v[0] - x * v[2])
    tz = 2.0 * (x * v[1] - y * v[0])
    return (
        v[0] + w * tx + y * tz - z * ty,
        v[1] + w * ty + z * tx - x * tz,
        v[2] + w * tz + x * ty - y * tx,
    )


def log(q: Quat) -> Vec3:
    """Unit quaternion -> rotation vector with angle in [0, pi]."""
    w, x, y, z = q if q[0] >= 0.0 else (-q[0], -q[1], -q[2], -q[3])
    sin_half = math.sqrt(x * x + y * y + z * z)
    if sin_half < _SMALL_ANGLE:
        return (2.0 * x, 2.0 * y, 2.0 * z)
    k = 2.0 * math.atan2(sin_half, w) / sin_half
    return (k * x, k * y, k * z)
