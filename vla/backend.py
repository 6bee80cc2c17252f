"""The one interface every policy backend implements (scripted, torch, openpi, openvla).

A backend maps an observation and the instruction to an action chunk ``(N, 7)``: per step a
base-frame TCP delta ``[dx, dy, dz, drx, dry, drz]`` and a gripper value (0 open .. 1 closed, or the
stop token 255). Chunk execution and stop-token decoding wrap a backend; they are not its business.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from schemas.messages import GroundTruth, Observation


class PolicyBackend(Protocol):
    name: str
    # True for privileged simulation-only backends: the runtime then feeds them ground truth.
    needs_truth: bool

    def reset(self, task: str, instruction: str) -> None:
        """A new control period starts (new episode, or this role takes over again)."""

    def observe_truth(self, truth: GroundTruth) -> None:
        """Privileged simulation state; only called when ``needs_truth``."""

    def infer(self, obs: Observation) -> np.ndarray:
        """The action chunk (N, 7) for this observation."""
