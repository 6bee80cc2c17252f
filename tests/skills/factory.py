"""Small, valid skills for tests: a RAM-like skill (descend, close, pull out, lift; then placement)."""

from __future__ import annotations

from services.skills.library import Skill, build_skill

TOOL_DOWN = [3.14159, 0.0, 0.0]


def waypoint(pose, gripper=None, blend=0.0, speed=0.05, accel=0.5) -> dict:
    return {"pose": list(pose), "speed": speed, "accel": accel, "blend": blend, "gripper": gripper}


def skill_fields(**overrides) -> dict:
    fields = {
        "name": "ram_removal",
        "description": "Remove the RAM memory module from its slot and place it in the tray.",
        "task": "ram",
        "relative": [
            waypoint([0, 0, 0.05, 0, 0, 0], blend=0.0001),  # 0 descend (TCP z points down)
            waypoint([0, 0, 0.05, 0, 0, 0], gripper=1.0),  # 1 close: pick-up
            waypoint([0, 0, 0.02, 0, 0, 0], blend=0.002),  # 2 pull out
            waypoint([0, 0, -0.05, 0, 0, 0]),  # 3 lift to transit
        ],
        "absolute": [
            waypoint([0.3, -0.3, 0.3, *TOOL_DOWN], blend=0.002, speed=0.25),  # 0 above the tray
            waypoint([0.3, -0.3, 0.1, *TOOL_DOWN]),  # 1 lower
            waypoint([0.3, -0.3, 0.1, *TOOL_DOWN], gripper=0.0),  # 2 release
            waypoint([0.3, -0.3, 0.3, *TOOL_DOWN]),  # 3 retreat
        ],
        "pickup_index": 1,
        "grasp_threshold_m": 0.0015,
    }
    fields.update(overrides)
    return fields


def make_skill(**overrides) -> Skill:
    return build_skill(skill_fields(**overrides))
