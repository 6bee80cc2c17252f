"""When a failure of the carry happens, from the TCP's path while the drop monitor is armed: the drawn
failures (``carry_failure``) and the fixed knock-out "in transport" (a ``knock_out`` perturbation at
placement, for tests and benchmarks: a transport failure ``knock_out_transport_m`` into the carry)."""

from __future__ import annotations

import numpy as np

from schemas.messages import CarryFailure

LIFT_END_M = 0.01  # m of horizontal travel from where the monitor armed: the lift (straight up) is over
DESCENT_BEGUN_M = 0.005  # m below the carry's highest point after the lift: the descent has begun


class CarryFailureTrigger:
    """When a drawn :class:`CarryFailure` happens, from the TCP's path while the drop monitor is armed
    (the carry), measured in the world as the failure's doc says. A lift failure whose rise the lift
    never reaches happens where the lift ends (the TCP leaves sideways); a transport failure beyond the
    transport happens where the descent begins; a descent failure deeper than the descent never
    happens. Between armings the measure starts again (a resumed carry is a carry too)."""

    def __init__(self):
        self.failure: CarryFailure | None = None
        self._from: np.ndarray | None = None  # TCP position where the monitor armed
        self._top = 0.0  # highest TCP z of this carry
        self._travelled = False  # the TCP has left the lift sideways

    @property
    def pending(self) -> bool:
        return self.failure is not None

    def schedule(self, failure: CarryFailure | None) -> None:
        self.failure, self._from = failure, None

    def due(self, monitor_armed: bool, tcp_position: np.ndarray) -> CarryFailure | None:
        """Call every control step; the failure once, at the step it happens."""
        if self.failure is None:
            return None
        p = np.asarray(tcp_position, dtype=float)
        if not monitor_armed:
            self._from = None
            return None
        if self._from is None:
            self._from, self._top, self._travelled = p.copy(), float(p[2]), False
        self._top = max(self._top, float(p[2]))
        horizontal = float(np.linalg.norm(p[:2] - self._from[:2]))
        self._travelled |= horizontal >= LIFT_END_M
        f = self.failure
        depth = self._top - float(p[2])
        if f.phase == "lift":
            happens = p[2] - self._from[2] >= f.at_m or self._travelled
        elif f.phase == "transport":
            happens = self._travelled and (horizontal >= f.at_m or depth >= DESCENT_BEGUN_M)
        else:
            happens = self._travelled and depth >= f.at_m
        if not happens:
            return None
        self.failure, self._from = None, None
        return f

