"""Servo action chunks: an open-loop reference of base-frame deltas, tracked by a 6-DoF ruckig filter.

Coordinates of the filter: position (3,) and the rotation vector of ``R * R_anchor^T`` (3,), where the
anchor is the filter's own orientation when the chunk starts; a new chunk re-anchors, so the rotation
coordinates stay small and their rate equals the base-frame angular velocity up to O(angle * rate).
The filter is per-axis (no synchronisation): per-axis bounds of ``norm / sqrt(3)`` keep the norms of
linear and angular velocity, acceleration and jerk within :class:`MotionLimits`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from ruckig import InputParameter, Ruckig, RuckigError, Synchronization, Trajectory

from geometry import pose as P
from services.robot_bridge.motion import _so3
from services.robot_bridge.motion.brake import Brake
from services.robot_bridge.motion.errors import InvalidChunk, PlanningFailed
from services.robot_bridge.motion.limits import MotionLimits

AXIS_SHARE = 1.0 / math.sqrt(3.0)  # per-axis bound as a share of a vector-norm limit
BRAKING_SHARE = 0.5  # of the per-axis accel, used by the reference's braking curve before a chunk ends
MAX_CHUNK_TURN = 2.5  # rad, farthest a chunk's reference may turn from the anchor (log chart < pi)

# Filter state: position (6,), velocity (6,), acceleration (6,) in anchor coordinates.
FilterState = tuple[list[float], list[float], list[float]]


@dataclass(frozen=True)
class Chunk:
    """A validated servo chunk: the reference poses it steps through and the gripper per step."""

    poses: np.ndarray  # (N + 1, 6) reference poses, poses[0] = reference at chunk start
    gripper: np.ndarray  # (N,) gripper command of each step, in [0, 1]
    step_dt: float  # s, time to reach each next reference pose


def make_chunk(deltas, gripper, step_dt: float, start_pose: np.ndarray, limits: MotionLimits) -> Chunk:
    """Validate a chunk of base-frame deltas (N, 6) and gripper values (N,) and integrate its poses."""
    deltas = np.asarray(deltas, dtype=float)
    gripper = np.asarray(gripper, dtype=float).reshape(-1)
    if deltas.ndim != 2 or deltas.shape[1] != 6 or len(deltas) == 0 or gripper.shape != (len(deltas),):
        raise InvalidChunk(f"need deltas (N, 6) and gripper (N,), got {deltas.shape} and {gripper.shape}")
    if not (np.all(np.isfinite(deltas)) and np.all(np.isfinite(gripper))):
        raise InvalidChunk("chunk contains NaN or inf")
    if np.any(gripper < 0.0) or np.any(gripper > 1.0):
        raise InvalidChunk("gripper values must be in [0, 1]")
    if not (math.isfinite(step_dt) and limits.servo_min_step_dt <= step_dt <= limits.servo_max_step_dt):
        raise InvalidChunk(f"step dt {step_dt} outside [{limits.servo_min_step_dt}, {limits.servo_max_step_dt}]")
    if np.max(np.linalg.norm(deltas[:, :3], axis=1)) > limits.servo_max_step_translation:
        raise InvalidChunk("a step translates farther than servo_max_step_translation")
    if np.max(np.linalg.norm(deltas[:, 3:], axis=1)) > limits.servo_max_step_rotation:
        raise InvalidChunk("a step turns farther than servo_max_step_rotation")
    poses = [np.asarray(start_pose, dtype=float)]
    for delta in deltas:
        poses.append(P.apply_delta(poses[-1], delta))
    return Chunk(np.stack(poses), gripper, float(step_dt))


class ServoTracker:
    """Tracks one chunk's reference at a time; :meth:`start` replaces the remainder of the current one."""

    def __init__(self, limits: MotionLimits, dt: float, pose: np.ndarray, velocity: np.ndarray):
        self.dt = dt
        self._vmax = [limits.max_linear_speed * AXIS_SHARE] * 3 + [limits.max_angular_speed * AXIS_SHARE] * 3
        self._amax = [limits.max_linear_accel * AXIS_SHARE] * 3 + [limits.max_angular_accel * AXIS_SHARE] * 3
        self._jmax = [limits.max_linear_jerk * AXIS_SHARE] * 3 + [limits.max_angular_jerk * AXIS_SHARE] * 3
        self._ruckig, self._inp, self._trajectory = Ruckig(6), InputParameter(6), Trajectory(6)
        self._inp.synchronization = Synchronization.No
        self._vmin = [-v for v in self._vmax]
        self._amax_np = np.array(self._amax) * BRAKING_SHARE
        self._inp.max_velocity, self._inp.max_acceleration, self._inp.max_jerk = self._vmax, self._amax, self._jmax
        self._anchor = _so3.exp(*pose[3:6])
        self._set_state(list(pose[:3]) + [0.0] * 3, list(velocity), [0.0] * 6)
        self._ref = np.tile(np.concatenate([pose[:3], np.zeros(3)]), (2, 1))  # (N + 1, 6) anchor coords
        self._gripper, self._step_dt, self._t = np.zeros(0), 1.0, 0.0
        self._last_gripper: float | None = None
        self._brake: Brake | None = None
        self.finished = True

    def start(self, chunk: Chunk) -> None:
        """Re-anchor at the filter's orientation and follow the new chunk from now."""
        position, quat = self._current_pose()
        self._anchor = quat
        self._set_state(position + [0.0] * 3, list(self._inp.current_velocity), list(self._inp.current_acceleration))
        anchor_pose = np.array(position + list(_so3.log(quat)))
        turns = np.array([P.orientation_error(anchor_pose, p) for p in chunk.poses])  # (N + 1, 3)
        if np.max(np.linalg.norm(turns, axis=1)) > MAX_CHUNK_TURN:
            raise InvalidChunk("chunk turns too far from the current orientation")
        self._ref = np.concatenate([chunk.poses[:, :3], turns], axis=1)
        self._gripper, self._step_dt, self._t = chunk.gripper, chunk.step_dt, 0.0
        self._brake, self.finished = None, False

    def reference_pose(self) -> np.ndarray:
        """The open-loop reference pose (6,) now: where the next chunk continues from."""
        coords = self._reference(self._t)[0]
        quat = _so3.mul(_so3.exp(*coords[3:]), self._anchor)
        return np.array(list(coords[:3]) + list(_so3.log(quat)))

    def brake(self) -> None:
        """Start a controlled stop from the filter's current state."""
        inp = self._inp
        state = (inp.current_position, inp.current_velocity, inp.current_acceleration)
        self._brake = Brake(self.dt, state, self._amax, self._jmax)

    def tick(self) -> tuple[list[float], _so3.Quat, list[float], float | None]:
        """One tick: (position (3,), orientation, velocity (6,) [v, omega], gripper command or None)."""
        if self._brake is not None:
            position, velocity, accel = self._brake.step()
            self._set_state(list(position), list(velocity), list(accel))
            self.finished = self._brake.done
            return *self._current_pose(), list(velocity), None
        gripper = self._gripper_now(self._t)
        self._t += self.dt
        target, velocity = self._reference(self._t)
        self._inp.target_position, self._inp.target_velocity = target, velocity
        reached = self._update()
        self.finished = reached and self._t >= self._step_dt * (len(self._ref) - 1)
        return *self._current_pose(), list(self._inp.current_velocity), gripper

    def _reference(self, t: float) -> tuple[list[float], list[float]]:
        """Reference coordinates (6,) at t and their rate (6,), the rate capped so it can stop at the end."""
        steps = len(self._ref) - 1
        k = int(t / self._step_dt)
        if k >= steps:
            return self._ref[steps].tolist(), [0.0] * 6
        rate = (self._ref[k + 1] - self._ref[k]) / self._step_dt  # (6,)
        target = self._ref[k] + rate * (t - k * self._step_dt)  # (6,)
        room = np.maximum((self._ref[steps] - target) * np.sign(rate), 0.0)  # (6,) distance left to the end
        cap = np.minimum(self._vmax, np.sqrt(2.0 * self._amax_np * room))  # (6,) braking-curve speed
        return target.tolist(), np.clip(rate, -cap, cap).tolist()

    def _gripper_now(self, t: float) -> float | None:
        """The gripper command of the step under way at t, when it differs from the last one sent."""
        k = min(int(t / self._step_dt), len(self._gripper) - 1)
        if k < 0 or self._gripper[k] == self._last_gripper:
            return None
        self._last_gripper = float(self._gripper[k])
        return self._last_gripper

    def _update(self) -> bool:
        """Track (reference, reference velocity) without backing up; chase the pose alone if infeasible.

        Replans from the current state every tick and samples one dt ahead (explicit, instead of the
        online ``update``, whose internal clock drifted from its trajectory in some re-targeted cases).
        Returns True when the filter has reached its target.
        """
        inp = self._inp
        inp.min_velocity, inp.max_velocity = self._no_reversal_bounds(inp.target_velocity, inp.current_velocity)
        if not self._plan():
            inp.target_velocity, inp.min_velocity, inp.max_velocity = [0.0] * 6, self._vmin, self._vmax
            if not self._plan():
                raise PlanningFailed(f"servo tracking failed from {inp}")
        p, v, a = self._trajectory.at_time(self.dt)
        self._set_state(list(p), list(v), list(a))
        return self._trajectory.duration <= self.dt

    def _plan(self) -> bool:
        try:
            self._ruckig.calculate(self._inp, self._trajectory)
        except (RuckigError, ValueError):  # ValueError: an error code the binding cannot name
            return False
        return True

    def _no_reversal_bounds(self, target_v: list[float], current_v: list[float]) -> tuple[list[float], list[float]]:
        """Per-axis velocity bounds forbidding motion against the reference velocity's direction."""
        vmin, vmax = list(self._vmin), list(self._vmax)
        for i, v in enumerate(target_v):
            if v > 0.0:
                vmin[i] = min(0.0, current_v[i])
            elif v < 0.0:
                vmax[i] = max(0.0, current_v[i])
        return vmin, vmax

    def _set_state(self, position: list[float], velocity: list[float], accel: list[float]) -> None:
        self._inp.current_position, self._inp.current_velocity = position, velocity
        self._inp.current_acceleration = accel

    def _current_pose(self) -> tuple[list[float], _so3.Quat]:
        x = self._inp.current_position
        return list(x[:3]), _so3.mul(_so3.exp(x[3], x[4], x[5]), self._anchor)
