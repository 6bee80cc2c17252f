"""Seeded component placements on the fixture board (socket or slot position and yaw, base frame).

Splits (disjoint by construction, checkable with :func:`split_of`):

- ``paper8``: the 8 fixed training placements (like the paper's 8 board locations).
- ``train`` and ``test`` share one range: position in ``BOX``, yaw within +-``YAW_DEG``, cut into a
  grid of ``CELLS`` cells over (x, y, yaw). Every third cell (by index sum) is held out for ``test``;
  ``train`` is the rest. So a test placement differs from every training one in position and
  orientation, as the paper's do, while lying inside the range the policies were trained on (a
  policy is measured on placements it has not seen, not on extrapolation). Test samples also keep
  ``PAPER8_CLEARANCE`` away from the 8 fixed placements. A train sample never falls in the test
  region and vice versa.
"""

from __future__ import annotations

from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict

from .errors import SimError

Split = Literal["paper8", "train", "test"]

# (x_min, x_max, y_min, y_max), base frame, metres.
BOX = (0.02, 0.18, -0.52, -0.38)
YAW_DEG = 20.0
CELLS = (4, 4, 4)  # x, y, yaw
PAPER8_CLEARANCE = (0.01, 3.0)  # m, deg: test samples keep this far from the paper8 placements
_PAPER8_XY = ((0.05, -0.41), (0.15, -0.41), (0.05, -0.49), (0.15, -0.49),
              (0.10, -0.45), (0.03, -0.45), (0.17, -0.45), (0.10, -0.51))
_PAPER8_YAW = (0.0, 10.0, -10.0, 15.0, -15.0, 5.0, -5.0, 0.0)


class Placement(BaseModel):
    """Fixture frame on the board: origin (x, y) on the board surface, rotated by yaw about z."""

    model_config = ConfigDict(frozen=True)

    x: float  # m, base frame
    y: float  # m, base frame
    yaw_deg: float  # deg about base z


def paper8() -> list[Placement]:
    return [Placement(x=x, y=y, yaw_deg=yaw) for (x, y), yaw in zip(_PAPER8_XY, _PAPER8_YAW, strict=True)]


def sample(split: Split, seed: int) -> Placement:
    """One reproducible placement of a split (``paper8`` cycles through the 8 fixed ones)."""
    if split == "paper8":
        return paper8()[seed % len(_PAPER8_XY)]
    if split not in ("train", "test"):
        raise SimError(f"unknown placement split {split!r}")
    rng = np.random.default_rng(seed)
    while True:  # rejection into the split's cells
        p = Placement(x=rng.uniform(*BOX[:2]), y=rng.uniform(*BOX[2:]), yaw_deg=rng.uniform(-YAW_DEG, YAW_DEG))
        if split_of(p) == split:
            return p


def sample_many(split: Split, n: int, seed: int) -> list[Placement]:
    return [sample(split, seed * 100_003 + i) for i in range(n)]


def split_of(placement: Placement) -> Split | None:
    """Which split's region the placement lies in (None: outside every region)."""
    if placement in paper8():
        return "paper8"
    p = placement
    if not (BOX[0] <= p.x <= BOX[1] and BOX[2] <= p.y <= BOX[3] and abs(p.yaw_deg) <= YAW_DEG):
        return None
    if _cell_index_sum(p) % 3 != 0:
        return "train"
    near_paper8 = any(np.hypot(p.x - q.x, p.y - q.y) < PAPER8_CLEARANCE[0]
                      and abs(p.yaw_deg - q.yaw_deg) < PAPER8_CLEARANCE[1]
                      for q in paper8())
    return None if near_paper8 else "test"


def _cell_index_sum(p: Placement) -> int:
    def index(v: float, lo: float, hi: float, n: int) -> int:
        return min(int((v - lo) / (hi - lo) * n), n - 1)

    nx, ny, nyaw = CELLS
    return index(p.x, *BOX[:2], nx) + index(p.y, *BOX[2:], ny) + index(p.yaw_deg, -YAW_DEG, YAW_DEG, nyaw)
