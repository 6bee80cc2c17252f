"""The skill engine's Zenoh edge: ``skills/invoke`` (queryable) in; paths, drop-monitor arming and
stops to the bridge; progress on ``skills/status``. The logic is :class:`SkillExecution`."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np

from schemas.messages import (
    DropEvent,
    DropMonitorCommand,
    ModeAnnouncement,
    MotionProgress,
    PathCommand,
    RobotState,
    SkillInvoke,
    SkillInvokeReply,
    SkillSelection,
    SkillSelectRequest,
    SkillStatus,
    StopCommand,
)
from services.common.config import CellConfig, Frozen
from services.common.service import Service
from services.skills.execution import ExecutionConfig, PublishStatus, SendPath, SetDropMonitor, SkillExecution, StopArm
from services.skills.library import SkillError, load_library
from services.skills.selection import SkillSelector

LIBRARY_DIR = Path(__file__).resolve().parent / "library"


class SkillsConfig(Frozen):
    # Folder of skill files (JSON); relative paths are relative to the cell config file.
    library: str = str(LIBRARY_DIR)
    # A state older than this (s, robot clock) cannot give the TCP pose a skill starts from.
    max_state_age_s: float = 0.2
    # An invocation can overtake the announcement of its own epoch on the way here: it waits this long
    # for it (s) before it is refused.
    mode_wait_s: float = 0.5


class SkillsService(Service):
    name = "skills"

    def __init__(self, session, cell: CellConfig):
        super().__init__(session, cell)
        self.config = cell.section(self.name, SkillsConfig)
        self.library = load_library(cell.resolve(self.config.library))
        self.selector = SkillSelector.from_library(self.library)
        self.mode: ModeAnnouncement | None = None
        self.state: RobotState | None = None  # the last seen (followed only while the skills hold the arm)
        self._state_in_control = False  # a state arrived since the skills last took the arm
        self.execution: SkillExecution | None = None
        self._run: SkillInvoke | None = None
        self._status_seq = 0
        self.serve(self.keys.skills_invoke, SkillInvoke, self._on_invoke)
        self.serve(self.keys.skills_select, SkillSelectRequest, self._on_select)
        self.subscribe(self.keys.motion_progress, MotionProgress, handler=self._on_progress)
        self.subscribe(self.keys.event_drop, DropEvent, handler=self._on_drop)
        self.subscribe(self.keys.supervisor_mode, ModeAnnouncement, handler=self._on_mode)
        self._mode_key = frozenset({self.keys.supervisor_mode})
        self._state_key = frozenset({self.keys.robot_state})

    def _on_select(self, request: SkillSelectRequest) -> SkillSelection:
        choice = self.selector.select(request.instruction)
        return SkillSelection(skill=choice.skill, task=choice.task, refused=choice.refused,
                              reason=choice.reason[:300], scores={k: float(v) for k, v in choice.scores.items()})

    # --- invoke ------------------------------------------------------------------------------------

    def _on_invoke(self, request: SkillInvoke) -> SkillInvokeReply:
        self._await_mode(request.epoch)
        self._await_state()
        refusal = self._refusal(request)
        if refusal:
            self.reject(self.keys.skills_invoke, "refused", refusal)
            return SkillInvokeReply(accepted=False, reason=refusal)
        skill = self.library[request.skill]
        tcp = np.asarray(self.state.tcp_pose) if request.run == "full" else None
        try:
            self.execution = SkillExecution(skill, request.run, tcp, ExecutionConfig(),
                                            path_id_prefix=f"{request.episode_id}-{request.run}-e{request.epoch}")
        except SkillError as exc:
            return SkillInvokeReply(accepted=False, reason=str(exc))
        self._run = request
        self._perform(self.execution.start())
        return SkillInvokeReply(accepted=True, reason=f"{skill.name} {request.run}: {skill.waypoint_count} waypoints")

    def _await_mode(self, epoch: int) -> None:
        self._drain_until(self._mode_key, lambda: self.mode is not None and self.mode.epoch >= epoch)

    def _await_state(self) -> None:
        """The states are followed only while the skills hold the arm: the first one since may still be
        on its way when the invocation comes."""
        if self.subscribed(self.keys.robot_state):
            self._drain_until(self._state_key, lambda: self._state_in_control)

    def _drain_until(self, keys: frozenset[str], done) -> None:
        """Handle what arrives on ``keys`` until ``done()``, for ``mode_wait_s`` at most."""
        deadline = time.monotonic() + self.config.mode_wait_s
        while not done() and time.monotonic() < deadline:
            if not self.drain(keys):
                time.sleep(0.001)

    def _refusal(self, request: SkillInvoke) -> str:
        if request.skill not in self.library:
            return f"unknown skill {request.skill!r}; library has {sorted(self.library)}"
        if self.mode is None or self.mode.epoch != request.epoch or self.mode.controller != self.name:
            return f"no authority: skills do not control the arm at epoch {request.epoch}"
        if request.run == "full" and not self._state_in_control:
            return "no robot state since the skills took the arm: cannot resolve the relative waypoints"
        return ""

    # --- bridge events -----------------------------------------------------------------------------

    def _on_progress(self, _key: str, progress: MotionProgress) -> None:
        if self.execution is not None and self.execution.active:
            self._perform(self.execution.on_progress(progress))

    def _on_drop(self, _key: str, event: DropEvent) -> None:
        if self.execution is not None and self.execution.active:
            self._perform(self.execution.on_drop(event))

    def _on_state(self, _key: str, state: RobotState) -> None:
        self.state, self._state_in_control = state, True
        if self.execution is not None and self.execution.active:
            self._perform(self.execution.on_state(state))

    def _on_mode(self, _key: str, mode: ModeAnnouncement) -> None:
        if self.mode is not None and mode.epoch <= self.mode.epoch:
            return
        self.mode = mode
        if self.execution is not None and self.execution.active and mode.controller != self.name:
            self._perform(self.execution.cancel(f"mode changed to {mode.mode.value}"))
        self._follow_state(mode.controller == self.name)

    def _follow_state(self, wanted: bool) -> None:
        """Subscribe to the robot state only while the skills hold the arm: at 100 Hz of robot time it
        cost an idle skills service 6% of a core in fast pacing (a state arriving costs ~150 us)."""
        if wanted and not self.subscribed(self.keys.robot_state):
            self._state_in_control = False  # the pose a full run starts from is one taken while in control
            self.subscribe(self.keys.robot_state, RobotState, handler=self._on_state, capacity=4)
        elif not wanted and self.subscribed(self.keys.robot_state):
            self.unsubscribe(self.keys.robot_state)

    # --- actions -----------------------------------------------------------------------------------

    def _perform(self, actions) -> None:
        epoch = self._run.epoch
        # Authority gone (a new epoch): the bridge stopped the run's motion itself when it changed hands,
        # and a stop or a monitor command of the old epoch would only be refused.
        in_control = self.mode is not None and self.mode.epoch == epoch and self.mode.controller == self.name
        for action in actions:
            if isinstance(action, (StopArm, SetDropMonitor)) and not in_control:
                continue
            if isinstance(action, SendPath):
                self.publish(self.keys.cmd_path, PathCommand(
                    source=self.name, epoch=epoch, path_id=action.path_id, waypoints=list(action.waypoints)))
            elif isinstance(action, SetDropMonitor):
                self.publish(self.keys.cmd_drop_monitor, DropMonitorCommand(
                    source=self.name, epoch=epoch, armed=action.armed))
            elif isinstance(action, StopArm):
                self.publish(self.keys.cmd_stop, StopCommand(source=self.name, epoch=epoch, reason=action.reason[:200]))
            elif isinstance(action, PublishStatus):
                self._status_seq += 1
                t = self.state.t if self.state is not None else 0.0
                self.publish(self.keys.skills_status, SkillStatus(
                    t=t, seq=self._status_seq, skill=self._run.skill, episode_id=self._run.episode_id,
                    run=self._run.run, state=action.state, waypoint_index=action.waypoint_index,
                    total=action.total, reason=action.reason[:300], failure=action.failure,
                    segment=action.segment))

    def status_extra(self) -> dict[str, Any]:
        return {"skills": sorted(self.library), "follows_state": self.subscribed(self.keys.robot_state),
                "running": None if self.execution is None or not self.execution.active else self._run.skill}
