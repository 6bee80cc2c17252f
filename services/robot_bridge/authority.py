"""Control authority: which source may command motion, in which mode, under which epoch.

The supervisor announces (mode, epoch, controller) with increasing epochs. The bridge accepts a motion
command only from the controller the current mode names and only with the current epoch. An estop
latches until a mode with a newer epoch that is not ``estop`` resets it.

When the liveliness of the controller, or of the supervisor (without which no one can stop the cell),
disappears, the authority is withdrawn at once: nobody may command motion until an announcement with a
newer epoch names a controller again (a restarted supervisor's epochs continue above the old ones).
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType

from schemas.messages import CONTROLLER_OF_MODE

SUPERVISOR = "supervisor"

# Modes in which someone commands motion, and who when the announcement names nobody (the wire
# contract's one map).
DEFAULT_CONTROLLERS: Mapping[str, str] = MappingProxyType({m.value: c for m, c in CONTROLLER_OF_MODE.items()})
ESTOP_MODE = "estop"


class Rejection:
    """Reasons :meth:`ControlAuthority.check` returns; also the counter keys."""

    NO_AUTHORITY = "no authority"
    CONTROLLER_LOST = "controller lost"
    WRONG_SOURCE = "wrong source"
    STALE_EPOCH = "stale epoch"
    ESTOP = "estop"


@dataclass
class ControlAuthority:
    controllers: Mapping[str, str] = field(default_factory=lambda: DEFAULT_CONTROLLERS)  # mode -> controller
    mode: str = "idle"  # current mode
    epoch: int = -1  # current epoch; -1 before any announcement
    controller: str | None = None  # who may command motion now
    estop_latched: bool = False
    stale_announcements: int = 0  # mode messages ignored because their epoch was not newer
    lost: str = ""  # the service whose death withdrew the authority, until a newer announcement
    # The supervisor's liveliness is gone: announcements still on their way from it are not applied
    # (they would hand out authority with nobody left to take it back) until its token is back.
    supervisor_lost: bool = False
    orphan_announcements: int = 0
    rejections: Counter = field(default_factory=Counter)  # reason -> count of rejected commands
    # The controller an announcement replaced, under its last epoch: its late stop or disarm is moot
    # (the handover did both), neither refused nor applied.
    replaced: tuple[str, int] | None = None

    def update_mode(self, mode: str, epoch: int, controller: str | None = None) -> bool:
        """Apply an announcement; False (and counted) when its epoch is not newer than the current one,
        or the supervisor is gone."""
        if self.supervisor_lost:
            self.orphan_announcements += 1
            return False
        if epoch <= self.epoch:
            self.stale_announcements += 1
            return False
        previous, previous_epoch = self.controller, self.epoch
        self.mode, self.epoch, self.lost = mode, epoch, ""
        self.estop_latched = mode == ESTOP_MODE
        commanding = mode in self.controllers  # idle, done, failed and estop name no one
        self.controller = (controller or self.controllers[mode]) if commanding else None
        if previous is not None and previous != self.controller:
            self.replaced = (previous, previous_epoch)
        return True

    def superseded(self, source: str, epoch: int) -> bool:
        """``source``'s command under ``epoch`` comes from the controller the last handover replaced."""
        return self.replaced == (source, epoch)

    def service_lost(self, service: str) -> bool:
        """The liveliness of ``service`` disappeared: True when that withdrew someone's authority (the
        controller's own, or everyone's with the supervisor's)."""
        self.supervisor_lost |= service == SUPERVISOR
        if self.controller is None or service not in (self.controller, SUPERVISOR):
            return False
        self.controller, self.lost = None, service
        return True

    def service_alive(self, service: str) -> None:
        """A service's liveliness token is (back) there."""
        if service == SUPERVISOR:
            self.supervisor_lost = False

    def check(self, source: str, epoch: int) -> str | None:
        """None when ``source`` may command motion under ``epoch``, else the reason (counted)."""
        reason = self._reason(source, epoch)
        if reason is not None:
            self.rejections[reason] += 1
        return reason

    def _reason(self, source: str, epoch: int) -> str | None:
        if self.estop_latched:
            return Rejection.ESTOP
        if self.controller is None:
            return Rejection.CONTROLLER_LOST if self.lost else Rejection.NO_AUTHORITY
        if source != self.controller:
            return Rejection.WRONG_SOURCE
        if epoch != self.epoch:
            return Rejection.STALE_EPOCH
        return None
