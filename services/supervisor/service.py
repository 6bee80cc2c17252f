"""The supervisor's Zenoh edge: control requests in, mode + epoch out, watching every service's
liveliness."""

from __future__ import annotations

import time
from typing import Any

import zenoh

from schemas.keys import SERVICES
from schemas.messages import (ControlReply, ControlRequest, DropEvent, Mode, ModeAnnouncement, SkillStatus,
                              StopCommand, StopTokenEvent)
from services.common.config import CellConfig, Frozen
from services.common.service import Service


class SupervisorConfig(Frozen):
    # Period of the mode re-announcement, so late joiners learn the authority (s).
    mode_period_s: float = 0.5


class SupervisorService(Service):
    name = "supervisor"

    def __init__(self, session, cell: CellConfig):
        super().__init__(session, cell)
        self.config = cell.section(self.name, SupervisorConfig)
        self.mode = Mode.IDLE
        self.epoch = 0
        self.controller: str | None = None
        self._last_announce = 0.0
        self.alive: set[str] = set()
        self._alive_sub = session.liveliness().declare_subscriber(
            self.keys.alive(), zenoh.handlers.RingChannel(64), history=True)
        self.serve(self.keys.supervisor_ctl, ControlRequest, self._on_ctl)
        for key in (self.keys.planner_stop, self.keys.corrector_stop):
            self.subscribe(key, StopTokenEvent, handler=self._on_stop_token)
        self.subscribe(self.keys.skills_status, SkillStatus, handler=self._on_skill_status)
        self.subscribe(self.keys.event_drop, DropEvent, handler=self._on_drop)

    def _set_mode(self, mode: Mode, controller: str | None) -> None:
        self.mode, self.controller, self.epoch = mode, controller, self.epoch + 1
        self._announce()

    def _announce(self) -> None:
        self._last_announce = time.monotonic()
        self.publish(self.keys.supervisor_mode, ModeAnnouncement(
            mode=self.mode, epoch=self.epoch, controller=self.controller, t=0.0))

    def _stop_arm(self, controlled: bool, reason: str) -> None:
        self.publish(self.keys.cmd_stop, StopCommand(source=self.name, epoch=self.epoch,
                                                     controlled=controlled, reason=reason))

    def _on_ctl(self, request: ControlRequest) -> ControlReply:
        if request.command == "estop":
            self._set_mode(Mode.ESTOP, None)
            self._stop_arm(False, "estop")
            return self._reply(True, "estop: motion refused until reset")
        if request.command == "reset":
            self._set_mode(Mode.IDLE, None)
            return self._reply(True, "reset: idle")
        if request.command == "abort":
            if self.mode is Mode.ESTOP:
                return self._reply(False, "in estop: reset first")
            self._stop_arm(True, "abort")
            self._set_mode(Mode.IDLE, None)
            return self._reply(True, "aborted")
        if request.command == "run":
            return self._reply(False, "episodes are not available yet: the SELF-VLA loop is not built")
        return self._reply(True, f"mode {self.mode.value}")

    def _reply(self, ok: bool, message: str) -> ControlReply:
        return ControlReply(ok=ok, message=message, mode=self.mode, epoch=self.epoch)

    def _on_stop_token(self, _key: str, event: StopTokenEvent) -> None:
        pass

    def _on_skill_status(self, _key: str, status: SkillStatus) -> None:
        pass

    def _on_drop(self, _key: str, event: DropEvent) -> None:
        pass

    def _track_liveliness(self) -> None:
        while (sample := self._alive_sub.try_recv()) is not None:
            service = self.keys.service_of_alive_key(str(sample.key_expr))
            if sample.kind == zenoh.SampleKind.PUT:
                self.alive.add(service)
            else:
                self.alive.discard(service)

    def tick(self, now: float) -> None:
        self._track_liveliness()
        if now - self._last_announce >= self.config.mode_period_s:
            self._announce()

    def status_extra(self) -> dict[str, Any]:
        return {"mode": self.mode.value, "epoch": self.epoch, "controller": self.controller,
                "missing_services": sorted(set(SERVICES) - self.alive - {self.name})}

    def close(self) -> None:
        self._alive_sub.undeclare()
        super().close()
