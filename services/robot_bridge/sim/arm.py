"""Cartesian arm control on the MuJoCo model: damped-least-squares IK on the TCP site Jacobian
(warm-started from the previous solution, a few iterations per call) feeding the UR5e's joint
position servos with velocity feed-forward. Gravity is cancelled on the arm bodies in the scene
(``gravcomp``), so the servos only fight inertia and contact.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np

from geometry import pose as P

from .config import SimConfig
from .errors import SceneError
from .scene import ARM_ACTUATORS, ARM_JOINTS, TCP_SITE

N_ARM = len(ARM_JOINTS)


class ArmController:
    """Owns the arm's joint targets. ``set_tcp_target`` solves IK and updates the servo targets.

    The IK runs once per physics step, so its hot path avoids Python pose algebra and allocations:
    orientation errors come from MuJoCo's quaternion helpers on the site frame, the Jacobian is
    written into preallocated buffers from the same kinematics pass as the error, and a converged
    iteration stops before computing a Jacobian."""

    def __init__(self, model: mujoco.MjModel, config: SimConfig):
        self._model = model
        self._config = config
        self._ik_data = mujoco.MjData(model)  # scratch state for IK; never stepped
        self._kinematics_q = np.full(6, np.nan)  # the joints self._ik_data's kinematics were computed for
        self._site = model.site(TCP_SITE).id
        joints = [model.joint(name) for name in ARM_JOINTS]
        self._qadr = np.array([j.qposadr[0] for j in joints])
        self._dofs = np.array([j.dofadr[0] for j in joints])
        self._act = np.array([model.actuator(name).id for name in ARM_ACTUATORS])
        self._lower = np.array([j.range[0] for j in joints])
        self._upper = np.array([j.range[1] for j in joints])
        if not np.all(model.jnt_limited[[j.id for j in joints]]):
            raise SceneError("arm joints must be limited")
        # Contiguous index ranges become slices (views, no fancy-index copies in the hot path).
        self._qsel = _as_slice(self._qadr)
        self._dsel = _as_slice(self._dofs)
        self._asel = _as_slice(self._act)
        self.q_target = np.zeros(N_ARM)
        self.qd_target = np.zeros(N_ARM)
        self._integral = np.zeros(N_ARM)  # (6,) rad of ctrl offset
        self._last_time: float | None = None
        # IK scratch buffers.
        self._site_pos = self._ik_data.site_xpos[self._site]  # (3,) views into the scratch data
        self._site_mat = self._ik_data.site_xmat[self._site]  # (9,)
        self._jacp = np.zeros((3, model.nv))
        self._jacr = np.zeros((3, model.nv))
        self._jac = np.zeros((6, N_ARM))
        self._err = np.zeros(6)
        self._err_pos = self._err[:3]
        self._err_rot = self._err[3:]
        self._quat_goal = np.zeros(4)
        self._quat_cur = np.zeros(4)
        self._quat_inv = np.zeros(4)
        self._quat_err = np.zeros(4)
        self._damping = config.ik_damping * np.eye(6)
        self._servo_error = np.zeros(N_ARM)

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
            self.qd_target = self._joint_velocity(q, np.asarray(velocity, dtype=float))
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
        pos_tol2 = cfg.ik_position_tolerance**2
        rot_tol2 = cfg.ik_orientation_tolerance**2
        near_pos2 = 100.0 * pos_tol2  # (10 x tolerance)^2
        near_rot2 = 100.0 * rot_tol2
        warm = cfg.ik_iterations_per_call
        _rotvec_to_quat(pose[3], pose[4], pose[5], self._quat_goal)
        goal_pos = pose[:3]
        err, jac, jacp, jacr, dsel = self._err, self._jac, self._jacp, self._jacr, self._dsel
        q = np.array(q_start, dtype=float)
        for i in range(cfg.ik_max_iterations):
            self._kinematics(q)
            self._pose_error(goal_pos)  # fills err (6,): position then rotation, base frame
            ex, ey, ez, rx, ry, rz = err.tolist()
            e_pos2 = ex * ex + ey * ey + ez * ez
            e_rot2 = rx * rx + ry * ry + rz * rz
            if e_pos2 < pos_tol2 and e_rot2 < rot_tol2:
                return q, True
            if i >= warm and e_pos2 < near_pos2 and e_rot2 < near_rot2:
                return q, True  # tracking: residual is removed by the next calls
            mujoco.mj_comPos(self._model, self._ik_data)
            mujoco.mj_jacSite(self._model, self._ik_data, jacp, jacr, self._site)
            jac[:3] = jacp[:, dsel]
            jac[3:] = jacr[:, dsel]
            dq = jac.T @ np.linalg.solve(jac @ jac.T + self._damping, err)
            np.clip(dq, -cfg.ik_max_step, cfg.ik_max_step, out=dq)
            q += dq
            np.clip(q, self._lower, self._upper, out=q)
        return q_start, False

    def tcp_pose(self, q: np.ndarray) -> np.ndarray:
        self._kinematics(q)
        mujoco.mju_mat2Quat(self._quat_cur, self._site_mat)
        return np.concatenate([self._site_pos, P.quat_to_rotvec(self._quat_cur)])

    def apply(self, data: mujoco.MjData) -> None:
        """Servo targets into ctrl: ``ctrl = q + (kv/kp) * qdot`` turns the PD into tracking of both;
        a clamped integral of the position error removes the steady deflection under contact loads."""
        cfg = self._config
        error = self._servo_error
        np.subtract(self.q_target, data.qpos[self._qsel], out=error)
        error *= cfg.servo_integral_gain * self._model.opt.timestep
        self._integral += error
        np.clip(self._integral, -cfg.servo_integral_limit, cfg.servo_integral_limit, out=self._integral)
        data.ctrl[self._asel] = self.q_target + cfg.servo_velocity_gain * self.qd_target + self._integral

    def joint_positions(self, data: mujoco.MjData) -> np.ndarray:
        return data.qpos[self._qadr].copy()

    def joint_velocities(self, data: mujoco.MjData) -> np.ndarray:
        return data.qvel[self._dofs].copy()

    def set_state(self, data: mujoco.MjData, q: np.ndarray) -> None:
        data.qpos[self._qadr] = q
        data.qvel[self._dofs] = 0.0

    def _kinematics(self, q: np.ndarray) -> None:
        if np.array_equal(q, self._kinematics_q):
            return  # e.g. the Jacobian at the pose IK just converged at
        self._ik_data.qpos[self._qsel] = q
        mujoco.mj_kinematics(self._model, self._ik_data)
        self._kinematics_q[:] = q

    def _pose_error(self, goal_pos: np.ndarray) -> None:
        """``self._err`` = goal - current: position, then the base-frame rotation vector turning the
        current TCP orientation into the goal's (``q_goal * conj(q_current)``, shortest way)."""
        np.subtract(goal_pos, self._site_pos, out=self._err_pos)
        mujoco.mju_mat2Quat(self._quat_cur, self._site_mat)
        mujoco.mju_negQuat(self._quat_inv, self._quat_cur)
        mujoco.mju_mulQuat(self._quat_err, self._quat_goal, self._quat_inv)
        mujoco.mju_quat2Vel(self._err_rot, self._quat_err, 1.0)

    def _jacobian(self, q: np.ndarray) -> np.ndarray:
        """(6, 6) TCP site Jacobian (linear rows, then angular) at ``q``."""
        self._kinematics(q)
        mujoco.mj_comPos(self._model, self._ik_data)
        mujoco.mj_jacSite(self._model, self._ik_data, self._jacp, self._jacr, self._site)
        return np.vstack([self._jacp[:, self._dsel], self._jacr[:, self._dsel]])

    def _joint_velocity(self, q: np.ndarray, velocity: np.ndarray) -> np.ndarray:
        jac = self._jacobian(q)
        try:
            return np.linalg.solve(jac, velocity)
        except np.linalg.LinAlgError:  # singular: the least-squares (minimum norm) answer
            return np.linalg.lstsq(jac, velocity, rcond=None)[0]


def _as_slice(index: np.ndarray) -> slice | np.ndarray:
    """A slice when ``index`` is a contiguous increasing range (view indexing), else the array."""
    if len(index) and np.array_equal(index, np.arange(index[0], index[0] + len(index))):
        return slice(int(index[0]), int(index[0]) + len(index))
    return index


def _rotvec_to_quat(rx: float, ry: float, rz: float, out: np.ndarray) -> None:
    """Rotation vector -> MuJoCo quaternion ``[w, x, y, z]`` into ``out`` (4,)."""
    angle = math.sqrt(rx * rx + ry * ry + rz * rz)
    if angle < 1e-9:
        out[:] = (1.0, 0.5 * rx, 0.5 * ry, 0.5 * rz)
        mujoco.mju_normalize4(out)
        return
    s = math.sin(0.5 * angle) / angle
    out[:] = (math.cos(0.5 * angle), s * rx, s * ry, s * rz)
