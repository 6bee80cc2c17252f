"""The policy runtime the planner and the corrector share: a thin Zenoh edge around a policy backend.

The service follows the supervisor's mode: when the mode names this role as the controller, each fresh
observation goes to the backend and the resulting action chunk to the bridge, stamped with the current
epoch. Backends (scripted, torch, openpi, openvla) plug in behind :class:`vla.backend.PolicyBackend`.
"""

from __future__ import annotations

from typing import Any, Literal

from schemas.messages import ModeAnnouncement, Observation
from services.common.config import CellConfig, Frozen
from services.common.service import Service


class PolicyServiceConfig(Frozen):
    # Policy backend name; none means the service only follows the bus (no backend configured yet).
    backend: Literal["none"] = "none"


class PolicyService(Service):
    role: str = "policy"

    def __init__(self, session, cell: CellConfig):
        super().__init__(session, cell)
        self.config = cell.section(self.name, PolicyServiceConfig)
        self.mode: ModeAnnouncement | None = None
        self.last_obs_seq = -1
        self.subscribe(self.keys.robot_obs, Observation, handler=self._on_obs, capacity=2)
        self.subscribe(self.keys.supervisor_mode, ModeAnnouncement, handler=self._on_mode)

    @property
    def in_control(self) -> bool:
        return self.mode is not None and self.mode.controller == self.role

    def _on_mode(self, _key: str, mode: ModeAnnouncement) -> None:
        if self.mode is None or mode.epoch >= self.mode.epoch:
            self.mode = mode

    def _on_obs(self, _key: str, obs: Observation) -> None:
        self.last_obs_seq = obs.seq

    def status_extra(self) -> dict[str, Any]:
        return {"role": self.role, "backend": self.config.backend, "in_control": self.in_control,
                "last_obs_seq": self.last_obs_seq,
                "mode": self.mode.mode.value if self.mode else None}
