"""Test helpers: run a reference skill from a (possibly offset) start pose through the bridge's motion
executor, the way the skill engine does: extraction waypoints relative to where the TCP stopped,
placement waypoints absolute, each stretch one blended path."""

from __future__ import annotations

import numpy as np

from geometry import pose as P
from schemas.messages import MotionProgress
from services.robot_bridge.sim.cell import SimCell
from services.robot_bridge.sim.placements import Placement
from services.robot_bridge.sim.tasks.base import Task

from .executor import Executor

APPROACH_SPEED = 0.25  # m/s, stand-in for the planner's approach from home
APPROACH_ACCEL = 1.0


def offset_pose(pose: np.ndarray, dx: float = 0.0, dy: float = 0.0, dyaw_deg: float = 0.0) -> np.ndarray:
    """Shift a tool-down pose by (dx, dy) in its own tool frame and turn it about the tool axis."""
    delta = np.array([dx, dy, 0.0, 0.0, 0.0, np.deg2rad(dyaw_deg)])
    return P.compose(pose, delta)


def skill_waypoints(task: Task, placement: Placement, start: np.ndarray) -> tuple[list[dict], int, int]:
    """The task's reference skill started at ``start``: waypoint dicts, pick index, placement start."""
    skill = task.reference_skill(placement)
    wps = skill.as_dicts()
    for wp, rel in zip(wps, skill.relative_poses(task.pregrasp_pose(placement)), strict=False):  # placement: absolute
        wp["pose"] = P.compose(start, rel)
    return wps, skill.pick_index, skill.place_start


def resolved_waypoints(cell: SimCell, placement: Placement, start: np.ndarray) -> tuple[list[dict], int, int]:
    return skill_waypoints(cell.task, placement, start)


def approach(ex: Executor, start: np.ndarray) -> MotionProgress:
    return ex.move(start, APPROACH_SPEED, APPROACH_ACCEL)


def episode(cell: SimCell, task: str, placement: Placement, dx=0.0, dy=0.0, dyaw_deg=0.0,
            stop: int | None = None) -> tuple[dict, MotionProgress]:
    """Reset, approach the (offset) pre-grasp pose, run the skill's waypoints up to ``stop``: the ground
    truth afterwards and how the skill's path ended."""
    cell.reset(task, placement)
    ex = Executor(cell)
    start = offset_pose(cell.pregrasp_pose(), dx, dy, dyaw_deg)
    assert approach(ex, start).state == "done"
    wps, _, _ = resolved_waypoints(cell, placement, start)
    progress = ex.run(wps[:stop])
    return cell.truth(), progress


def run_episode(cell: SimCell, task: str, placement: Placement, dx=0.0, dy=0.0, dyaw_deg=0.0,
                stop: int | None = None) -> dict:
    return episode(cell, task, placement, dx, dy, dyaw_deg, stop)[0]
