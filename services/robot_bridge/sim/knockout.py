"""When a knock-out "in transport" fires: shared by the bridge (a ``knock_out`` perturbation at
placement) and the recorder (demonstrations of that recovery), so both knock the part out alike."""

from __future__ import annotations

import numpy as np


class TransportKnockOut:
    """Once scheduled, fires when the TCP has carried the part ``distance_m`` horizontally from where the
    drop monitor last armed: the monitor arms for the lift, which goes straight up, so this is that far
    into the transport, the part well clear of its seat."""

    def __init__(self, distance_m: float):
        self.distance_m = distance_m
        self.pending = False
        self._from: np.ndarray | None = None  # TCP position where the monitor armed

    def schedule(self) -> None:
        self.pending, self._from = True, None

    def due(self, monitor_armed: bool, tcp_position: np.ndarray) -> bool:
        """Call every control step; True once, at the step the knock-out should happen."""
        if not self.pending:
            return False
        if not monitor_armed:
            self._from = None  # measured from the arming that starts a transport
            return False
        if self._from is None:
            self._from = np.array(tcp_position, dtype=float)
        if np.linalg.norm(np.asarray(tcp_position)[:2] - self._from[:2]) < self.distance_m:
            return False
        self.pending, self._from = False, None
        return True
