"""Cartesian arm control on the MuJoCo model: damped-least-squares IK on the TCP site Jacobian
(warm-started from the previous solution, a few iterations per call) feeding the UR5e's joint
position servos with velocity feed-forward. Gravity is cancelled on the arm bodies in the scene
(``gravcomp``), so the servos only fight inertia and contact.
"""

from __future__ import annotations

import mujoco
import numpy as np

from geometry import pose as P

from .config import SimConfig
from .errors import SceneError
from .scene import ARM_ACTUATORS, ARM_JOINTS, TCP_SITE

N_ARM = len(ARM_JOINTS)


class ArmController:
    """Owns the arm's joint targets. ``set_tcp_target`` solves IK and updates the servo targets."""

    def __init__(self, model: mujoco.MjModel, config: SimConfig):
        self._model = model
        self._config = config
        self._ik_data = mujoco.MjData(model)  # scratch state for IK; never stepped
        self._site = model.site(TCP_SITE).id
        joints = [model.joint(name) for name in ARM_JOINTS]
        self._qadr = np.array([j.qposadr[0] for j in joints])
        self._dofs = np.array([j.dofadr[0] for j in joints])
        self._act = np.array([model.actuator(name).id for name in ARM_ACTUATORS])
        self._lower = np.array([j.range[0] for j in joints])
        self._upper = np.array([j.range[1] for j in joints])
        if not np.all(model.jnt_limited[[j.id for j in joints]]):
            raise SceneError("arm joints must be limited")
        self.q_target = np.zeros(N_ARM)
        self.qd_target = np.zeros(N_ARM)
        self._integral = np.zeros(N_ARM)  # (6,) rad of ctrl offset
        self._last_time: float | None = None

    def hold(self, q: np.ndarray) -> None:
        self.q_target = np.array(q, dtype=float)
        self.qd_target[:] = 0.0
        self._integral[:] = 0.0
        self._last_time = None

    def set_joint_target(self, q: np.ndarray, qd: np.ndarray | None = None) -> bool:
        q = np.asarray(q, dtype=float)
        if q.shape != (N_ARM,) or np.any(q < self._lower) or np.any(q > self._upper):
            return False
        self.q_target = q.copy()
        self.qd_target = np.zeros(N_ARM) if qd is None else np.asarray(qd, dtype=float)
        self._last_time = None
        return True

    def set_tcp_target(self, pose: np.ndarray, now: float, velocity: np.ndarray | None = None) -> bool:
        """IK toward ``pose`` (6,) from the current target. False (target unchanged) if unreachable."""
        q, ok = self.solve(np.asarray(pose, dtype=float), self.q_target)
        if not ok:
            self.qd_target[:] = 0.0
            return False
        if velocity is not None:
            self.qd_target = np.linalg.lstsq(self._jacobian(q), np.asarray(velocity, dtype=float), rcond=None)[0]
        elif self._last_time is not None and now > self._last_time:
            self.qd_target = (q - self.q_target) / (now - self._last_time)
        else:
            self.qd_target[:] = 0.0
        self.q_target = q
        self._last_time = now
        return True

    def solve(self, pose: np.ndarray, q_start: np.ndarray) -> tuple[np.ndarray, bool]:
        """Damped least squares IK; warm iterations first, more only if the target moved far."""
        cfg = self._config
        q = q_start.copy()
        for i in range(cfg.ik_max_iterations):
            err = self._error(q, pose)  # (6,) position then rotation, base frame
            if np.linalg.norm(err[:3]) < cfg.ik_position_tolerance and np.linalg.norm(err[3:]) < cfg.ik_orientation_tolerance:
                return q, True
            near = np.linalg.norm(err[:3]) < 10 * cfg.ik_position_tolerance and np.linalg.norm(err[3:]) < 10 * cfg.ik_orientation_tolerance
            if i >= cfg.ik_iterations_per_call and near:
                return q, True  # tracking: residual is removed by the next calls
            jac = self._jacobian(q)  # (6, 6)
            dq = jac.T @ np.linalg.solve(jac @ jac.T + cfg.ik_damping * np.eye(6), err)
            dq = np.clip(dq, -cfg.ik_max_step, cfg.ik_max_step)
            q = np.clip(q + dq, self._lower, self._upper)
        return q_start, False

    def tcp_pose(self, q: np.ndarray) -> np.ndarray:
        self._forward(q)
        d = self._ik_data
        return np.concatenate([d.site_xpos[self._site], P.matrix_to_rotvec(d.site_xmat[self._site].reshape(3, 3))])

    def apply(self, data: mujoco.MjData) -> None:
        """Servo targets into ctrl: ``ctrl = q + (kv/kp) * qdot`` turns the PD into tracking of both;
        a clamped integral of the position error removes the steady deflection under contact loads."""
        cfg = self._config
        error = self.q_target - data.qpos[self._qadr]
        self._integral = np.clip(
            self._integral + cfg.servo_integral_gain * error * self._model.opt.timestep,
            -cfg.servo_integral_limit,
            cfg.servo_integral_limit,
        )
        data.ctrl[self._act] = self.q_target + cfg.servo_velocity_gain * self.qd_target + self._integral

    def joint_positions(self, data: mujoco.MjData) -> np.ndarray:
        return data.qpos[self._qadr].copy()

    def joint_velocities(self, data: mujoco.MjData) -> np.ndarray:
        return data.qvel[self._dofs].copy()

    def set_state(self, data: mujoco.MjData, q: np.ndarray) -> None:
        data.qpos[self._qadr] = q
        data.qvel[self._dofs] = 0.0

    def _forward(self, q: np.ndarray) -> None:
        d = self._ik_data
        d.qpos[self._qadr] = q
        mujoco.mj_kinematics(self._model, d)
        mujoco.mj_comPos(self._model, d)

    def _error(self, q: np.ndarray, pose: np.ndarray) -> np.ndarray:
        current = self.tcp_pose(q)
        return np.concatenate([pose[:3] - current[:3], P.orientation_error(current, pose)])

    def _jacobian(self, q: np.ndarray) -> np.ndarray:
        self._forward(q)
        jacp = np.zeros((3, self._model.nv))
        jacr = np.zeros((3, self._model.nv))
        mujoco.mj_jacSite(self._model, self._ik_data, jacp, jacr, self._site)
        return np.vstack([jacp[:, self._dofs], jacr[:, self._dofs]])
