"""``selfvla skills record``: turn a recorded sequence of poses into a skill file.

Sources: ``ur`` (freedrive on a real UR5e, :func:`record_freedrive`), ``sim`` (the scripted operator of
the simulated cell: the sequence it performs from the pre-grasp pose of a training placement) or a JSON
recording of a run on a real cell:
``{"start_pose": [6], "place_start": i, "points": [{"pose": [6], "speed"?, "accel"?, "blend"?,
"gripper"?}, ...]}``.
"""

from __future__ import annotations

import dataclasses
import json
import sys
import time
from collections.abc import Callable, Iterable
from pathlib import Path

import numpy as np

from services.skills.freedrive import FreedriveError, FreedriveSession, gripper_position
from services.skills.recording import SkillInfo, save_skill, skill_from_recording

LIBRARY = Path(__file__).resolve().parents[1] / "services" / "skills" / "library"

SKILLS = {
    "cpu": SkillInfo(
        name="cpu_extraction", task="cpu",
        description="extract the CPU processor from its LGA socket: unlock and lift the retention lever, "
                    "open the load bracket, pick the CPU out and place it in the CPU tray"),
    "ram": SkillInfo(
        name="ram_removal", task="ram",
        description="remove the RAM memory module (DIMM) from its slot: grasp it, pull it out vertically "
                    "along the slot and place it in the RAM tray"),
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
    if source == "sim":
        recording = recording_from_sim(task, seed)
        origin = (f"converted from the simulated {task} task's scripted reference sequence (paper8 placement "
                  f"{seed % 8}), not recorded on an arm")
    else:
        recording = json.loads(Path(source).read_text())
        origin = recording.get("source") or f"recording file {Path(source).name}"
    return _save(task, recording, origin, out)


def _save(task: str, recording: dict, origin: str, out: str | None) -> Path:
    info = dataclasses.replace(SKILLS[task], source=origin)
    skill = skill_from_recording(recording["points"], np.asarray(recording["start_pose"]),
                                 int(recording["place_start"]), info)
    return save_skill(skill, out or LIBRARY / f"{skill.name}.json")


def record_freedrive(task: str, config: str | None, robot_ip: str | None, out: str | None,
                     lines: Iterable[str] = sys.stdin, say: Callable[[str], None] = print) -> Path:
    """Record a skill on a real UR5e: teach mode on, the operator guides the arm and keys in the
    commands of :mod:`services.skills.freedrive`; the skill file is written at ``q``. The cell must be
    down (`selfvla down`): this takes the controller's control interface."""
    from services.common.config import default_config_path, load_config
    from services.robot_bridge.ur.arm import UrConfig, connect, connect_gripper

    cell = load_config(config or default_config_path("ur"))
    section = dict(cell.services.get("robot_bridge", {}).get("ur") or {})
    if robot_ip:
        section["robot_ip"] = robot_ip
    ur = UrConfig.model_validate(section)
    receive, control = connect(ur)
    gripper = None
    session = FreedriveSession()
    try:
        control.setTcp(list(ur.tcp_offset))
        control.setPayload(ur.payload_kg, list(ur.payload_cog))
        gripper = connect_gripper(ur)
        control.teachMode()
        say(f"teach mode on: guide the arm by hand. Commands: {FREEDRIVE_HELP}")
        for line in lines:
            if not line.strip():
                continue
            pose = np.asarray(receive.getActualTCPPose(), dtype=float)
            try:
                said = session.command(line, pose)
            except FreedriveError as exc:
                say(f"! {exc}")
                continue
            if line.split()[0].lower() in ("c", "o", "g"):
                gripper.set_command(gripper_position(line))
            say(said)
            if session.finished:
                break
    finally:
        control.endTeachMode()
        control.stopScript()
        control.disconnect()
        receive.disconnect()
        if gripper is not None:
            gripper.close()
    if not session.finished:
        raise FreedriveError("input ended before 'q': nothing written")
    stamp = time.strftime("%Y-%m-%d %H:%M", time.localtime())
    return _save(task, session.recording(), f"freedrive recording on the UR5e at {ur.robot_ip}, {stamp}", out)


FREEDRIVE_HELP = ("t trigger pose | w waypoint | c close here | o open here | g M gripper to M | p placement follows | "
                  "b/v/a M blend/speed/accel | u undo | q write the skill")
