"""The scripted operator: privileged, simulation only. It stands in for the paper's teleoperator
(demonstrations) and is the upper bound a learned policy is measured against. It reads ground truth
from the ``sim/truth`` key (handed in by the runtime) and never imports the simulator.

Planner role: approach the pre-grasp pose (via a point above it), with human-like variation that
fades near the goal, then emit the stop token. ``stop_offset_mm`` stops short on purpose, for
tolerance studies. Corrector role: open, go above the component where it lies, descend, close, lift
(the paper's pick-and-lift), then emit the stop token so the skill resumes its placement.
"""

from __future__ import annotations

import numpy as np

from geometry import pose as P
from schemas.messages import STOP_TOKEN, GroundTruth, Observation
from services.common.config import Frozen
from vla.backends.scripted_motion import chunk_toward, error


class ScriptedConfig(Frozen):
    # Seconds per action step (the policy rate's period).
    step_dt: float = 0.1
    # Steps per chunk.
    chunk_steps: int = 4
    # Approach speed (m/s) and angular speed (rad/s) of the operator's hand.
    speed: float = 0.1
    angular_speed: float = 0.8
    # Slower speed for the last centimetres (m/s) and the distance where it starts (m).
    fine_speed: float = 0.03
    # Angular speed over the same last centimetres (rad/s; None: angular_speed). A slow final turn
    # spreads a yaw correction over several frames of a demonstration instead of one step.
    fine_angular_speed: float | None = None
    # Deceleration toward each goal (m/s^2): the hand slows down instead of stopping dead.
    decel: float = 0.25
    fine_distance: float = 0.02
    # Height of the via point above the target (m).
    via_height: float = 0.06
    # The via point counts as passed within this distance (m): the hand turns toward the target
    # without stopping there.
    via_radius: float = 0.03
    # Closer than this to the target (m) the hand goes straight to it, via point or not: where it takes
    # over from a learned policy near the goal (the via point is for the approach from afar).
    direct_distance: float = 0.03
    # Stop when within these errors of the target (m, rad).
    stop_tolerance_m: float = 0.0008
    stop_tolerance_rad: float = 0.01
    # Human-like variation: amplitude of a slow lateral wander (m), fading within fade_distance (m).
    wander_m: float = 0.01
    fade_distance: float = 0.05
    # DART-style execution noise: per-step Gaussian position noise (m, std), fading linearly within
    # noise_fade_distance (m) of the target, so demonstrations visit (and correct) off-course states.
    noise_m: float = 0.0
    # ...and per-step yaw noise (rad, std) about the base z axis, fading the same way: without it the
    # demonstrations hold a yaw error only right after a kick.
    noise_rad: float = 0.0
    noise_fade_distance: float = 0.02
    # Kicks near the goal: within kick_distance (m) of the target, with kick_probability per inference
    # (at most max_kicks per approach), the first step of a chunk is pushed kick_m (m) sideways and turned
    # kick_rad about z, so demonstrations show the last millimetres corrected, not only approached.
    kick_m: float = 0.0
    kick_rad: float = 0.0
    kick_probability: float = 0.0
    kick_distance: float = 0.02
    max_kicks: int = 2
    # Stop this far from the true pre-grasp pose, along the tool x axis (mm): for tolerance studies.
    stop_offset_mm: float = 0.0
    # Corrector: lift after the regrasp (m); the close is held at least close_hold_steps inferences and
    # until the width changed less than settle_width_m (m) between two (at most close_max_steps).
    lift_height: float = 0.05
    close_hold_steps: int = 3
    close_max_steps: int = 10
    settle_width_m: float = 0.0003
    # The component counts as at rest after rest_samples truth samples slower than these (m/s, rad/s);
    # its grasp pose is latched only then, and re-latched if it moves more than relatch_distance (m).
    rest_speed: float = 0.005
    rest_angular_speed: float = 0.05
    rest_samples: int = 2
    relatch_distance: float = 0.002
    # Open enough to descend over the component (m) when the truth gives no regrasp opening (else that
    # opening, to within open_tolerance); closed below empty_width (m) holds nothing. The 2F-85's
    # position command: gap = gripper_stroke_m * (1 - command).
    open_width: float = 0.06
    open_tolerance: float = 0.004
    empty_width: float = 0.002
    gripper_stroke_m: float = 0.085
    # Missed regrasps retried from 'open' before the stop token is emitted regardless.
    max_regrasps: int = 2
    # A move toward the above/grasp/lift pose that came no closer by stall_progress_m (m) within
    # stall_s (s, robot time) is blocked (the fingers rest on the board, a lever or the part, or the
    # bridge refuses the target): a missed regrasp, never an endless push.
    stall_s: float = 3.0
    stall_progress_m: float = 0.001
    # Inferences to wait at the top for the gripper to report the object before a regrasp.
    detect_wait_steps: int = 5
    # A truth sample older than this (s) than the observation is not used for the grasp check.
    truth_max_age: float = 0.15
    # The planner holds while its truth sample is further than this (s) from the observation's time,
    # either way: after a simulation reset the clock restarts, and a sample from before it (another
    # placement) must not be chased.
    truth_max_skew: float = 0.5
    seed: int = 0


def _with_offset(pose: np.ndarray, offset_m: float) -> np.ndarray:
    return P.compose(pose, np.array([offset_m, 0.0, 0.0, 0.0, 0.0, 0.0]))


class ScriptedPlanner:
    name = "scripted"
    needs_truth = True

    def __init__(self, config: ScriptedConfig):
        self.config = config
        self.truth: GroundTruth | None = None
        self._rng = np.random.default_rng(config.seed)
        self._wander_phase = np.zeros(2)
        self._via_reached = False
        self._kicks = 0

    def reset(self, task: str, instruction: str) -> None:
        self._wander_phase = self._rng.uniform(0, 2 * np.pi, 2)
        self._via_reached = False
        self._kicks = 0

    def observe_truth(self, truth: GroundTruth) -> None:
        self.truth = truth

    def _target(self) -> np.ndarray:
        return _with_offset(np.asarray(self.truth.pregrasp_pose), self.config.stop_offset_mm / 1000.0)

    def infer(self, obs: Observation) -> np.ndarray:
        c = self.config
        if self.truth is None or abs(obs.t - self.truth.t) > c.truth_max_skew:
            return np.zeros((1, 7))  # no current ground truth: hold
        tcp = np.asarray(obs.state.tcp_pose)
        target = self._target()
        via = target.copy()
        via[2] += c.via_height
        pos_err, rot_err = error(tcp, target)
        if not self._via_reached and (error(tcp, via)[0] < c.via_radius or pos_err < c.direct_distance):
            self._via_reached = True
        aim = target if self._via_reached else via
        if self._via_reached and pos_err < c.stop_tolerance_m and rot_err < c.stop_tolerance_rad:
            return np.array([[0, 0, 0, 0, 0, 0, STOP_TOKEN]], dtype=float)
        fine = self._via_reached and pos_err < c.fine_distance
        speed = c.fine_speed if fine else c.speed
        angular_speed = c.fine_angular_speed if fine and c.fine_angular_speed is not None else c.angular_speed
        chunk = chunk_toward(tcp, aim, c.chunk_steps, speed * c.step_dt, angular_speed * c.step_dt,
                             obs.state.gripper_command, self._wander(tcp, aim, obs.t), c.decel * c.step_dt**2)
        fade = min(1.0, pos_err / c.noise_fade_distance)
        if c.noise_m > 0.0:
            chunk[:, :3] += self._rng.normal(0.0, c.noise_m * fade, (len(chunk), 3))
            norm = np.linalg.norm(chunk[:, :3], axis=1, keepdims=True)
            chunk[:, :3] *= np.minimum(1.0, speed * c.step_dt / np.maximum(norm, 1e-12))  # the hand's speed cap
        if c.noise_rad > 0.0:
            chunk[:, 5] += self._rng.normal(0.0, c.noise_rad * fade, len(chunk))
        if self._via_reached and pos_err < c.kick_distance and self._kicks < c.max_kicks \
                and c.kick_probability > 0.0 and self._rng.random() < c.kick_probability:
            self._kicks += 1
            direction = self._rng.uniform(0.0, 2.0 * np.pi)
            chunk[0, :2] += c.kick_m * np.array([np.cos(direction), np.sin(direction)])
            chunk[0, 5] += c.kick_rad * self._rng.choice([-1.0, 1.0])
        return chunk

    def _wander(self, tcp: np.ndarray, aim: np.ndarray, t: float) -> np.ndarray:
        c = self.config
        fade = min(1.0, np.linalg.norm(aim[:3] - tcp[:3]) / c.fade_distance)
        times = t + c.step_dt * np.arange(1, c.chunk_steps + 1)
        xy = c.wander_m * fade * np.sin(0.7 * times[:, None] + self._wander_phase[None, :])
        return np.column_stack([xy, np.zeros(c.chunk_steps)])


class ScriptedCorrector:
    """Stages: ``open`` (open the hand, go above the component, latch its grasp pose once it lies at
    rest), ``descend`` (back to ``open`` if the component moves meanwhile), ``close`` (until the
    fingers stopped moving), ``lift``, then a grasp check: holding it, the stop token; missed, or a
    move blocked on the way, a regrasp from ``open`` (at most ``max_regrasps``, then the stop token all
    the same, so the skill's own checks and the supervisor's retry limit decide). It opens only as wide
    as the regrasp needs (the truth's opening: the fingers stay clear of what lies beside the part), and
    gives up at once, with the stop token, on a part at rest that no grasp it can reach holds clear of
    everything else (``gave_up`` says why)."""

    name = "scripted"
    needs_truth = True

    def __init__(self, config: ScriptedConfig):
        self.config = config
        self.truth: GroundTruth | None = None
        self.reset("", "")

    def reset(self, task: str, instruction: str) -> None:
        self._stage, self._hold, self._grasp = "open", 0, None
        self._regrasps = 0
        self._open_command = 0.0
        self.gave_up = ""
        self._check = 0  # inferences waited at the top for the gripper to report the object
        self._last_width: float | None = None
        self._previous: GroundTruth | None = None  # the truth sample before self.truth
        self._rest = 0  # consecutive truth samples with the component (nearly) still
        self._progress: tuple[str, float, float] | None = None  # (stage, closest distance, when)

    def observe_truth(self, truth: GroundTruth) -> None:
        if self.truth is not None and truth.seq == self.truth.seq:
            return
        self._previous, self.truth = self.truth, truth
        if self._previous is None or truth.t <= self._previous.t:
            self._rest = 0
            return
        moved, turned = error(np.asarray(self._previous.component_pose), np.asarray(truth.component_pose))
        speed = moved / (truth.t - self._previous.t)
        still = (speed < self.config.rest_speed
                 and turned / (truth.t - self._previous.t) < self.config.rest_angular_speed)
        self._rest = self._rest + 1 if still else 0

    @property
    def stage(self) -> str:
        return self._stage

    @property
    def component_at_rest(self) -> bool:
        return self._rest >= self.config.rest_samples

    def infer(self, obs: Observation) -> np.ndarray:
        if self.truth is None:
            return np.zeros((1, 7))
        tcp = np.asarray(obs.state.tcp_pose)
        chunk = getattr(self, f"_{self._stage}")(tcp, obs)
        stops = chunk[:, 6] == STOP_TOKEN
        if stops.any() and (len(chunk) != 1 or np.any(chunk[:, :6] != 0.0)):
            raise AssertionError("a corrector chunk holds the stop token and a motion")
        return chunk

    def _chunk(self, tcp, target, gripper, speed=None) -> np.ndarray:
        c = self.config
        return chunk_toward(tcp, target, c.chunk_steps, (speed or c.speed) * c.step_dt,
                            c.angular_speed * c.step_dt, gripper, brake_step_m=c.decel * c.step_dt**2)

    def _hold_still(self, gripper: float) -> np.ndarray:
        return np.tile(np.array([0, 0, 0, 0, 0, 0, gripper], dtype=float), (self.config.chunk_steps, 1))

    @staticmethod
    def _stop() -> np.ndarray:
        """The stop token alone: no motion in the same chunk."""
        return np.array([[0, 0, 0, 0, 0, 0, STOP_TOKEN]], dtype=float)

    def _above(self, pose: np.ndarray, height: float) -> np.ndarray:
        up = np.asarray(pose, dtype=float).copy()
        up[2] += height
        return up

    def _opening(self) -> tuple[float, float]:
        """(gripper command, width at which the hand counts as open) for the regrasp."""
        c, width = self.config, self.truth.grasp_open_width_m
        if width is None:
            return 0.0, c.open_width
        return float(np.clip(1.0 - width / c.gripper_stroke_m, 0.0, 1.0)), min(c.open_width, width - c.open_tolerance)

    def _open(self, tcp, obs):
        c = self.config
        grasp = np.asarray(self.truth.grasp_pose)  # where the component lies now (it may still move)
        via = self._above(grasp, c.via_height)
        command, opened = self._opening()
        if self.component_at_rest and self.truth.grasp_clear is False:
            self.gave_up = "no grasp it reaches holds the part clear of everything else where it lies"
            return self._stop()
        if self.component_at_rest and obs.state.gripper_width > opened and error(tcp, via)[0] < 0.004:
            self._grasp, self._open_command = grasp, command  # latched only once it lies still
            self._stage = "descend"
            return self._chunk(tcp, self._grasp, command, c.fine_speed)
        if not self.component_at_rest:
            self._progress = None  # following a part that still moves is no stall
        elif self._stalled(tcp, via, obs.t, arrived_m=0.004):
            return self._missed()
        return self._chunk(tcp, via, command)

    def _descend(self, tcp, obs):
        c = self.config
        moved = error(self._grasp, np.asarray(self.truth.grasp_pose))[0]
        if moved > c.relatch_distance:
            self._stage = "open"  # it moved (or was nudged): latch afresh from above
            return self._open(tcp, obs)
        if error(tcp, self._grasp)[0] < c.stop_tolerance_m * 2:
            self._stage, self._hold, self._last_width = "close", 0, None
            return self._close(tcp, obs)
        if self._stalled(tcp, self._grasp, obs.t, arrived_m=c.stop_tolerance_m * 2):
            return self._missed()
        return self._chunk(tcp, self._grasp, self._open_command, c.fine_speed)

    def _close(self, tcp, obs):
        c = self.config
        width = obs.state.gripper_width
        settled = self._last_width is not None and abs(width - self._last_width) < c.settle_width_m
        self._last_width = width
        if (obs.state.gripper_command >= 1.0 and self._hold >= c.close_hold_steps
                and (settled or self._hold >= c.close_max_steps)):
            self._stage = "lift"
            return self._lift(tcp, obs)
        self._hold += 1
        return self._hold_still(1.0)

    def _lift(self, tcp, obs):
        c = self.config
        top = self._above(self._grasp, c.lift_height)
        if error(tcp, top)[0] >= 0.003:
            if self._stalled(tcp, top, obs.t, arrived_m=0.003):
                return self._missed()
            return self._chunk(tcp, top, 1.0, c.fine_speed * 2)
        if self.truth.t < obs.t - c.truth_max_age:
            return self._hold_still(1.0)  # judge the grasp on a fresh sample
        if self._holds(obs) or self._regrasps >= c.max_regrasps:
            return self._stop()
        if self._holds(obs, detected=False) and self._check < c.detect_wait_steps:
            self._check += 1  # held but the fingers still move (a tilted part settling): wait
            return self._hold_still(1.0)
        return self._missed()

    def _missed(self) -> np.ndarray:
        """Open and try again where it lies now; past max_regrasps, the stop token."""
        if self._regrasps >= self.config.max_regrasps:
            return self._stop()
        self._regrasps += 1
        self._stage, self._grasp, self._check = "open", None, 0
        return self._hold_still(0.0)

    def _stalled(self, tcp, target, t: float, arrived_m: float) -> bool:
        """The move of this stage toward ``target`` came no closer by stall_progress_m in stall_s."""
        c = self.config
        distance = error(tcp, target)[0]
        if distance < arrived_m:
            self._progress = None
            return False
        if (self._progress is None or self._progress[0] != self._stage
                or distance < self._progress[1] - c.stall_progress_m or t < self._progress[2]):
            self._progress = (self._stage, distance, t)
            return False
        if t - self._progress[2] > c.stall_s:
            self._progress = None
            return True
        return False

    def _holds(self, obs, detected: bool = True) -> bool:
        """Privileged check (both pads on the lifted component), the hand did not close on nothing, and
        (``detected``) the gripper reports the object (stalled on it): what the drop monitor watches."""
        held = self.truth.flags.get("component_held", True)
        return bool(held and obs.state.gripper_width > self.config.empty_width
                    and (obs.state.object_detected or not detected))
