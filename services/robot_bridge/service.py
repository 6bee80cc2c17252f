"""The robot bridge's Zenoh edge: motion commands in (checked against the control authority), state and
observations out. The motion executor, drop monitor and watchdog live here, next to the robot."""

from __future__ import annotations

from typing import Any, Literal

from schemas.messages import (DropMonitorCommand, GripperCommand, ModeAnnouncement, PathCommand, ServoChunk,
                              StopCommand)
from services.common.config import CellConfig, Frozen
from services.common.service import Service


class BridgeConfig(Frozen):
    # Which robot: the MuJoCo cell or a UR5e over RTDE.
    backend: Literal["sim", "ur"] = "sim"


class BridgeService(Service):
    name = "robot_bridge"

    def __init__(self, session, cell: CellConfig):
        super().__init__(session, cell)
        self.config = cell.section(self.name, BridgeConfig)
        self.mode: ModeAnnouncement | None = None
        self.accepted = 0
        k = self.keys
        self.subscribe(k.cmd_servo, ServoChunk, handler=self._on_command)
        self.subscribe(k.cmd_path, PathCommand, handler=self._on_command)
        self.subscribe(k.cmd_gripper, GripperCommand, handler=self._on_command)
        self.subscribe(k.cmd_stop, StopCommand, handler=self._on_command)
        self.subscribe(k.cmd_drop_monitor, DropMonitorCommand, handler=self._on_command)
        self.subscribe(k.supervisor_mode, ModeAnnouncement, handler=self._on_mode)

    def _on_mode(self, _key: str, mode: ModeAnnouncement) -> None:
        if self.mode is None or mode.epoch >= self.mode.epoch:
            self.mode = mode

    def _on_command(self, key: str, command) -> None:
        if self.mode is None or self.mode.controller != command.source or self.mode.epoch != command.epoch:
            self.reject(key, "no_authority", f"{command.source} at epoch {command.epoch} may not command motion")
            return
        self.accepted += 1

    def status_extra(self) -> dict[str, Any]:
        return {"backend": self.config.backend, "accepted": self.accepted,
                "mode": self.mode.mode.value if self.mode else None}
