"""How the simulated 2F-85's own controller drives its fingers and what it reports of them, as the real
one does (``ur/robotiq.py``).

The drive (:class:`FingerDrive`): the real gripper moves its fingers toward the requested position at
its speed setting (rSP 255: 150 mm/s) and, blocked by a part, pushes with its force setting until it is
asked to move again; once the part slips out, the fingers go on at once. The simulated finger servo is
a stiff position servo with a force limit whose reference moves at that speed and never leads the
fingers by more than a little past what saturates the force (so a blocked finger holds the full force
and a freed one moves on without first unwinding a reference that ran ahead).

The report: the position
echo gPO in counts (0 open .. 255 closed, quantised: 0.33 mm of pad gap per count) and gOBJ with the
manual's semantics. The drop monitor and the grasp check see only these, never the exact geometric gap.

gOBJ: a new position request sets it to 0 (moving). The fingers at the requested position give 3. The
fingers stopped short of it give 2 (closing: an object is held) or 1 (opening), and that value is latched
while the fingers stay where they stopped: a part pressed on the tray floor or shaken in the transport
leaves it at 2. Once the fingers move on by more than ``latch_band_counts`` (a part slipping out) it goes
back to 0, and then to 3 at the requested position, or to 2 again on a narrower hold. Closed on nothing,
the pads meet at the end of the stroke: 3, as the firmware reports its mechanical end.

Pure logic: the simulated cell gives :meth:`GripperEcho.request` each command with the pad gap the
fingers reach in free air at it, and feeds :meth:`GripperEcho.update` once per physics step with the pad
gap and the driver joint's speed.
"""

from __future__ import annotations

from dataclasses import dataclass

from services.robot_bridge.ur.robotiq import GripperCalibration, ObjectStatus


@dataclass(frozen=True)
class EchoConfig:
    stall_speed: float = 0.05  # rad/s of the finger driver: slower counts as stopped
    stall_samples: int = 3  # consecutive stopped samples before the fingers count as stopped
    latch_band_counts: int = 2  # the fingers "moved on" once the echo leaves the stop by more than this
    at_position_counts: int = 2  # within this of the free-air position: at the requested position
    empty_gap_m: float = 0.0015  # pads closer than this: met at the end of the stroke, nothing between


@dataclass(frozen=True)
class DriveConfig:
    speed_ctrl_s: float  # the reference's speed toward the request, in actuator ctrl units per s
    lead_ctrl: float  # the reference leads the fingers by at most this (ctrl units)


class FingerDrive:
    """The reference (actuator ctrl) of the finger servo, one :meth:`step` per physics step of ``dt`` s."""

    def __init__(self, config: DriveConfig, dt: float):
        self.config = config
        self._span = config.speed_ctrl_s * dt  # the most the reference moves in one step
        self.reset()

    def reset(self, ctrl: float = 0.0) -> None:
        self.reference = self.target = float(ctrl)

    def request(self, ctrl: float) -> None:
        self.target = float(ctrl)

    def step(self, fingers_ctrl: float) -> float:
        """The reference after one step, with the fingers at ``fingers_ctrl`` (their position in ctrl units)."""
        span, lead = self._span, self.config.lead_ctrl
        moved = self.reference + min(max(self.target - self.reference, -span), span)
        if self.target >= self.reference:  # closing: at most the lead ahead of the fingers
            moved = min(moved, fingers_ctrl + lead)
        else:
            moved = max(moved, fingers_ctrl - lead)
        self.reference = moved
        return moved


class GripperEcho:
    """gPO and gOBJ of one simulated 2F-85. ``calibration`` maps the pad gap to counts (the sim's
    fully open and fully closed gaps at 0 and 255)."""

    def __init__(self, calibration: GripperCalibration, config: EchoConfig = EchoConfig()):
        self.calibration, self.config = calibration, config
        self.position_counts = calibration.open_counts
        self.object_status = ObjectStatus.AT_POSITION
        self._request: int | None = None
        self._target = calibration.open_counts  # the echo at the requested position (free air)
        self._closing = False
        self._stopped_at: int | None = None  # the echo where the fingers stopped (gOBJ 1 or 2)
        self._still = 0

    def request(self, command: float, free_gap_m: float) -> None:
        """A position request (0 open .. 1 closed), whose position the fingers reach at ``free_gap_m`` in
        free air. The same request again is no new motion."""
        counts = self.calibration.counts_from_command(command)
        if counts == self._request:
            return
        self._target = self.calibration.counts(free_gap_m)
        self._closing = self._request is None or counts > self._request
        self._request, self.object_status, self._stopped_at, self._still = counts, ObjectStatus.MOVING, None, 0

    @property
    def object_detected(self) -> bool:
        return self.object_status == ObjectStatus.STOPPED_CLOSING

    @property
    def width_m(self) -> float:
        """The pad gap as the bridge reads it: from the echo, through the calibration."""
        return self.calibration.width_m(self.position_counts)

    def update(self, gap_m: float, driver_speed: float) -> None:
        cfg = self.config
        self.position_counts = self.calibration.counts(gap_m)
        self._still = self._still + 1 if abs(driver_speed) < cfg.stall_speed else 0
        if self._stopped_at is not None:
            if abs(self.position_counts - self._stopped_at) <= cfg.latch_band_counts:
                return  # latched
            self.object_status, self._stopped_at = ObjectStatus.MOVING, None
        if self.object_status != ObjectStatus.MOVING:
            return
        if abs(self.position_counts - self._target) <= cfg.at_position_counts or gap_m <= cfg.empty_gap_m:
            self.object_status = ObjectStatus.AT_POSITION
        elif self._still >= cfg.stall_samples:
            self._stopped_at = self.position_counts
            self.object_status = ObjectStatus.STOPPED_CLOSING if self._closing else ObjectStatus.STOPPED_OPENING
