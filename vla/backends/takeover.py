"""Expert takeover (HG-DAgger) as a backend wrapper: a learned policy drives first; the scripted
operator takes over when the learned one emits its stop token or once ``after_s`` of robot time has
passed, and drives to the end of the control period. Recordings then start where the learned policy
goes wrong (hovering a few mm or degrees off, stopping too early).

``name`` is the backend driving now, so the chunks on the bus say who made them (``ServoChunk.policy``).
"""

from __future__ import annotations

import numpy as np

from schemas.messages import GroundTruth, Observation
from vla.backend import PolicyBackend


class TakeoverBackend:
    needs_truth = True

    def __init__(self, learner: PolicyBackend, operator: PolicyBackend, after_s: float, stop_threshold: float):
        self.learner, self.operator = learner, operator
        self.after_s, self.stop_threshold = after_s, stop_threshold
        self._driver: PolicyBackend = learner
        self._t0: float | None = None

    @property
    def name(self) -> str:
        return self._driver.name

    def reset(self, task: str, instruction: str) -> None:
        self._driver, self._t0 = self.learner, None
        self.learner.reset(task, instruction)
        self.operator.reset(task, instruction)

    def observe_truth(self, truth: GroundTruth) -> None:
        self.operator.observe_truth(truth)

    def infer(self, obs: Observation) -> np.ndarray:
        if self._driver is self.learner:
            self._t0 = obs.t if self._t0 is None else self._t0
            chunk = np.asarray(self.learner.infer(obs), dtype=float).reshape(-1, 7)
            stopped = bool(np.any(chunk[:, 6] >= self.stop_threshold))
            if not stopped and obs.t - self._t0 < self.after_s:
                return chunk
            self._driver = self.operator  # the state taken over is the operator's first observation
        return self.operator.infer(obs)
