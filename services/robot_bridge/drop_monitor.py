"""Drop monitor: while armed over the carry, detect that the held object has left the gripper.

Pure logic, ticked by the bridge at a fixed period (50 Hz) with what a 2F-85 reports: the width from its
position echo (m) and its object-detected flag. Between ticks the bridge feeds it every width it reads
(:meth:`observe`, each control period), so a tick judges the whole interval, not one point sample of a
width that swings while a part slips out. It reports one :class:`DropEvent` per arming and keeps tick-jitter statistics.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum

from schemas.errors import SelfVlaError


class DropMonitorError(SelfVlaError, ValueError):
    """An invalid drop-monitor configuration or command."""


@dataclass(frozen=True)
class DropMonitorConfig:
    period: float = 0.02  # s, the configured update period (50 Hz)
    width_threshold: float = 0.003  # m, drop when the width falls this far below the held width
    empty_width: float = 0.001  # m, a width at or below this means the fingers closed on nothing
    debounce: int = 1  # consecutive bad ticks before reporting (1: latency within one period)
    # Also report a drop when the object-detected flag (the 2F-85's gOBJ 2) is lost. The flag is latched
    # by the gripper while the fingers stay where they stopped on the part, so one tick without it is a
    # slip: the fingers moved on.
    use_object_flag: bool = True
    # ...once the fingers also closed this far below the held width (m; three echo counts of 0.33 mm, one
    # past the gripper's latch band): a part that leaves them lets them close on at their speed, one still
    # between them does not. A part pushed up between the pads (held on its edge, pressed on the tray
    # floor before the release) shifts them by up to two counts, either way, and loses the flag for a
    # moment: not a drop. It costs a tick now and then (contact lost -> event p50 +8 ms, README).
    object_lost_closure: float = 0.0009

    def __post_init__(self) -> None:
        for name in ("period", "width_threshold", "empty_width", "object_lost_closure"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise DropMonitorError(f"{name} must be finite and positive, got {value!r}")
        if self.debounce < 1:
            raise DropMonitorError("debounce must be at least 1")


class DropReason(str, Enum):
    WIDTH = "width"  # the fingers closed below the held width minus the threshold
    EMPTY = "empty"  # the fingers closed to the empty-gripper width
    OBJECT_LOST = "object_lost"  # the gripper's object-detected flag dropped


@dataclass(frozen=True)
class DropEvent:
    t: float  # s, bridge time of the sample that confirmed the drop
    held_width: float  # m, width at arming
    width: float  # m, width now
    reason: DropReason


@dataclass(frozen=True)
class JitterStats:
    samples: int  # number of observed periods
    mean: float  # s, mean observed period
    max_abs_error: float  # s, worst |observed - configured|
    rms_error: float  # s, RMS of observed - configured


class DropMonitor:
    """Armed with the held width; :meth:`update` returns a DropEvent once per arming, else None."""

    def __init__(self, config: DropMonitorConfig | None = None):
        self.config = config or DropMonitorConfig()
        self._held: float | None = None
        self._fired = False
        self._strikes = 0
        self._last_width: float | None = None
        self._low: float | None = None  # narrowest width observed since the last tick
        self._last_t: float | None = None
        self._n, self._sum, self._sum_sq_err, self._max_err = 0, 0.0, 0.0, 0.0

    @property
    def armed(self) -> bool:
        return self._held is not None

    def arm(self, held_width: float | None = None) -> None:
        """Arm with the expected held width (m), or the last measured width when None."""
        width = self._last_width if held_width is None else held_width
        if width is None or not math.isfinite(width) or width < 0.0:
            raise DropMonitorError(f"cannot arm without a valid held width, got {width!r}")
        self._held, self._fired, self._strikes = float(width), False, 0
        self._low = None

    def disarm(self) -> None:
        self._held, self._strikes = None, 0

    def observe(self, width: float) -> None:
        """A width read between ticks (m): the next tick judges the extremes too."""
        if math.isfinite(width):
            self._low = width if self._low is None else min(self._low, width)

    def update(self, t: float, width: float, object_detected: bool) -> DropEvent | None:
        """One tick at bridge time t (s) with the measured width (m) and the object flag."""
        self._record_period(t)
        self.observe(width)
        low = width if self._low is None else self._low
        self._low = None
        self._last_width = width
        if self._held is None or self._fired:
            return None
        reason = self._reason(width, low, object_detected)
        self._strikes = self._strikes + 1 if reason is not None else 0
        if reason is None or self._strikes < self.config.debounce:
            return None
        self._fired = True
        return DropEvent(t, self._held, width, reason)

    def jitter(self) -> JitterStats:
        if self._n == 0:
            return JitterStats(0, 0.0, 0.0, 0.0)
        return JitterStats(self._n, self._sum / self._n, self._max_err, math.sqrt(self._sum_sq_err / self._n))

    def _reason(self, width: float, low: float, object_detected: bool) -> DropReason | None:
        if width <= self.config.empty_width:
            return DropReason.EMPTY
        if low < self._held - self.config.width_threshold:
            return DropReason.WIDTH
        if self.config.use_object_flag and not object_detected and low <= self._held - self.config.object_lost_closure:
            return DropReason.OBJECT_LOST
        return None

    def _record_period(self, t: float) -> None:
        if self._last_t is not None:
            period = t - self._last_t
            err = period - self.config.period
            self._n, self._sum = self._n + 1, self._sum + period
            self._sum_sq_err += err * err
            self._max_err = max(self._max_err, abs(err))
        self._last_t = t
