"""Pose algebra in the UR convention: a pose is ``[x, y, z, rx, ry, rz]`` with the rotation as an
axis-angle (rotation) vector, expressed in the robot base frame. Pure numpy, no simulator.

Shapes: a pose is (6,), a rotation vector (3,), a rotation matrix (3, 3), a homogeneous transform (4, 4).
"""

from __future__ import annotations

import math

import numpy as np

_SMALL_ANGLE = 1e-9


def rotvec_to_matrix(rotvec: np.ndarray) -> np.ndarray:
    """Rodrigues' formula: rotation vector (3,) -> rotation matrix (3, 3)."""
    x, y, z = np.asarray(rotvec, dtype=float).tolist()  # Python floats: this runs in every control period
    angle = math.sqrt(x * x + y * y + z * z)
    if angle < _SMALL_ANGLE:
        return np.array([[1.0, -z, y], [z, 1.0, -x], [-y, x, 1.0]])
    x, y, z = x / angle, y / angle, z / angle
    s, c = math.sin(angle), 1.0 - math.cos(angle)  # R = I + s K + c K^2, K^2 = k k^T - I
    return np.array([[1.0 + c * (x * x - 1.0), c * x * y - s * z, c * x * z + s * y],
                     [c * x * y + s * z, 1.0 + c * (y * y - 1.0), c * y * z - s * x],
                     [c * x * z - s * y, c * y * z + s * x, 1.0 + c * (z * z - 1.0)]])


def matrix_to_rotvec(matrix: np.ndarray) -> np.ndarray:
    """Rotation matrix (3, 3) -> rotation vector (3,) with angle in [0, pi]."""
    return quat_to_rotvec(matrix_to_quat(matrix))


def matrix_to_quat(matrix: np.ndarray) -> np.ndarray:
    """Rotation matrix (3, 3) -> unit quaternion (4,) as ``[w, x, y, z]`` with w >= 0."""
    (m00, m01, m02), (m10, m11, m12), (m20, m21, m22) = np.asarray(matrix, dtype=float).tolist()
    trace = m00 + m11 + m22
    if trace > 0.0:
        s = 2.0 * math.sqrt(trace + 1.0)
        q = (0.25 * s, (m21 - m12) / s, (m02 - m20) / s, (m10 - m01) / s)
    elif m00 > m11 and m00 > m22:
        s = 2.0 * math.sqrt(1.0 + m00 - m11 - m22)
        q = ((m21 - m12) / s, 0.25 * s, (m01 + m10) / s, (m02 + m20) / s)
    elif m11 > m22:
        s = 2.0 * math.sqrt(1.0 + m11 - m00 - m22)
        q = ((m02 - m20) / s, (m01 + m10) / s, 0.25 * s, (m12 + m21) / s)
    else:
        s = 2.0 * math.sqrt(1.0 + m22 - m00 - m11)
        q = ((m10 - m01) / s, (m02 + m20) / s, (m12 + m21) / s, 0.25 * s)
    n = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    if q[0] < 0.0:
        n = -n
    return np.array([q[0] / n, q[1] / n, q[2] / n, q[3] / n])


def quat_to_rotvec(quat: np.ndarray) -> np.ndarray:
    """Unit quaternion ``[w, x, y, z]`` -> rotation vector (3,) with angle in [0, pi]."""
    w, x, y, z = np.asarray(quat, dtype=float).tolist()
    if w < 0.0:
        w, x, y, z = -w, -x, -y, -z
    sin_half = math.sqrt(x * x + y * y + z * z)
    if sin_half < _SMALL_ANGLE:
        return np.array([2.0 * x, 2.0 * y, 2.0 * z])
    k = 2.0 * math.atan2(sin_half, w) / sin_half
    return np.array([x * k, y * k, z * k])


def rotvec_to_quat(rotvec: np.ndarray) -> np.ndarray:
    rotvec = np.asarray(rotvec, dtype=float)
    angle = float(np.linalg.norm(rotvec))
    if angle < _SMALL_ANGLE:
        q = np.array([1.0, *(0.5 * rotvec)])
        return q / np.linalg.norm(q)
    return np.array([np.cos(angle / 2.0), *(np.sin(angle / 2.0) * rotvec / angle)])


def pose_to_matrix(pose: np.ndarray) -> np.ndarray:
    """UR pose (6,) -> homogeneous transform (4, 4)."""
    pose = np.asarray(pose, dtype=float)
    t = np.eye(4)
    t[:3, :3] = rotvec_to_matrix(pose[3:6])
    t[:3, 3] = pose[:3]
    return t


def matrix_to_pose(matrix: np.ndarray) -> np.ndarray:
    """Homogeneous transform (4, 4) -> UR pose (6,)."""
    m = np.asarray(matrix, dtype=float)
    return np.concatenate([m[:3, 3], matrix_to_rotvec(m[:3, :3])])


def compose(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a * b``: pose b expressed in frame a, returned in a's parent frame (UR ``pose_trans``)."""
    return matrix_to_pose(pose_to_matrix(a) @ pose_to_matrix(b))


def inverse(pose: np.ndarray) -> np.ndarray:
    pose = np.asarray(pose, dtype=float)
    rt = rotvec_to_matrix(pose[3:6]).T
    return np.concatenate([-(rt @ pose[:3]), matrix_to_rotvec(rt)])


def relative(base: np.ndarray, target: np.ndarray) -> np.ndarray:
    """The pose of ``target`` in the frame of ``base``: ``inverse(base) * target``."""
    return compose(inverse(base), target)


def rotation_angle(rotvec: np.ndarray) -> float:
    return float(np.linalg.norm(rotvec))


def orientation_error(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Rotation vector (3,) in the base frame that turns orientation of pose a into that of pose b."""
    ra = rotvec_to_matrix(np.asarray(a, dtype=float)[3:6])
    rb = rotvec_to_matrix(np.asarray(b, dtype=float)[3:6])
    return matrix_to_rotvec(rb @ ra.T)


def apply_delta(pose: np.ndarray, delta: np.ndarray) -> np.ndarray:
    """Apply a servo delta ``[dx, dy, dz, drx, dry, drz]`` given in the base frame: the translation is
    added, the rotation vector is pre-multiplied (a rotation about base-frame axes at the TCP)."""
    pose = np.asarray(pose, dtype=float)
    delta = np.asarray(delta, dtype=float)
    r = rotvec_to_matrix(delta[3:6]) @ rotvec_to_matrix(pose[3:6])
    return np.concatenate([pose[:3] + delta[:3], matrix_to_rotvec(r)])


def delta_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Inverse of :func:`apply_delta`: the base-frame delta that moves pose a to pose b."""
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    return np.concatenate([b[:3] - a[:3], orientation_error(a, b)])


def slerp_rotvec(a: np.ndarray, b: np.ndarray, t: float) -> np.ndarray:
    """Spherical interpolation between two orientations given as rotation vectors, t in [0, 1]."""
    ra = rotvec_to_matrix(a)
    rb = rotvec_to_matrix(b)
    step = matrix_to_rotvec(rb @ ra.T) * t
    return matrix_to_rotvec(rotvec_to_matrix(step) @ ra)


def interpolate(a: np.ndarray, b: np.ndarray, t: float) -> np.ndarray:
    """Linear in position, spherical in orientation."""
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    return np.concatenate([a[:3] + (b[:3] - a[:3]) * t, slerp_rotvec(a[3:6], b[3:6], t)])
