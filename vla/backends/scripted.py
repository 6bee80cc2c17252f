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
    speed: float = 0.15
    angular_speed: float = 0.8
    # Slower speed for the last centimetres (m/s) and the distance where it starts (m).
    fine_speed: float = 0.03
    fine_distance: float = 0.02
    # Height of the via point above the target (m).
    via_height: float = 0.06
    # Stop when within these errors of the target (m, rad).
    stop_tolerance_m: float = 0.0008
    stop_tolerance_rad: float = 0.01
    # Human-like variation: amplitude of a slow lateral wander (m), fading within fade_distance (m).
    wander_m: float = 0.01
    fade_distance: float = 0.05
    # Stop this far from the true pre-grasp pose, along the tool x axis (mm): for tolerance studies.
    stop_offset_mm: float = 0.0
    # Corrector: lift after the regrasp (m) and how many steps the close is held.
    lift_height: float = 0.05
    close_hold_steps: int = 6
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

    def reset(self, task: str, instruction: str) -> None:
        self._wander_phase = self._rng.uniform(0, 2 * np.pi, 2)
        self._via_reached = False

    def observe_truth(self, truth: GroundTruth) -> None:
        self.truth = truth

    def _target(self) -> np.ndarray:
        return _with_offset(np.asarray(self.truth.pregrasp_pose), self.config.stop_offset_mm / 1000.0)

    def infer(self, obs: Observation) -> np.ndarray:
        c = self.config
        if self.truth is None:
            return np.zeros((1, 7))  # no ground truth yet: hold
        tcp = np.asarray(obs.state.tcp_pose)
        target = self._target()
        via = target.copy()
        via[2] += c.via_height
        if not self._via_reached and error(tcp, via)[0] < 0.01:
            self._via_reached = True
        aim = target if self._via_reached else via
        pos_err, rot_err = error(tcp, target)
        if self._via_reached and pos_err < c.stop_tolerance_m and rot_err < c.stop_tolerance_rad:
            return np.array([[0, 0, 0, 0, 0, 0, STOP_TOKEN]], dtype=float)
        speed = c.fine_speed if self._via_reached and pos_err < c.fine_distance else c.speed
        return chunk_toward(tcp, aim, c.chunk_steps, speed * c.step_dt, c.angular_speed * c.step_dt,
                            obs.state.gripper_command, self._wander(tcp, aim, obs.t))

    def _wander(self, tcp: np.ndarray, aim: np.ndarray, t: float) -> np.ndarray:
        c = self.config
        fade = min(1.0, np.linalg.norm(aim[:3] - tcp[:3]) / c.fade_distance)
        times = t + c.step_dt * np.arange(1, c.chunk_steps + 1)
        xy = c.wander_m * fade * np.sin(0.7 * times[:, None] + self._wander_phase[None, :])
        return np.column_stack([xy, np.zeros(c.chunk_steps)])


class ScriptedCorrector:
    name = "scripted"
    needs_truth = True

    def __init__(self, config: ScriptedConfig):
        self.config = config
        self.truth: GroundTruth | None = None
        self._stage = "open"
        self._hold = 0
        self._grasp: np.ndarray | None = None

    def reset(self, task: str, instruction: str) -> None:
        self._stage, self._hold, self._grasp = "open", 0, None

    def observe_truth(self, truth: GroundTruth) -> None:
        self.truth = truth

    def infer(self, obs: Observation) -> np.ndarray:
        if self.truth is None:
            return np.zeros((1, 7))
        tcp = np.asarray(obs.state.tcp_pose)
        stage = getattr(self, f"_{self._stage}")
        return stage(tcp, obs)

    def _chunk(self, tcp, target, gripper, speed=None) -> np.ndarray:
        c = self.config
        return chunk_toward(tcp, target, c.chunk_steps, (speed or c.speed) * c.step_dt,
                            c.angular_speed * c.step_dt, gripper)

    def _above(self, pose: np.ndarray, height: float) -> np.ndarray:
        up = np.asarray(pose, dtype=float).copy()
        up[2] += height
        return up

    def _open(self, tcp, obs):
        self._grasp = np.asarray(self.truth.grasp_pose)  # latch where the component lies now
        via = self._above(self._grasp, self.config.via_height)
        if obs.state.gripper_width > 0.06 and error(tcp, via)[0] < 0.004:
            self._stage = "descend"
        return self._chunk(tcp, via, 0.0)

    def _descend(self, tcp, obs):
        c = self.config
        if error(tcp, self._grasp)[0] < c.stop_tolerance_m * 2:
            self._stage = "close"
        return self._chunk(tcp, self._grasp, 0.0, c.fine_speed)

    def _close(self, tcp, obs):
        self._hold += 1
        if self._hold >= self.config.close_hold_steps:
            self._stage = "lift"
        return np.tile(np.array([0, 0, 0, 0, 0, 0, 1.0]), (self.config.chunk_steps, 1))

    def _lift(self, tcp, obs):
        top = self._above(self._grasp, self.config.lift_height)
        if error(tcp, top)[0] < 0.003:
            return np.array([[0, 0, 0, 0, 0, 0, STOP_TOKEN]], dtype=float)
        return self._chunk(tcp, top, 1.0, self.config.fine_speed * 2)
