"""Pose algebra in the UR convention: a pose is ``[x, y, z, rx, ry, rz]`` with the rotation as an
axis-angle (rotation) vector, expressed in the robot base frame. Pure numpy, no simulator.

Shapes: a pose is (6,), a rotation vector (3,), a rotation matrix (3, 3), a homogeneous transform (4, 4).
"""

from __future__ import annotations

import numpy as np

_SMALL_ANGLE = 1e-9


def rotvec_to_matrix(rotvec: np.ndarray) -> np.ndarray:
    """Rodrigues' formula: rotation vector (3,) -> rotation matrix (3, 3)."""
    rotvec = np.asarray(rotvec, dtype=float)
    angle = float(np.linalg.norm(rotvec))
    if angle < _SMALL_ANGLE:
        k = _skew(rotvec)
        return np.eye(3) + k
    axis = rotvec / angle
    k = _skew(axis)
    return np.eye(3) + np.sin(angle) * k + (1.0 - np.cos(angle)) * (k @ k)


def matrix_to_rotvec(matrix: np.ndarray) -> np.ndarray:
    """Rotation matrix (3, 3) -> rotation vector (3,) with angle in [0, pi]."""
    return quat_to_rotvec(matrix_to_quat(matrix))


def matrix_to_quat(matrix: np.ndarray) -> np.ndarray:
    """Rotation matrix (3, 3) -> unit quaternion (4,) as ``[w, x, y, z]`` with w >= 0."""
    m = np.asarray(matrix, dtype=float)
    trace = m[0, 0] + m[1, 1] + m[2, 2]
    if trace > 0.0:
        s = 2.0 * np.sqrt(trace + 1.0)
        q = np.array([0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s])
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = 2.0 * np.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        q = np.array([(m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s])
    elif m[1, 1] > m[2, 2]:
        s = 2.0 * np.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
        q = np.array([(m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s])
    else:
        s = 2.0 * np.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
        q = np.array([(m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s])
    q /= np.linalg.norm(q)
    return q if q[0] >= 0.0 else -q


def quat_to_rotvec(quat: np.ndarray) -> np.ndarray:
    """Unit quaternion ``[w, x, y, z]`` -> rotation vector (3,) with angle in [0, pi]."""
    q = np.asarray(quat, dtype=float)
    if q[0] < 0.0:
        q = -q
    sin_half = float(np.linalg.norm(q[1:]))
    if sin_half < _SMALL_ANGLE:
        return 2.0 * q[1:]
    angle = 2.0 * np.arctan2(sin_half, q[0])
    return q[1:] / sin_half * angle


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
    return matrix_to_pose(np.linalg.inv(pose_to_matrix(pose)))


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


def _skew(v: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])
