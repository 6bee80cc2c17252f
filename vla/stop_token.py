"""Stop-token decoding for action chunks (docs/architecture.md, "One stop token"; the paper's g_stop = 255).

A policy says "I am there" through the gripper dimension: a value no gripper command takes. A
regression head will not output exactly 255, so any value at or above a threshold near it decodes as
the stop token. The steps before the first stop step are executed (gripper clipped into [0, 1]);
the stop step and everything after it are not.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from schemas.errors import SelfVlaError

GRIPPER = 6  # index of the gripper value in a step [dx, dy, dz, drx, dry, drz, g]


class StopTokenError(SelfVlaError, ValueError):
    """A chunk or configuration that cannot be decoded."""


@dataclass(frozen=True)
class StopTokenConfig:
    """Where normal gripper values end and the stop token begins."""

    threshold: float = 200.0  # a gripper value >= this is the stop token (the nominal token is 255)

    def __post_init__(self) -> None:
        if not 1.0 < self.threshold <= 255.0:
            raise StopTokenError(f"stop threshold {self.threshold} must lie in (1, 255]")


@dataclass(frozen=True)
class DecodedChunk:
    """``steps`` (k, 7) to execute, gripper in [0, 1]; ``stop_index`` of the first stop step or None."""

    steps: np.ndarray  # (k, 7), k = stop_index if stopped else the chunk length
    stop_index: int | None
    stop_value: float | None  # the raw gripper value that decoded as the stop token

    @property
    def stopped(self) -> bool:
        return self.stop_index is not None


def first_stop(gripper: np.ndarray, config: StopTokenConfig = StopTokenConfig()) -> int | None:
    """Index of the first gripper value (n,) at or above the threshold, or None."""
    return _first_stop(_finite(np.asarray(gripper, dtype=float), "gripper values"), config.threshold)


def _first_stop(gripper: np.ndarray, threshold: float) -> int | None:
    hits = np.flatnonzero(gripper >= threshold)
    return int(hits[0]) if hits.size else None


def decode_chunk(steps: np.ndarray, config: StopTokenConfig = StopTokenConfig()) -> DecodedChunk:
    """Split a chunk (n, 7) at its first stop step and clip the kept gripper values into [0, 1]."""
    steps = _finite(np.asarray(steps, dtype=float), "chunk")
    if steps.ndim != 2 or steps.shape[1] != GRIPPER + 1:
        raise StopTokenError(f"chunk of shape {steps.shape}, expected (n, {GRIPPER + 1})")
    stop = _first_stop(steps[:, GRIPPER], config.threshold)
    kept = steps[:stop].copy()
    np.clip(kept[:, GRIPPER], 0.0, 1.0, out=kept[:, GRIPPER])
    value = None if stop is None else float(steps[stop, GRIPPER])
    return DecodedChunk(kept, stop, value)


def _finite(values: np.ndarray, what: str) -> np.ndarray:
    if not np.all(np.isfinite(values)):
        raise StopTokenError(f"{what} contain NaN or inf")
    return values
