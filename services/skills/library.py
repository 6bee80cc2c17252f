"""The skill library: one skill = one JSON file validated by :class:`Skill` (docs/architecture.md, "Skills").

A skill is the paper's waypoint sequence tau: ``relative`` waypoints (poses in the TCP frame at the
moment the planner stopped) for the extraction phase, then ``absolute`` waypoints (robot base frame)
for the placement phase. The skill engine sends it as three path segments (see ``generation.py``):
pick (up to the pick-up gripper action), lift (the rest of the extraction), place (absolute).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from schemas.errors import SelfVlaError
from schemas.messages import Finite, Name, Task, Unit

# A gripper action at or above this command closes the gripper (0 open .. 1 closed).
CLOSE_COMMAND = 0.5

PoseVector = Annotated[tuple[Finite, Finite, Finite, Finite, Finite, Finite], Field()]


class SkillError(SelfVlaError, ValueError):
    """A skill file or skill definition that cannot be used."""


class SkillWaypoint(BaseModel):
    """One waypoint in the UR ``moveL`` path convention (same bounds as ``PathWaypoint``)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    pose: PoseVector  # [x, y, z, rx, ry, rz]: TCP frame (relative) or base frame (absolute)
    speed: Annotated[float, Field(gt=0.0, le=3.0, allow_inf_nan=False)]  # m/s tool speed
    accel: Annotated[float, Field(gt=0.0, le=15.0, allow_inf_nan=False)]  # m/s^2
    blend: Annotated[float, Field(ge=0.0, le=0.2, allow_inf_nan=False)]  # m; 0 = stop exactly
    gripper: Unit | None = None  # gripper action on reaching the waypoint, 0 open .. 1 closed

    @property
    def closes(self) -> bool:
        return self.gripper is not None and self.gripper >= CLOSE_COMMAND

    @property
    def opens(self) -> bool:
        return self.gripper is not None and self.gripper < CLOSE_COMMAND


class Skill(BaseModel):
    """A recorded disassembly skill. Indices into ``absolute`` count from its first waypoint."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    name: Name
    description: str = Field(min_length=1, max_length=1000)  # what skill selection matches against
    task: Task
    relative: tuple[SkillWaypoint, ...] = Field(min_length=1)  # extraction, TCP frame at the stop
    absolute: tuple[SkillWaypoint, ...] = Field(min_length=1)  # placement, robot base frame
    pickup_index: int = Field(ge=0)  # relative waypoint whose close action is the grasp; check follows
    # Grasp failed when the measured gap exceeds the commanded gap by less than this (m).
    grasp_threshold_m: float = Field(gt=0.0, le=0.085, allow_inf_nan=False)
    # The drop monitor is armed over the whole carry: from the grasp check after the pick-up (the lift
    # of a full run, the placement of a resumed one) up to the absolute waypoint of the release; None:
    # the first opening gripper action in ``absolute``.
    drop_monitor_until: int | None = Field(default=None, ge=1)
    # Where the waypoints came from: a freedrive recording on a real arm (which, when) or a conversion.
    source: str = Field(default="", max_length=500)

    @model_validator(mode="after")
    def _consistent(self) -> Skill:
        _check_pickup(self)
        _check_segment_ends(self)
        _check_drop_span(self)
        return self

    @property
    def waypoint_count(self) -> int:
        return len(self.relative) + len(self.absolute)

    @property
    def release_index(self) -> int:
        """Absolute waypoint index of the release: the monitor is disarmed once the one before it is reached."""
        if self.drop_monitor_until is not None:
            return self.drop_monitor_until
        opening = [i for i, w in enumerate(self.absolute) if w.opens]
        return opening[0] if opening else len(self.absolute)


def _check_pickup(skill: Skill) -> None:
    if skill.pickup_index >= len(skill.relative):
        raise ValueError(f"pickup_index {skill.pickup_index} beyond the {len(skill.relative)} relative waypoints")
    if not skill.relative[skill.pickup_index].closes:
        raise ValueError(f"relative waypoint {skill.pickup_index} (pickup_index) carries no close action")


def _check_segment_ends(skill: Skill) -> None:
    """The arm must stop exactly where a segment ends and where the gripper acts."""
    ends = {("relative", skill.pickup_index), ("relative", len(skill.relative) - 1),
            ("absolute", len(skill.absolute) - 1)}
    for part in ("relative", "absolute"):
        for i, wp in enumerate(getattr(skill, part)):
            if wp.blend > 0.0 and (wp.gripper is not None or (part, i) in ends):
                raise ValueError(f"{part} waypoint {i}: blend must be 0 at a gripper action or segment end")


def _check_drop_span(skill: Skill) -> None:
    until = skill.release_index
    if until > len(skill.absolute):
        raise ValueError(f"drop_monitor_until {until} beyond the {len(skill.absolute)} absolute waypoints")


def parse_skill(text: str, origin: str = "<text>") -> Skill:
    """Validate one skill from JSON text; errors are :class:`SkillError` naming ``origin``."""
    try:
        return Skill.model_validate_json(text)
    except ValidationError as exc:
        raise SkillError(f"{origin}: invalid skill: {exc}") from None


def build_skill(fields: dict, origin: str = "<skill>") -> Skill:
    """Validate a skill from Python values; errors are :class:`SkillError` naming ``origin``."""
    try:
        return Skill.model_validate(fields)
    except ValidationError as exc:
        raise SkillError(f"{origin}: invalid skill: {exc}") from None


def load_skill(path: str | Path) -> Skill:
    """Read and validate one skill file."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise SkillError(f"{path}: cannot read: {exc}") from None
    return parse_skill(text, str(path))


def load_library(directory: str | Path) -> dict[str, Skill]:
    """Every ``*.json`` skill in ``directory`` by name. Any bad file, or two skills with one name, is
    a :class:`SkillError` naming the file; an empty or missing directory is an error too."""
    directory = Path(directory)
    if not directory.is_dir():
        raise SkillError(f"{directory}: skill library directory not found")
    library: dict[str, Skill] = {}
    for path in sorted(directory.glob("*.json")):
        skill = load_skill(path)
        if skill.name in library:
            raise SkillError(f"{path}: skill name {skill.name!r} already defined by another file")
        library[skill.name] = skill
    if not library:
        raise SkillError(f"{directory}: no skill files (*.json)")
    return library


def skill_to_json(skill: Skill) -> str:
    """Pretty JSON of a skill, the library's file format."""
    return json.dumps(skill.model_dump(mode="json"), indent=2) + "\n"
