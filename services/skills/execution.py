"""The skill engine's state machine, the paper's skill controller kappa_k with its failure detector:
send the path one segment at a time, check the grasp after the pick-up, watch for drops over the whole
carry (the lift, the transport and the descent into the tray, up to the release). Pure logic: it
consumes bridge messages and returns :data:`Action` values for the edge.

Grasp check (after the pick segment, and again after the lift): the Robotiq 2F-85 commanded gap is
``stroke * (1 - command)`` (command 0 open .. 1 closed, gap in metres). Closed on the component, the
fingers stop short of the command, so the measured gap exceeds it by about the part's thickness; if it
exceeds it by less than ``skill.grasp_threshold_m`` the fingers closed on nothing: ``grasp_failed``.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Literal

import numpy as np

from schemas.errors import SelfVlaError
from schemas.messages import DropEvent, MotionProgress, PathWaypoint, RobotState, SkillFailure, SkillSegment

from .generation import PathSegment, full_path, remaining_path
from .library import Skill

Run = Literal["full", "resume"]
StatusState = Literal["running", "grasp_ok", "done", "failed"]
_PATH_ID = re.compile(r"^[A-Za-z0-9_.\-]{1,64}$")


class ExecutionError(SelfVlaError, ValueError):
    """A skill execution that cannot start (missing start pose, bad path id)."""


@dataclass(frozen=True)
class ExecutionConfig:
    """Gripper model and timing of the failure checks."""

    gripper_stroke_m: float = 0.085  # 2F-85 fully open gap; commanded gap = stroke * (1 - command)
    grasp_settle_s: float = 0.2  # after the pick segment ends, read the gap from a state this much later
    recheck_after_lift: bool = True  # repeat the grasp check when the lift segment ends


@dataclass(frozen=True)
class SendPath:
    path_id: str
    waypoints: tuple[PathWaypoint, ...]


@dataclass(frozen=True)
class SetDropMonitor:
    armed: bool


@dataclass(frozen=True)
class StopArm:
    reason: str  # a controlled stop: the arm must not go on with the path


@dataclass(frozen=True)
class PublishStatus:
    state: StatusState
    waypoint_index: int  # last waypoint reached, in the whole skill (relative, then absolute); -1 before
    total: int  # waypoints in the whole skill
    reason: str = ""
    failure: SkillFailure | None = None  # set with state failed
    segment: SkillSegment = "none"  # the path segment running


Action = SendPath | SetDropMonitor | StopArm | PublishStatus


class SkillExecution:
    """One run of one skill. Call :meth:`start`, then feed :meth:`on_progress`, :meth:`on_state` and
    :meth:`on_drop`; each returns the actions to perform, in order. ``run="full"`` needs the TCP pose
    (6,) where the planner stopped; ``run="resume"`` runs only the placement segment."""

    def __init__(self, skill: Skill, run: Run, tcp_pose: np.ndarray | None = None,
                 config: ExecutionConfig = ExecutionConfig(), path_id_prefix: str | None = None):
        if run == "full" and tcp_pose is None:
            raise ExecutionError("a full run needs the TCP pose where the planner stopped")
        self.skill, self.run, self.config = skill, run, config
        self.segments = full_path(skill, tcp_pose) if run == "full" and tcp_pose is not None else remaining_path(skill)
        self._prefix = f"{skill.name}.{run}." if path_id_prefix is None else path_id_prefix
        self._check_path_ids()
        self.state: StatusState | Literal["pending"] = "pending"
        self.reason = ""
        self.failure: SkillFailure | None = None
        self._segment = -1
        self._reached = -1  # last waypoint reached in the current segment
        self._checking_since: float | None = None  # time the segment before a grasp check ended
        self._armed = False
        self._monitor_done = False

    # --- inputs ------------------------------------------------------------------------------------

    def start(self) -> list[Action]:
        """Send the first segment."""
        if self.state != "pending":
            return []
        self.state = "running"
        if self.run == "resume":
            # The corrector's regrasp is a pick-up too: check the grasp before placing anything.
            self._segment, self._checking_since = -1, float("-inf")
            return [self._status("running")]
        return self._begin_segment(0)

    def on_progress(self, progress: MotionProgress) -> list[Action]:
        """Progress of a path; progress of any other path than the current segment is ignored."""
        if not self.active or self._checking_since is not None or self._segment < 0 \
                or progress.path_id != self.path_id:
            return []
        if progress.state in ("stopped", "rejected"):
            failure = SkillFailure.MOTION_STOPPED if progress.state == "stopped" else SkillFailure.MOTION_REJECTED
            return self._fail(failure, f"motion_{progress.state}: {progress.reason}", stop=False)
        if progress.state == "done":
            return self._segment_done(progress.t)
        return self._advance_to(progress.waypoint_index)

    def on_state(self, state: RobotState) -> list[Action]:
        """Robot state: runs a pending grasp check once the gripper had time to settle."""
        if not self.active or self._checking_since is None:
            return []
        if state.t < self._checking_since + self.config.grasp_settle_s:
            return []
        self._checking_since = None
        if self._holds_nothing(state):
            return self._fail(SkillFailure.GRASP_FAILED, "grasp_failed", stop=False)
        status = [self._status("grasp_ok")] if self.current.phase == "pick" else []
        return status + self._begin_segment(self._segment + 1)

    def on_drop(self, event: DropEvent) -> list[Action]:
        """A drop event from the bridge's monitor: fatal while this run armed it, ignored otherwise."""
        if not self.active or not self._armed:
            return []
        return self._fail(SkillFailure.DROPPED, "dropped", stop=True)

    def cancel(self, reason: str) -> list[Action]:
        """Abandon the run (operator abort, mode change): stop the arm, disarm the monitor."""
        return self._fail(SkillFailure.CANCELLED, reason, stop=True) if self.active else []

    # --- queries -----------------------------------------------------------------------------------

    @property
    def active(self) -> bool:
        return self.state in ("running", "grasp_ok")

    @property
    def current(self) -> PathSegment:
        return self.segments[self._segment]

    @property
    def path_id(self) -> str:
        return self._path_id(self._segment)

    @property
    def waypoint_index(self) -> int:
        """Last waypoint reached, in the whole skill."""
        if self._segment < 0:
            return -1
        return self.current.first_index + self._reached

    # --- steps -------------------------------------------------------------------------------------

    def _begin_segment(self, index: int) -> list[Action]:
        self._segment, self._reached = index, -1
        segment = self.current
        actions: list[Action] = self._update_monitor() if segment.phase in ("lift", "place") else []
        actions.append(SendPath(self.path_id, segment.waypoints))
        return actions + [self._status("running")]

    def _advance_to(self, reached: int) -> list[Action]:
        if reached <= self._reached:
            return []
        self._reached = min(reached, len(self.current.waypoints) - 1)
        actions = self._update_monitor() if self.current.phase in ("lift", "place") else []
        return actions + [self._status("running")]

    def _segment_done(self, t: float) -> list[Action]:
        self._reached = len(self.current.waypoints) - 1
        phase = self.current.phase
        if phase == "pick" or (phase == "lift" and self.config.recheck_after_lift):
            self._checking_since = t
            return []
        if phase == "lift":
            return self._begin_segment(self._segment + 1)
        actions = self._disarm()
        self.state = "done"
        return actions + [self._status("done")]

    def _update_monitor(self) -> list[Action]:
        """Armed for the carry: when the segment after the grasp check begins (the lift, or the placement
        of a resumed run); disarmed once the absolute waypoint before the release is reached."""
        if self._monitor_done:
            return []
        if self.current.phase == "place" and self._reached >= self.skill.release_index - 1:
            self._monitor_done = True
            return self._disarm()
        if not self._armed:
            self._armed = True
            return [SetDropMonitor(True)]
        return []

    def _disarm(self) -> list[Action]:
        if not self._armed:
            return []
        self._armed = False
        return [SetDropMonitor(False)]

    def _fail(self, failure: SkillFailure, reason: str, stop: bool) -> list[Action]:
        actions: list[Action] = [StopArm(reason)] if stop else []
        actions += self._disarm()
        self.state, self.reason, self.failure, self._checking_since = "failed", reason, failure, None
        return actions + [self._status("failed", reason)]

    def _holds_nothing(self, state: RobotState) -> bool:
        commanded_gap = self.config.gripper_stroke_m * (1.0 - state.gripper_command)
        return state.gripper_width - commanded_gap < self.skill.grasp_threshold_m

    def _status(self, state: StatusState, reason: str = "") -> PublishStatus:
        segment: SkillSegment = self.current.phase if self._segment >= 0 else "none"
        return PublishStatus(state, self.waypoint_index, self.skill.waypoint_count, reason, self.failure, segment)

    def _path_id(self, index: int) -> str:
        return f"{self._prefix}{self.segments[index].phase}"

    def _check_path_ids(self) -> None:
        for i in range(len(self.segments)):
            if not _PATH_ID.match(self._path_id(i)):
                raise ExecutionError(f"path id {self._path_id(i)!r} is not a valid name (max 64 chars)")
