"""Waypoint generation: the paper's G_k (full path from the TCP pose where the planner stopped) and
G_k^rem (the placement path a resume runs after a correction).

The path is split into the segments the skill engine sends one at a time, so that it can check the
grasp and arm the drop monitor between them:

- ``pick``:  relative waypoints up to and including the pick-up gripper action,
- ``lift``:  the rest of the relative waypoints (absent when the pick-up is the last one),
- ``place``: the absolute waypoints.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
from pydantic import ValidationError

from geometry import pose as P
from schemas.messages import PathWaypoint

from .library import Skill, SkillError, SkillWaypoint

Phase = Literal["pick", "lift", "place"]


@dataclass(frozen=True)
class PathSegment:
    """One path the skill engine sends to the bridge."""

    phase: Phase
    first_index: int  # index of its first waypoint in the whole skill (relative, then absolute)
    waypoints: tuple[PathWaypoint, ...]

    @property
    def last_index(self) -> int:
        return self.first_index + len(self.waypoints) - 1


def resolve_relative(skill: Skill, tcp_pose: np.ndarray) -> list[PathWaypoint]:
    """Relative waypoints in the base frame: ``compose(tcp_pose, relative)``. tcp_pose is (6,)."""
    start = np.asarray(tcp_pose, dtype=float)
    return [_path_waypoint(w, P.compose(start, np.array(w.pose))) for w in skill.relative]


def absolute_waypoints(skill: Skill) -> list[PathWaypoint]:
    """The placement waypoints, unchanged (base frame)."""
    return [_path_waypoint(w, np.array(w.pose)) for w in skill.absolute]


def full_path(skill: Skill, tcp_pose: np.ndarray) -> list[PathSegment]:
    """G_k: the pick, lift (if any) and place segments, resolved from the TCP pose (6,)."""
    extraction = resolve_relative(skill, tcp_pose)
    split = skill.pickup_index + 1
    segments = [PathSegment("pick", 0, tuple(extraction[:split]))]
    if split < len(extraction):
        segments.append(PathSegment("lift", split, tuple(extraction[split:])))
    return segments + remaining_path(skill)


def remaining_path(skill: Skill) -> list[PathSegment]:
    """G_k^rem: only the place segment (extraction is done once the corrector regrasped)."""
    return [PathSegment("place", len(skill.relative), tuple(absolute_waypoints(skill)))]


def _path_waypoint(waypoint: SkillWaypoint, pose: np.ndarray) -> PathWaypoint:
    try:
        return PathWaypoint(pose=[float(v) for v in pose], speed=waypoint.speed, accel=waypoint.accel,
                            blend=waypoint.blend, gripper=waypoint.gripper)
    except ValidationError as exc:
        raise SkillError(f"waypoint resolves outside the wire bounds: {exc}") from None
