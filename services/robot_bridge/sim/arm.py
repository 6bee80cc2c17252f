"""Cartesian arm control on the MuJoCo model: damped-least-squares IK on the TCP site Jacobian
(warm-started from the previous solution, a few iterations per call) feeding the UR5e's joint
position servos with velocity feed-forward. Gravity is cancelled on the arm bodies in the scene
(``gravcomp``), so the servos only fight inertia and contact.

The joint servo is the MuJoCo position actuator (PD, ``kp`` and ``kv`` per joint; the scene stiffens
the Menagerie gains by ``servo_stiffness_scale``, see :mod:`.scene`) plus velocity feed-forward in its
ctrl and a clamped integral of the position error. A target is a setpoint for the coming control period,
as a UR's ``servoj``/``servoL`` target is, reached at the period's end: over a period of several physics
steps the servo's reference comes up to the target along the target's joint velocity, step by step (as
a UR's controller interpolates toward its setpoint over ``servoj``'s time), so a stream of 4 ms setpoints
gives the servo the references a stream of 2 ms ones would. When the caller stops sending
targets (a stop, an estop, a dead stream), the servo does what a UR's ``servoStop`` does: it decelerates
from the last commanded joint velocity along the same joint-space direction at a bounded rate and then
holds still.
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


# Targets closer together than this many physics steps are one stream (the bridge sets one per step).
_STREAM_GAP_PERIODS = 4

class ArmController:
    """Owns the arm's joint targets. ``set_tcp_target`` solves IK and updates the servo targets.

    The IK runs once per physics step, so its hot path makes few MuJoCo calls (each releases and
    retakes the GIL, which costs microseconds when other threads want it): one ``mj_kinematics`` per
    iteration; the orientation error is quaternion algebra on Python floats from the body quaternion
    that pass computed, and the Jacobian of the hinge joints comes from the joint axes and anchors of
    the same pass (``axis x (p_tcp - anchor)``, ``axis``: what ``mj_jacSite`` returns, without its
    ``mj_comPos``). A converged iteration stops before computing a Jacobian."""

    def __init__(self, model: mujoco.MjModel, config: SimConfig):
        self._model = model
        self._config = config
        self._dt = float(model.opt.timestep)
        self._ik_data = mujoco.MjData(model)  # scratch state for IK; never stepped
        self._kinematics_q = b""  # the joints (bytes of the float64 array) self._ik_data's kinematics are for
        self._site = model.site(TCP_SITE).id
        self._site_body = int(model.site_bodyid[self._site])
        local = model.site_quat[self._site]
        self._site_quat = None if np.allclose(local, [1.0, 0.0, 0.0, 0.0], atol=0.0) else tuple(local.tolist())
        joints = [model.joint(name) for name in ARM_JOINTS]
        if any(model.jnt_type[j.id] != mujoco.mjtJoint.mjJNT_HINGE for j in joints):
            raise SceneError("arm joints must be hinges")
        self._qadr = np.array([j.qposadr[0] for j in joints])
        self._dofs = np.array([j.dofadr[0] for j in joints])
        self._jnt = _as_slice(np.array([j.id for j in joints]))
        self._act = np.array([model.actuator(name).id for name in ARM_ACTUATORS])
        self._lower = np.array([j.range[0] for j in joints])
        self._upper = np.array([j.range[1] for j in joints])
        if not np.all(model.jnt_limited[[j.id for j in joints]]):
            raise SceneError("arm joints must be limited")
        # ctrl = q + (kv / kp) * qdot turns the position actuator's PD into tracking of both (per joint).
        kp = model.actuator_gainprm[self._act, 0]
        kv = -model.actuator_biasprm[self._act, 2]
        if np.any(kp <= 0.0) or np.any(kv < 0.0) or np.any(np.abs(model.actuator_biasprm[self._act, 1] + kp) > 1e-9):
            raise SceneError("arm actuators must be position servos (gain kp, bias -kp q - kv qdot)")
        self._velocity_gain = kv / kp  # (6,) s
        # The integral's torque authority stays that of the clamp at the Menagerie gains.
        self._integral_limit = config.servo_integral_limit / config.servo_stiffness_scale
        # Contiguous index ranges become slices (views, no fancy-index copies in the hot path).
        self._qsel = _as_slice(self._qadr)
        self._dsel = _as_slice(self._dofs)
        self._asel = _as_slice(self._act)
        self.q_target = np.zeros(N_ARM)
        self.qd_target = np.zeros(N_ARM)
        self._integral = np.zeros(N_ARM)  # (6,) rad of ctrl offset
        self._last_time: float | None = None
        self._fresh = False  # a target was set since the last control period began
        self._period_steps = 1  # physics steps of the control period under way
        self._substep = 0  # physics steps of it the servo has run
        self._stop_decel = np.zeros(N_ARM)  # (6,) rad/s^2 of the stream-end stop under way
        self._stop_steps = 0  # physics steps left in it
        # IK scratch buffers.
        self._site_pos = self._ik_data.site_xpos[self._site]  # (3,) views into the scratch data
        self._body_quat = self._ik_data.xquat[self._site_body]  # (4,)
        if not isinstance(self._jnt, slice):
            raise SceneError("arm joints must be consecutive in the model")
        self._axes = self._ik_data.xaxis[self._jnt]  # (6, 3) views
        self._anchors = self._ik_data.xanchor[self._jnt]  # (6, 3)
        self._lever = np.zeros((N_ARM, 3))
        self._jac = np.zeros((6, N_ARM))
        self._err = np.zeros(6)
        self._goal = (1.0, 0.0, 0.0, 0.0)
        self._damping = config.ik_damping * np.eye(6)
        self._servo_error = np.zeros(N_ARM)

    # --- targets ---------------------------------------------------------------------------------

    def hold(self, q: np.ndarray) -> None:
        self.q_target = np.array(q, dtype=float)
        self.qd_target[:] = 0.0
        self._integral[:] = 0.0
        self._last_time = None
        self._refresh()

    def set_joint_target(self, q: np.ndarray, qd: np.ndarray | None = None) -> bool:
        q = np.asarray(q, dtype=float)
        if q.shape != (N_ARM,) or np.any(q < self._lower) or np.any(q > self._upper):
            return False
        self.q_target = q.copy()
        self.qd_target = np.zeros(N_ARM) if qd is None else np.asarray(qd, dtype=float)
        self._last_time = None
        self._refresh()
        return True

    def set_tcp_target(self, pose: np.ndarray, now: float, velocity: np.ndarray | None = None,
                       jump: bool = False) -> bool:
        """IK toward ``pose`` (6,) from the current target. False (target unchanged) if unreachable, or
        reachable only with a joint faster than ``max_joint_speed`` (while a stream runs, or to follow
        ``velocity``), or farther than ``max_joint_start_step`` from the target as a stream begins
        (``jump``: a far target on purpose, for a probe that then steps the physics there): no fresh
        target for this period, so the servo stops as at the end of a stream."""
        q, ok = self.solve(np.asarray(pose, dtype=float), self.q_target)
        if not ok:
            return False
        step = float(np.abs(q - self.q_target).max())
        since = None if self._last_time is None else now - self._last_time
        streaming = since is not None and 0.0 < since <= _STREAM_GAP_PERIODS * self._dt
        limit = self._config.max_joint_speed
        if streaming and step > limit * since:
            return False  # another IK branch (an elbow flip), not a motion the arm can make
        if not streaming and not jump and step > self._config.max_joint_start_step:
            return False  # a stream's first target is where the arm is: this one is another IK branch
        if velocity is not None:
            qd = self._joint_velocity(q, np.asarray(velocity, dtype=float))
        else:
            qd = (q - self.q_target) / since if streaming else np.zeros(N_ARM)
        if not jump and float(np.abs(qd).max()) > limit:
            return False  # near a singularity: the TCP's velocity needs joints faster than the arm's
        self.qd_target = qd
        self.q_target = q
        self._last_time = now
        self._refresh()
        return True

    def _refresh(self) -> None:
        self._fresh = True
        self._stop_steps = 0
        self._substep = 0

    # --- the servo -------------------------------------------------------------------------------

    def begin_period(self, steps: int = 1) -> None:
        """A control period of ``steps`` physics steps starts (``SimCell.step``). Without a fresh target
        since the last one, the stream has ended: stop from the last commanded joint velocity (a UR's
        ``servoStop``), all joints together so the arm keeps its direction, at the tool's
        ``servo_stop_decel`` (m/s^2) and at most ``servo_stop_joint_decel`` (rad/s^2) on any joint, then
        hold there."""
        self._period_steps, self._substep = steps, 0
        if self._fresh:
            self._fresh = False
            return
        if self._stop_steps > 0 or not self.qd_target.any():
            return
        cfg = self._config
        tool_speed = float(np.linalg.norm(self._jacobian(self.q_target)[:3] @ self.qd_target))
        duration = max(tool_speed / cfg.servo_stop_decel,
                       float(np.max(np.abs(self.qd_target))) / cfg.servo_stop_joint_decel)
        self._stop_steps = max(1, math.ceil(duration / self._dt - 1e-9))
        self._stop_decel = self.qd_target / (self._stop_steps * self._dt)
        self._last_time = None  # the next target's finite-difference velocity must not span the stop

    def apply(self, data: mujoco.MjData) -> None:
        """Servo targets into ctrl: ``ctrl = q + (kv/kp) * qdot`` turns the PD into tracking of both;
        a clamped integral of the position error removes the steady deflection under contact loads.
        The reference is the target less its velocity times the physics steps left in the period (the
        target at the period's last step); during a stream-end stop the target itself decelerates by one
        physics step first."""
        dt = self._dt
        if self._stop_steps > 0:
            self._stop_steps -= 1
            if self._stop_steps == 0:
                self.q_target += 0.5 * dt * self.qd_target
                self.qd_target = np.zeros(N_ARM)
            else:
                self.q_target += dt * self.qd_target - (0.5 * dt * dt) * self._stop_decel
                self.qd_target = self.qd_target - dt * self._stop_decel
            self.q_target.clip(self._lower, self._upper, out=self.q_target)
            reference = self.q_target
        else:
            left = self._period_steps - 1 - self._substep
            reference = self.q_target - (left * dt) * self.qd_target if left > 0 else self.q_target
        self._substep += 1
        cfg = self._config
        error = self._servo_error
        np.subtract(reference, data.qpos[self._qsel], out=error)
        error *= cfg.servo_integral_gain * dt
        self._integral += error
        self._integral.clip(-self._integral_limit, self._integral_limit, out=self._integral)
        data.ctrl[self._asel] = reference + self._velocity_gain * self.qd_target + self._integral

    @property
    def stopping(self) -> bool:
        """A stream-end stop is under way."""
        return self._stop_steps > 0

    # --- IK --------------------------------------------------------------------------------------

    def solve(self, pose: np.ndarray, q_start: np.ndarray) -> tuple[np.ndarray, bool]:
        """Damped least squares IK; warm iterations first, more only if the target moved far."""
        cfg = self._config
        pos_tol2 = cfg.ik_position_tolerance**2
        rot_tol2 = cfg.ik_orientation_tolerance**2
        near_pos2 = 100.0 * pos_tol2  # (10 x tolerance)^2
        near_rot2 = 100.0 * rot_tol2
        warm = cfg.ik_iterations_per_call
        px, py, pz, rx, ry, rz = pose.tolist()
        self._goal = _rotvec_to_quat(rx, ry, rz)
        goal_pos = (px, py, pz)
        err, jac = self._err, self._jac
        q = np.array(q_start, dtype=float)
        for i in range(cfg.ik_max_iterations):
            self._kinematics(q)
            ex, ey, ez, rx, ry, rz = self._pose_error(goal_pos)  # position then rotation, base frame
            e_pos2 = ex * ex + ey * ey + ez * ez
            e_rot2 = rx * rx + ry * ry + rz * rz
            if e_pos2 < pos_tol2 and e_rot2 < rot_tol2:
                return q, True
            if i >= warm and e_pos2 < near_pos2 and e_rot2 < near_rot2:
                return q, True  # tracking: residual is removed by the next calls
            err[:] = (ex, ey, ez, rx, ry, rz)
            self._fill_jacobian()
            dq = jac.T @ np.linalg.solve(jac @ jac.T + self._damping, err)
            dq.clip(-cfg.ik_max_step, cfg.ik_max_step, out=dq)
            q += dq
            q.clip(self._lower, self._upper, out=q)
        return q_start, False

    def tcp_pose(self, q: np.ndarray) -> np.ndarray:
        self._kinematics(q)
        return np.concatenate([self._site_pos, P.quat_to_rotvec(np.array(self._tcp_quat()))])

    def joint_positions(self, data: mujoco.MjData) -> np.ndarray:
        return data.qpos[self._qadr].copy()

    def joint_velocities(self, data: mujoco.MjData) -> np.ndarray:
        return data.qvel[self._dofs].copy()

    def set_state(self, data: mujoco.MjData, q: np.ndarray) -> None:
        data.qpos[self._qadr] = q
        data.qvel[self._dofs] = 0.0

    def _kinematics(self, q: np.ndarray) -> None:
        key = q.tobytes()
        if key == self._kinematics_q:
            return  # e.g. the Jacobian at the pose IK just converged at
        self._ik_data.qpos[self._qsel] = q
        mujoco.mj_kinematics(self._model, self._ik_data)
        self._kinematics_q = key

    def _tcp_quat(self) -> tuple[float, float, float, float]:
        """Orientation of the TCP site (w, x, y, z) from the last kinematics pass."""
        q = tuple(self._body_quat.tolist())
        return q if self._site_quat is None else _mul(q, self._site_quat)

    def _pose_error(self, goal_pos: tuple[float, float, float]) -> tuple[float, ...]:
        """goal - current: position, then the base-frame rotation vector turning the current TCP
        orientation into the goal's (``q_goal * conj(q_current)``, shortest way; ``mju_quat2Vel``)."""
        x, y, z = self._site_pos.tolist()
        cw, cx, cy, cz = self._tcp_quat()
        w, ax, ay, az = _mul(self._goal, (cw, -cx, -cy, -cz))
        s = math.sqrt(ax * ax + ay * ay + az * az)
        if s < 1e-15:
            return goal_pos[0] - x, goal_pos[1] - y, goal_pos[2] - z, 0.0, 0.0, 0.0
        angle = 2.0 * math.atan2(s, w)
        if angle > math.pi:
            angle -= 2.0 * math.pi
        k = angle / s
        return goal_pos[0] - x, goal_pos[1] - y, goal_pos[2] - z, ax * k, ay * k, az * k

    def _fill_jacobian(self) -> None:
        """``self._jac`` (6, 6) = TCP Jacobian (linear rows, then angular) at the last kinematics pass:
        hinge ``j`` moves the TCP at ``axis_j x (p_tcp - anchor_j)`` and turns it at ``axis_j``."""
        a, r, jac = self._axes, self._lever, self._jac
        np.subtract(self._site_pos, self._anchors, out=r)
        jac[0] = a[:, 1] * r[:, 2] - a[:, 2] * r[:, 1]
        jac[1] = a[:, 2] * r[:, 0] - a[:, 0] * r[:, 2]
        jac[2] = a[:, 0] * r[:, 1] - a[:, 1] * r[:, 0]
        jac[3:] = a.T

    def _jacobian(self, q: np.ndarray) -> np.ndarray:
        """(6, 6) TCP site Jacobian (linear rows, then angular) at ``q``."""
        self._kinematics(q)
        self._fill_jacobian()
        return self._jac.copy()

    def _joint_velocity(self, q: np.ndarray, velocity: np.ndarray) -> np.ndarray:
        self._kinematics(q)
        self._fill_jacobian()
        try:
            return np.linalg.solve(self._jac, velocity)
        except np.linalg.LinAlgError:  # singular: the least-squares (minimum norm) answer
            return np.linalg.lstsq(self._jac, velocity, rcond=None)[0]


def _as_slice(index: np.ndarray) -> slice | np.ndarray:
    """A slice when ``index`` is a contiguous increasing range (view indexing), else the array."""
    if len(index) and np.array_equal(index, np.arange(index[0], index[0] + len(index))):
        return slice(int(index[0]), int(index[0]) + len(index))
    return index


def _mul(a: tuple[float, ...], b: tuple[float, ...]) -> tuple[float, float, float, float]:
    """Quaternion product ``a * b`` (w, x, y, z), as ``mju_mulQuat``."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw)


def _rotvec_to_quat(rx: float, ry: float, rz: float) -> tuple[float, float, float, float]:
    """Rotation vector -> unit quaternion ``(w, x, y, z)``."""
    angle = math.sqrt(rx * rx + ry * ry + rz * rz)
    if angle < 1e-9:
        w, x, y, z = 1.0, 0.5 * rx, 0.5 * ry, 0.5 * rz
        n = math.sqrt(w * w + x * x + y * y + z * z)
        return w / n, x / n, y / n, z / n
    s = math.sin(0.5 * angle) / angle
    return math.cos(0.5 * angle), s * rx, s * ry, s * rz
