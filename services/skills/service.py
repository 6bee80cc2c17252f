"""The skill engine's Zenoh edge: ``skills/invoke`` (queryable) in, paths to the bridge out, progress
on ``skills/status``."""

from __future__ import annotations

from typing import Any

from schemas.messages import DropEvent, ModeAnnouncement, MotionProgress, SkillInvoke, SkillInvokeReply
from services.common.config import CellConfig
from services.common.service import Service


class SkillsService(Service):
    name = "skills"

    def __init__(self, session, cell: CellConfig):
        super().__init__(session, cell)
        self.library: dict[str, Any] = {}
        self.mode: ModeAnnouncement | None = None
        self.serve(self.keys.skills_invoke, SkillInvoke, self._on_invoke)
        self.subscribe(self.keys.motion_progress, MotionProgress, handler=self._on_progress)
        self.subscribe(self.keys.event_drop, DropEvent, handler=self._on_drop)
        self.subscribe(self.keys.supervisor_mode, ModeAnnouncement, handler=self._on_mode)

    def _on_invoke(self, request: SkillInvoke) -> SkillInvokeReply:
        if request.skill not in self.library:
            self.reject(self.keys.skills_invoke, "unknown_skill", f"no skill named {request.skill!r}")
            return SkillInvokeReply(accepted=False, reason=f"unknown skill {request.skill!r}")
        return SkillInvokeReply(accepted=False, reason="skill execution is not available yet")

    def _on_progress(self, _key: str, progress: MotionProgress) -> None:
        pass

    def _on_drop(self, _key: str, event: DropEvent) -> None:
        pass

    def _on_mode(self, _key: str, mode: ModeAnnouncement) -> None:
        self.mode = mode

    def status_extra(self) -> dict[str, Any]:
        return {"skills": sorted(self.library)}
