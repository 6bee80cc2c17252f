"""``selfvla skills record``: turn a recorded sequence of poses into a skill file.

Sources: ``sim`` (the scripted operator of the simulated cell: the sequence it performs from the
pre-grasp pose of a training placement) or a JSON recording of a teleoperated run on a real cell:
``{"start_pose": [6], "place_start": i, "points": [{"pose": [6], "speed"?, "accel"?, "blend"?,
"gripper"?}, ...]}``.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from services.skills.recording import SkillInfo, save_skill, skill_from_recording

LIBRARY = Path(__file__).resolve().parents[1] / "services" / "skills" / "library"

# The drop monitor watches the transport, up to the pose above the tray (absolute waypoint 0): a part
# lost in the descent below it lands in the tray, and a regrasped part held lower in the fingers than
# the first grasp touches the tray floor before the release, which the gripper reports like a slip.
TRANSPORT_ONLY = 1

SKILLS = {
    "cpu": SkillInfo(
        name="cpu_extraction", task="cpu",
        description="extract the CPU processor from its LGA socket: unlock and lift the retention lever, "
                    "open the load bracket, pick the CPU out and place it in the CPU tray",
        drop_monitor_until=TRANSPORT_ONLY),
    "ram": SkillInfo(
        name="ram_removal", task="ram",
        description="remove the RAM memory module (DIMM) from its slot: grasp it, pull it out vertically "
                    "along the slot and place it in the RAM tray",
        drop_monitor_until=TRANSPORT_ONLY),
}


def recording_from_sim(task: str, seed: int) -> dict:
    from services.robot_bridge.sim import placements
    from services.robot_bridge.sim.tasks.cpu import CpuTask
    from services.robot_bridge.sim.tasks.ram import RamTask

    sim_task = {"cpu": CpuTask, "ram": RamTask}[task]()
    placement = placements.paper8()[seed % 8]
    reference = sim_task.reference_skill(placement)
    return {"start_pose": sim_task.pregrasp_pose(placement).tolist(), "place_start": reference.place_start,
            "points": [{**p, "pose": np.asarray(p["pose"]).tolist()} for p in reference.as_dicts()]}


def record(task: str, source: str, out: str | None, seed: int = 0) -> Path:
    recording = recording_from_sim(task, seed) if source == "sim" else json.loads(Path(source).read_text())
    skill = skill_from_recording(recording["points"], np.asarray(recording["start_pose"]),
                                 int(recording["place_start"]), SKILLS[task])
    return save_skill(skill, out or LIBRARY / f"{skill.name}.json")
