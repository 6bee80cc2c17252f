"""The cell's TCP workspace: the box the bridge refuses motion outside of (``robot_bridge.core.workspace``
in the cell config), and the policy runtime keeps its chunks inside of."""

from __future__ import annotations

import numpy as np

from services.common.config import CellConfig, Frozen

_EDGE = 1e-4  # m: targets brought back into the box land this far inside it, clear of rounding


class Workspace(Frozen):
    # Axis-aligned box of allowed TCP positions in the robot base frame (m).
    min_xyz: tuple[float, float, float] = (-0.80, -0.80, 0.005)
    max_xyz: tuple[float, float, float] = (0.80, 0.80, 0.80)

    def contains(self, xyz) -> bool:
        return all(lo <= v <= hi for v, lo, hi in zip(xyz, self.min_xyz, self.max_xyz, strict=False))

    def keep_inside(self, start: np.ndarray, targets: np.ndarray, margin: float) -> np.ndarray:
        """Targets (N, 3) of a motion from ``start`` (3,) moved into the box shrunk by ``margin`` (m) on
        every side. A start already within the margin bounds the targets where it is (the arm is not
        pushed inward); a start outside the box brings the targets back into it."""
        lo, hi = np.asarray(self.min_xyz), np.asarray(self.max_xyz)
        start = np.asarray(start, dtype=float)
        low = np.minimum(lo + margin, np.maximum(start, lo + _EDGE))
        high = np.maximum(hi - margin, np.minimum(start, hi - _EDGE))
        return np.clip(targets, low, high)


def cell_workspace(cell: CellConfig) -> Workspace:
    """The workspace the cell's bridge enforces, read from the cell config (any host's copy)."""
    core = cell.services.get("robot_bridge", {}).get("core", {})
    return Workspace.model_validate(core.get("workspace", {}))
