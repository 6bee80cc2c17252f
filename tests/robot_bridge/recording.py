"""Test helper: run a MotionExecutor and record what it commands."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from geometry import pose as P
from services.robot_bridge.motion import MotionExecutor, Setpoint

MAX_TICKS = 200_000  # 400 s of motion at 2 ms: any test motion ends long before


@dataclass
class Record:
    dt: float
    setpoints: list[Setpoint] = field(default_factory=list)

    @property
    def poses(self) -> np.ndarray:  # (T, 6)
        return np.array([s.pose for s in self.setpoints])

    @property
    def velocities(self) -> np.ndarray:  # (T, 6)
        return np.array([s.velocity for s in self.setpoints])

    def gripper_events(self) -> list[tuple[int, float]]:
        return [(i, s.gripper) for i, s in enumerate(self.setpoints) if s.gripper is not None]

    def linear_derivatives(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Finite-difference norms of velocity, acceleration and jerk of the TCP position."""
        positions = np.concatenate([self.poses[:, :3]] + [self.poses[-1:, :3]] * 3)  # rest after the end
        v = np.diff(positions, axis=0) / self.dt
        a = np.diff(v, axis=0) / self.dt
        j = np.diff(a, axis=0) / self.dt
        return (np.linalg.norm(x, axis=1) for x in (v, a, j))

    def angular_speeds(self) -> np.ndarray:
        """Finite-difference angular speed (T,), from the angle between consecutive orientations."""
        q = _quats(np.concatenate([self.poses, self.poses[-1:]])[:, 3:])  # (T + 1, 4)
        dot = np.abs(np.sum(q[:-1] * q[1:], axis=1))  # cos(angle / 2)
        cross = np.linalg.norm(q[:-1, :1] * q[1:, 1:] - q[1:, :1] * q[:-1, 1:] - np.cross(q[:-1, 1:], q[1:, 1:]),
                               axis=1)
        return 2.0 * np.arctan2(cross, dot) / self.dt


def run(ex: MotionExecutor, record: Record | None = None, settle_gripper: bool = True,
        ticks: int = MAX_TICKS) -> Record:
    """Tick until the executor is inactive (or ``ticks`` ran), settling the gripper on each action."""
    record = record or Record(ex.dt)
    for _ in range(ticks):
        sp = ex.tick()
        record.setpoints.append(sp)
        if sp.gripper is not None and settle_gripper:
            ex.gripper_settled()
        if not sp.active:
            break
    return record


def _quats(rotvecs: np.ndarray) -> np.ndarray:
    """Rotation vectors (T, 3) -> unit quaternions (T, 4) [w, x, y, z]."""
    angle = np.linalg.norm(rotvecs, axis=1, keepdims=True)  # (T, 1)
    scale = np.where(angle > 1e-12, np.sin(0.5 * angle) / np.maximum(angle, 1e-12), 0.5)
    return np.concatenate([np.cos(0.5 * angle), scale * rotvecs], axis=1)


def same_pose(a: np.ndarray, b: np.ndarray, tol: float = 1e-9) -> bool:
    return bool(np.allclose(P.pose_to_matrix(a), P.pose_to_matrix(b), atol=tol))
