"""Side-by-side wrist | side camera snapshot of a freshly reset cell, for eyeballing the scene."""

from __future__ import annotations

import cv2
import numpy as np

from . import placements
from .cell import SimCell, TaskName

SNAPSHOT_SIZE = 256


def snapshot(task: TaskName, seed: int, out_png: str, cell: SimCell | None = None) -> np.ndarray:
    """Write wrist and side images (256 x 256 each) side by side to ``out_png``; returns the RGB image."""
    own = cell is None
    cell = cell or SimCell()
    try:
        cell.reset(task, placements.sample("train", seed))
        images = [cell.render(cam, SNAPSHOT_SIZE, SNAPSHOT_SIZE) for cam in ("wrist", "side")]
    finally:
        if own:
            cell.close()
    image = np.concatenate(images, axis=1)
    cv2.imwrite(out_png, cv2.cvtColor(image, cv2.COLOR_RGB2BGR))
    return image
