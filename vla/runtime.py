"""Chunk execution around a backend: when to re-infer, how much of a chunk to run, and the stop
token. Pure logic; the policy service is its Zenoh edge."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pydantic import Field

from schemas.messages import Observation
from services.common.config import Frozen
from services.common.workspace import Workspace
from vla.backend import PolicyBackend
from vla.stop_token import StopTokenConfig, decode_chunk


class RuntimeConfig(Frozen):
    # Policy rate: one action step per 1/rate_hz seconds of robot time.
    rate_hz: float = 10.0
    # Steps of each chunk executed open-loop before the next inference (action chunking).
    execute_steps: int = 4
    # A decoded gripper value at or above this is the stop token (255 nominal; regression heads drift).
    stop_threshold: float = 200.0
    # A step faster than these is scaled down before it is sent (m/s, rad/s): a learned policy's
    # outlier stays inside the bridge's limits (0.25 m/s) instead of being refused there.
    max_speed: float = 0.2
    max_angular_speed: float = 1.0
    # Chunks are kept this far (m) inside the cell's workspace (the box the bridge refuses motion outside
    # of): a step toward the board's floor or the box's walls is cut short there instead of the whole
    # chunk being refused and the arm held. The bridge checks from where the arm is when the chunk
    # arrives, the runtime from the observation: the margin covers the motion in between.
    workspace_margin_m: float = Field(0.01, ge=0.0)


@dataclass(frozen=True)
class Decision:
    steps: np.ndarray | None  # (k, 7) steps to send, or None
    stop: bool  # the stop token was emitted
    stop_value: float = 0.0


class ChunkRunner:
    """``stop_needs_held_part``: the corrector's stop token says "regrasped"; it counts only while the
    gripper reports a part held (gOBJ 2, what a real 2F-85 gives). A stop on empty fingers is withheld
    (counted): the arm holds for one step and the policy goes on acting, instead of handing the skill a
    gripper with nothing in it."""

    def __init__(self, backend: PolicyBackend, config: RuntimeConfig, workspace: Workspace | None = None,
                 stop_needs_held_part: bool = False):
        self.backend = backend
        self.config = config
        self.workspace = workspace
        self.stop_needs_held_part = stop_needs_held_part
        self._next_t = 0.0
        self.stopped = False
        self.clamped_steps = 0
        self.workspace_clipped_steps = 0
        self.withheld_stops = 0
        self._stop_token = StopTokenConfig(config.stop_threshold)

    @property
    def step_dt(self) -> float:
        return 1.0 / self.config.rate_hz

    def start(self, task: str, instruction: str, now_t: float) -> None:
        """This role takes control (a new epoch): fresh backend state, infer at once."""
        self.backend.reset(task, instruction)
        self._next_t, self.stopped = now_t, False

    def due(self, obs: Observation) -> bool:
        """Re-infer once the executed part of the last chunk has run out, or the arm already rests."""
        if self.stopped:
            return False
        return obs.t + 1e-6 >= self._next_t or obs.state.motion == "idle"

    def _clamped(self, steps: np.ndarray) -> np.ndarray:
        if len(steps) == 0:
            return steps
        dt = self.step_dt
        squared = steps[:, :6] ** 2
        lin = np.sqrt(squared[:, :3].sum(axis=1)) / (self.config.max_speed * dt)  # speed over its limit
        ang = np.sqrt(squared[:, 3:].sum(axis=1)) / (self.config.max_angular_speed * dt)
        over = np.maximum(lin, ang)
        fast = over > 1.0
        if not fast.any():
            return steps
        self.clamped_steps += int(fast.sum())
        out = steps.copy()
        # A hair inside the limit: at 10 Hz it is the bridge's own per-step limit (0.02 m), which a scaled
        # step rounded up past would be refused for, every chunk.
        out[fast, :6] *= ((1.0 - 1e-9) / over[fast])[:, None]
        return out

    def _inside(self, steps: np.ndarray, tcp_pose) -> np.ndarray:
        """Steps whose targets, from the TCP pose of the observation, stay inside the workspace margin
        (the translation of a step is added in the base frame, so the targets are clipped and the steps
        taken between them)."""
        if self.workspace is None or len(steps) == 0:
            return steps
        start = np.asarray(tcp_pose, dtype=float)[:3]
        targets = start + np.cumsum(steps[:, :3], axis=0)
        inside = self.workspace.keep_inside(start, targets, self.config.workspace_margin_m)
        moved = np.any(np.abs(inside - targets) > 1e-9, axis=1)
        if not moved.any():
            return steps
        self.workspace_clipped_steps += int(moved.sum())
        out = steps.copy()
        out[:, :3] = np.diff(np.vstack([start, inside]), axis=0)
        return out

    def act(self, obs: Observation) -> Decision:
        chunk = np.asarray(self.backend.infer(obs), dtype=float).reshape(-1, 7)
        decoded = decode_chunk(chunk, self._stop_token)
        executable = self._inside(self._clamped(decoded.steps[: self.config.execute_steps]), obs.state.tcp_pose)
        if decoded.stopped and len(executable) == 0:
            if self.stop_needs_held_part and not obs.state.object_detected:
                # Answered with one step of holding still, the gripper as commanded: the bridge asks again
                # when it has run, as after any chunk. Answered with nothing, a fast-paced simulation waited
                # out its 2 s for the answer, and a real arm's servo watchdog stopped it.
                self.withheld_stops += 1
                hold = np.zeros((1, 7))
                hold[0, 6] = obs.state.gripper_command
                self._next_t = obs.t + self.step_dt
                return Decision(hold, False)
            self.stopped = True
            return Decision(None, True, decoded.stop_value)
        self._next_t = obs.t + len(executable) * self.step_dt
        return Decision(executable if len(executable) else None, False)
