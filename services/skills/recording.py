"""Recording a skill: a sequence of base-frame TCP poses with gripper events (a teleoperated run, or
in simulation the scripted operator's reference sequence) -> a :class:`Skill`.

The extraction part ``[0, place_start)`` becomes relative waypoints, ``relative(start_pose, pose)``;
the placement part ``[place_start, end)`` is kept absolute. Densely recorded poses can be simplified
(Ramer-Douglas-Peucker on position and orientation), always keeping gripper events and segment ends.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from geometry import pose as P
from schemas.messages import Task

from .library import CLOSE_COMMAND, Skill, SkillError, build_skill, skill_to_json


@dataclass(frozen=True)
class RecordingConfig:
    """How a recorded sequence becomes waypoints."""

    default_speed: float = 0.05  # m/s for recorded points that carry no speed (teleop samples)
    default_accel: float = 0.5  # m/s^2 for recorded points that carry no acceleration
    default_blend: float = 0.002  # m for recorded points that carry no blend radius
    simplify: bool = False  # drop points the neighbours' straight line already passes through
    position_tolerance_m: float = 0.0005  # a point farther than this from the line is kept
    angle_tolerance_rad: float = 0.01  # a point whose orientation deviates more than this is kept


@dataclass(frozen=True)
class SkillInfo:
    """What a recording cannot tell: the skill's identity and its failure-detection settings."""

    name: str
    description: str
    task: Task
    grasp_threshold_m: float = 0.002  # see Skill.grasp_threshold_m
    drop_monitor_until: int | None = None  # see Skill.drop_monitor_until
    source: str = ""  # see Skill.source


def skill_from_recording(points: Sequence[dict[str, Any]], start_pose: np.ndarray, place_start: int,
                         info: SkillInfo, pickup_index: int | None = None,
                         config: RecordingConfig = RecordingConfig()) -> Skill:
    """Build a skill from recorded ``points`` (dicts with ``pose`` (6,) base frame and optional
    ``speed``, ``accel``, ``blend``, ``gripper``). ``place_start`` is the first placement point;
    ``pickup_index`` (in ``points``) defaults to the last close action before it."""
    records = [_normalise(p, config) for p in points]
    _check_split(records, place_start)
    pickup = _default_pickup(records, place_start) if pickup_index is None else pickup_index
    keep = _kept_indices(records, place_start, pickup, config)
    ends = {pickup, place_start - 1, len(records) - 1}
    start = np.asarray(start_pose, dtype=float)
    relative = [_waypoint(records[i], P.relative(start, records[i]["pose"]), i in ends)
                for i in keep if i < place_start]
    absolute = [_waypoint(records[i], records[i]["pose"], i in ends) for i in keep if i >= place_start]
    return build_skill({
        "name": info.name, "description": info.description, "task": info.task,
        "relative": relative, "absolute": absolute, "pickup_index": keep.index(pickup),
        "grasp_threshold_m": info.grasp_threshold_m, "drop_monitor_until": info.drop_monitor_until,
        "source": info.source,
    }, origin=f"recording of {info.name!r}")


def save_skill(skill: Skill, path: str | Path) -> Path:
    """Write the skill as pretty JSON (the library's file format); returns the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(skill_to_json(skill), encoding="utf-8")
    return path


def simplify(poses: np.ndarray, protected: set[int], position_tolerance_m: float,
             angle_tolerance_rad: float) -> list[int]:
    """Indices of ``poses`` (n, 6) to keep: every protected index (and both ends) plus, between them,
    the points farther than the tolerances from the interpolation of their kept neighbours."""
    anchors = sorted(protected | {0, len(poses) - 1})
    keep: set[int] = set(anchors)
    for a, b in zip(anchors, anchors[1:], strict=False):
        keep |= _rdp(poses, a, b, position_tolerance_m, angle_tolerance_rad)
    return sorted(keep)


def _rdp(poses: np.ndarray, a: int, b: int, tol_m: float, tol_rad: float) -> set[int]:
    if b - a < 2:
        return set()
    errors = [_deviation(poses[a], poses[b], poses[i], tol_m, tol_rad) for i in range(a + 1, b)]
    worst = int(np.argmax(errors))
    if errors[worst] <= 1.0:
        return set()
    split = a + 1 + worst
    return {split} | _rdp(poses, a, split, tol_m, tol_rad) | _rdp(poses, split, b, tol_m, tol_rad)


def _deviation(a: np.ndarray, b: np.ndarray, x: np.ndarray, tol_m: float, tol_rad: float) -> float:
    """How far x is from the straight segment a-b, in units of the tolerances (> 1: keep x)."""
    ab = b[:3] - a[:3]
    length_sq = float(ab @ ab)
    s = 0.0 if length_sq == 0.0 else float(np.clip((x[:3] - a[:3]) @ ab / length_sq, 0.0, 1.0))
    on_line = P.interpolate(a, b, s)
    position_error = float(np.linalg.norm(x[:3] - on_line[:3]))
    angle_error = P.rotation_angle(P.orientation_error(on_line, x))
    return max(position_error / tol_m, angle_error / tol_rad)


def _normalise(point: dict[str, Any], config: RecordingConfig) -> dict[str, Any]:
    pose = np.asarray(point["pose"], dtype=float)
    if pose.shape != (6,) or not np.all(np.isfinite(pose)):
        raise SkillError(f"recorded pose {point['pose']!r} is not 6 finite numbers")
    return {"pose": pose, "speed": point.get("speed", config.default_speed),
            "accel": point.get("accel", config.default_accel),
            "blend": point.get("blend", config.default_blend), "gripper": point.get("gripper")}


def _check_split(records: list[dict[str, Any]], place_start: int) -> None:
    if not 0 < place_start < len(records):
        raise SkillError(f"place_start {place_start} must leave extraction and placement points "
                         f"in a recording of {len(records)} points")


def _default_pickup(records: list[dict[str, Any]], place_start: int) -> int:
    closes = [i for i in range(place_start) if (records[i]["gripper"] or 0.0) >= CLOSE_COMMAND]
    if not closes:
        raise SkillError("the extraction part of the recording has no close action to pick up with")
    return closes[-1]


def _kept_indices(records: list[dict[str, Any]], place_start: int, pickup: int,
                  config: RecordingConfig) -> list[int]:
    if not 0 <= pickup < place_start:
        raise SkillError(f"pickup index {pickup} is not in the extraction part [0, {place_start})")
    if not config.simplify:
        return list(range(len(records)))
    events = {i for i, r in enumerate(records) if r["gripper"] is not None}
    protected = events | {pickup, place_start - 1, place_start}
    poses = np.stack([r["pose"] for r in records])
    return simplify(poses, protected, config.position_tolerance_m, config.angle_tolerance_rad)


def _waypoint(record: dict[str, Any], pose: np.ndarray, segment_end: bool) -> dict[str, Any]:
    stops = segment_end or record["gripper"] is not None
    return {"pose": [float(v) for v in pose], "speed": record["speed"], "accel": record["accel"],
            "blend": 0.0 if stops else record["blend"], "gripper": record["gripper"]}
