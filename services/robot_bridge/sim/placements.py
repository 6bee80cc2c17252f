"""Seeded component placements on the fixture board (socket or slot position and yaw, base frame).

Splits (disjoint by construction, checkable with :func:`split_of`):

- ``paper8``: the 8 fixed training placements (like the paper's 8 board locations).
- ``train``: position in ``TRAIN_BOX``, yaw within +-``TRAIN_YAW_DEG``.
- ``test``: held out: either the yaw band ``TRAIN_YAW_DEG < |yaw| <= TEST_YAW_DEG`` anywhere in the
  test box, or the position in the ring between ``TRAIN_BOX`` and ``TEST_BOX`` with any yaw up to
  ``TEST_YAW_DEG``. A train sample never falls in the test region and vice versa.
"""

from __future__ import annotations

from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict

from .errors import SimError

Split = Literal["paper8", "train", "test"]

# (x_min, x_max, y_min, y_max), base frame, metres.
TRAIN_BOX = (0.02, 0.18, -0.52, -0.38)
TEST_BOX = (-0.01, 0.21, -0.55, -0.35)
TRAIN_YAW_DEG = 20.0
TEST_YAW_DEG = 30.0
_TEST_YAW_BAND_SHARE = 0.5  # share of test samples drawn from the yaw band (rest from the ring)
_PAPER8_XY = ((0.05, -0.41), (0.15, -0.41), (0.05, -0.49), (0.15, -0.49), (0.10, -0.45), (0.03, -0.45), (0.17, -0.45), (0.10, -0.51))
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
    rng = np.random.default_rng(seed)
    if split == "train":
        return Placement(x=rng.uniform(*TRAIN_BOX[:2]), y=rng.uniform(*TRAIN_BOX[2:]), yaw_deg=rng.uniform(-TRAIN_YAW_DEG, TRAIN_YAW_DEG))
    if split == "test":
        return _sample_test(rng)
    raise SimError(f"unknown placement split {split!r}")


def sample_many(split: Split, n: int, seed: int) -> list[Placement]:
    return [sample(split, seed * 100_003 + i) for i in range(n)]


def split_of(placement: Placement) -> Split | None:
    """Which split's region the placement lies in (None: outside every region)."""
    if placement in paper8():
        return "paper8"
    inside_train = _in_box(placement, TRAIN_BOX)
    if inside_train and abs(placement.yaw_deg) <= TRAIN_YAW_DEG:
        return "train"
    if _in_box(placement, TEST_BOX) and abs(placement.yaw_deg) <= TEST_YAW_DEG:
        return "test"
    return None


def _sample_test(rng: np.random.Generator) -> Placement:
    if rng.uniform() < _TEST_YAW_BAND_SHARE:
        x, y = rng.uniform(*TEST_BOX[:2]), rng.uniform(*TEST_BOX[2:])
        yaw = rng.choice([-1.0, 1.0]) * rng.uniform(TRAIN_YAW_DEG + 1.0, TEST_YAW_DEG)
        return Placement(x=x, y=y, yaw_deg=yaw)
    while True:  # rejection: inside the test box, outside the train box
        x, y = rng.uniform(*TEST_BOX[:2]), rng.uniform(*TEST_BOX[2:])
        if not _in_box(Placement(x=x, y=y, yaw_deg=0.0), TRAIN_BOX, margin=0.005):
            return Placement(x=x, y=y, yaw_deg=rng.uniform(-TEST_YAW_DEG, TEST_YAW_DEG))


def _in_box(p: Placement, box: tuple[float, float, float, float], margin: float = 0.0) -> bool:
    return box[0] - margin <= p.x <= box[1] + margin and box[2] - margin <= p.y <= box[3] + margin
