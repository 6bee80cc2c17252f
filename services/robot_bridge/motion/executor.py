"""The motion executor: blended paths, servo chunks and stops, one setpoint per physics tick.

The bridge calls :meth:`MotionExecutor.tick` every control period (the sim timestep) and feeds the
returned TCP setpoint and velocity to IK. Commands replace each other: a servo chunk takes over from
anything at once (the filter starts from the current setpoint state, so velocity stays continuous); a
path waits for the arm to come to rest (a controlled stop first if it is moving) and then starts from
the rest setpoint.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from enum import Enum

import numpy as np

from geometry import pose as P
from services.robot_bridge.motion import _so3
from services.robot_bridge.motion.errors import InvalidPath, MotionError
from services.robot_bridge.motion.limits import MotionLimits
from services.robot_bridge.motion.path import build_path
from services.robot_bridge.motion.path_run import PathRun
from services.robot_bridge.motion.servo import ServoTracker, make_chunk
from services.robot_bridge.motion.waypoint import PathWaypoint

DEFAULT_DT = 0.002  # s, the simulation timestep


class MotionState(str, Enum):
    IDLE = "idle"  # holding the last setpoint
    PATH = "path"  # following a blended path
    WAITING_GRIPPER = "waiting_gripper"  # at rest on a path waypoint until the gripper settles
    SERVO = "servo"  # tracking servo chunks
    STOPPING = "stopping"  # controlled stop under way


@dataclass(frozen=True, slots=True)
class Setpoint:
    pose: np.ndarray  # (6,) commanded TCP pose [x, y, z, rx, ry, rz], base frame
    velocity: np.ndarray  # (6,) commanded [vx, vy, vz, wx, wy, wz], base frame, for IK feedforward
    gripper: float | None  # gripper command issued this tick (0 open .. 1 closed), None: unchanged
    active: bool  # a command is being executed (False when holding)
    waypoint_index: int  # index of the last path waypoint reached, -1 before the first
    progress: float  # fraction of the current path's length done, in [0, 1]
    state: MotionState


class MotionExecutor:
    """Turns path and servo commands into a jerk-limited stream of TCP setpoints at a fixed dt."""

    def __init__(self, limits: MotionLimits | None = None, dt: float = DEFAULT_DT):
        if not (np.isfinite(dt) and dt > 0.0):
            raise MotionError(f"dt must be finite and positive, got {dt!r}")
        self.limits, self.dt = limits or MotionLimits(), float(dt)
        self._pose: np.ndarray | None = None  # (6,) current setpoint
        self._velocity = np.zeros(6)  # (6,) current setpoint velocity
        self._run: PathRun | None = None
        self._servo: ServoTracker | None = None
        self._pending: list[PathWaypoint] | None = None  # path waiting for the arm to rest
        self._stopping = False
        self.waypoint_index = -1
        self._progress = 0.0

    @property
    def state(self) -> MotionState:
        if self._stopping:
            return MotionState.STOPPING
        if self._run is not None:
            return MotionState.WAITING_GRIPPER if self._run.waiting_gripper else MotionState.PATH
        return MotionState.SERVO if self._servo is not None else MotionState.IDLE

    @property
    def servo_active(self) -> bool:
        """True while servo chunks drive the arm: the watchdog must see fresh commands."""
        return self._servo is not None and not self._stopping

    def commanded_pose(self) -> np.ndarray | None:
        """Where the commands aim now: a servo chunk's open-loop reference (what the policy asked for,
        before the jerk-limited tracking), otherwise the setpoint. None before the first reset."""
        if self._servo is not None and not self._stopping:  # servo_active
            return self._servo.reference_pose()
        return None if self._pose is None else self._pose.copy()

    @property
    def has_pose(self) -> bool:
        """False until a reset or a first tick with the measured pose: ``tick`` needs one then."""
        return self._pose is not None

    def reset(self, pose: np.ndarray) -> None:
        """Forget every command and hold ``pose`` (6,)."""
        self.stop(controlled=False)
        self._pose = _checked_pose(pose)

    def start_path(self, waypoints: Sequence[PathWaypoint], current_pose: np.ndarray) -> None:
        """Run a blended path from the current setpoint (or the measured pose if they are far apart)."""
        if not waypoints or not all(isinstance(w, PathWaypoint) for w in waypoints):
            raise InvalidPath("a path is a non-empty sequence of PathWaypoint")
        start = self._command_start(_checked_pose(current_pose), self._pose)
        if self._run is None and self._servo is None:
            self._begin_path(list(waypoints), start)
            return
        self._pending = list(waypoints)
        if not self._stopping:
            self._brake()

    def start_servo(self, deltas, gripper, step_dt: float, current_pose: np.ndarray) -> None:
        """Follow a chunk of base-frame deltas (N, 6) with gripper values (N,), one every step_dt."""
        measured = _checked_pose(current_pose)
        if self._pose is None:
            self._pose = measured  # a first command before any reset or tick: the arm holds where it is
        reference = self._servo.reference_pose() if self._servo is not None and not self._stopping else self._pose
        chunk = make_chunk(deltas, gripper, step_dt, self._command_start(measured, reference), self.limits)
        if self._servo is None:
            self._servo = ServoTracker(self.limits, self.dt, self._pose, self._velocity)
        self._servo.start(chunk)
        self._run, self._pending, self._stopping = None, None, False

    def stop(self, controlled: bool = True) -> None:
        """Controlled: decelerate to rest along the current motion. Otherwise hold the setpoint now."""
        self._pending = None
        if controlled and (self._run is not None or self._servo is not None):
            self._brake()
            return
        self._run, self._servo, self._stopping = None, None, False
        self._velocity = np.zeros(6)

    def gripper_settled(self) -> None:
        """The caller's report that the last gripper action has finished."""
        if self._run is not None:
            self._run.gripper_settled()

    def tick(self, measured_pose: np.ndarray | None = None) -> Setpoint:
        """Advance one dt and return the setpoint; ``measured_pose`` (6,) seeds the hold pose if unknown."""
        if self._pose is None:
            if measured_pose is None:
                raise MotionError("the executor needs a pose: call reset() or pass measured_pose")
            self._pose = _checked_pose(measured_pose)
        gripper = None
        if self._run is not None:
            gripper = self._tick_path(self._run)
        elif self._servo is not None:
            gripper = self._tick_servo(self._servo)
        active = self._run is not None or self._servo is not None
        return Setpoint(self._pose, self._velocity, gripper, active, self.waypoint_index, self._progress, self.state)

    def _tick_path(self, run: PathRun) -> float | None:
        sample = run.tick()
        self._set(sample.position, sample.quat, (*sample.linear, *sample.angular))
        self.waypoint_index, self._progress = run.waypoint_index, run.progress
        if run.finished:
            self._finish()
        return sample.gripper

    def _tick_servo(self, servo: ServoTracker) -> float | None:
        position, quat, velocity, gripper = servo.tick()
        self._set(position, quat, velocity)
        if servo.finished:
            self._finish()
        return gripper

    def _finish(self) -> None:
        self._run, self._servo, self._stopping = None, None, False
        self._velocity = np.zeros(6)
        if self._pending is not None:
            assert self._pose is not None  # set by the tick that finished the motion
            pending, self._pending = self._pending, None
            self._begin_path(pending, self._pose)

    def _begin_path(self, waypoints: list[PathWaypoint], start: np.ndarray) -> None:
        path = build_path(start, waypoints, self.limits.rotation_radius)
        self._run = PathRun(path, self.limits, self.dt)
        self._pose, self.waypoint_index, self._progress = start, -1, 0.0

    def _brake(self) -> None:
        if self._run is not None:
            self._run.brake()
        elif self._servo is not None:
            self._servo.brake()
        self._stopping = True

    def _set(self, position, quat: _so3.Quat, velocity) -> None:
        self._pose = np.array([*position, *_so3.log(quat)])
        self._velocity = np.array(velocity, dtype=float)

    def _command_start(self, measured: np.ndarray, reference: np.ndarray | None) -> np.ndarray:
        """Where a new command starts: the reference, unless the arm's tracking error (measured vs the
        setpoint) exceeds the resync bounds, then the measured pose."""
        if reference is None or self._pose is None:
            return measured
        far = np.linalg.norm(measured[:3] - self._pose[:3]) > self.limits.resync_distance
        turned = np.linalg.norm(P.orientation_error(self._pose, measured)) > self.limits.resync_angle
        return measured if far or turned else reference


def _checked_pose(pose) -> np.ndarray:
    pose = np.asarray(pose, dtype=float).reshape(-1)
    if pose.shape != (6,) or not np.all(np.isfinite(pose)):
        raise MotionError(f"pose must be 6 finite numbers, got {pose!r}")
    return pose.copy()
