"""Build the simulated cell and reset it to an episode (task, placement split, seed).

MuJoCo is imported only when a cell is built, so importing this module (and the bridge service that
uses it) costs nothing on a host that drives a real robot.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from services.robot_bridge.sim.cell import SimCell


def make_sim(settings: Mapping[str, Any], task: str, split: str, seed: int) -> SimCell:
    """A simulated cell with ``settings`` (fields of SimConfig), reset to the episode (task, split, seed)."""
    from services.robot_bridge.sim.cell import SimCell
    from services.robot_bridge.sim.config import SimConfig

    sim = SimCell(SimConfig(**settings))
    reset_sim(sim, task, split, seed)
    return sim


def reset_sim(sim: SimCell, task: str, split: str, seed: int) -> None:
    """Reset to ``task`` at the placement ``seed`` of ``split`` (paper8: the paper's eight, in turn)."""
    from services.robot_bridge.sim import placements

    placement = placements.paper8()[seed % 8] if split == "paper8" else placements.sample(split, seed)
    sim.reset(task, placement)
