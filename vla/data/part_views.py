"""``selfvla dataset part-views``: frames of a part lying where physics put it, the arm at drawn poses
around it (:mod:`services.robot_bridge.sim.part_views`), written as episodes for the part head only
(``selfvla train --part-views DIR``): the images and robot state an observation carries, the part's
position as ground truth (``truth.npz``), no actions (``meta["kind"] == "part_views"``: the action
losses refuse them). One episode per scene, its frames the poses. Existing episodes are kept, so an
interrupted run goes on where it stopped."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from tqdm import tqdm

from schemas.messages import INSTRUCTIONS

from .episode import (
    PART_VIEWS_KIND,
    PHASES,
    Episode,
    encode_jpeg,
    list_episodes,
    remove_stale_temporaries,
    write_episode,
)


def record_part_views(task: str, scenes: int, out: Path, seed: int = 0, poses: int = 6, progress: bool = True) -> dict:
    from services.robot_bridge.sim import placements
    from services.robot_bridge.sim.cell import SimCell
    from services.robot_bridge.sim.observation import CameraConfig
    from services.robot_bridge.sim.part_views import views

    cameras = CameraConfig()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    remove_stale_temporaries(out)
    done = {i for i, _ in list_episodes(out)}
    cell = SimCell()
    written = frames = empty = 0
    try:
        for i in tqdm(range(scenes), desc=f"part views {task}", unit="scene", disable=not progress):
            if i in done:
                continue
            scene_seed = seed * 1_000_003 + i
            placement = placements.sample("train", scene_seed)
            found = views(cell, task, placement, np.random.default_rng(scene_seed), poses, cameras.names,
                          cameras.width)
            if not found:
                empty += 1
                continue
            write_episode(out, i, _episode(task, found, cameras.jpeg_quality, scene_seed))
            written, frames = written + 1, frames + len(found)
    finally:
        cell.close()
    return {"task": task, "out": str(out), "scenes": scenes, "written": written, "frames": frames,
            "no_rest": empty, "kept": len(done)}


def _episode(task: str, found: list, quality: int, scene_seed: int) -> Episode:
    n = len(found)
    tcp = np.array([v.tcp for v in found])
    frames = {
        "t": np.array([v.t for v in found]), "joints": np.array([v.joints for v in found]), "tcp": tcp,
        "gripper_width": np.array([v.gripper_width for v in found]),
        "gripper_command": np.array([v.gripper_command for v in found]),
        "cmd_pose": np.array([v.commanded_tcp for v in found]),
        "action": np.full((n, 7), np.nan), "phase": np.full(n, PHASES.index("correction"), np.int8),
        "segment": np.zeros(n, np.int8), "obs_seq": np.arange(n), "epoch": np.zeros(n, np.int64),
    }
    images = {cam: [encode_jpeg(v.images[cam], quality) for v in found] for cam in found[0].images}
    meta = {"kind": PART_VIEWS_KIND, "task": task, "instruction": INSTRUCTIONS[task], "scene_seed": scene_seed,
            "note": "no actions: views for the part head only (the part's position in truth.npz)"}
    return Episode(frames, images, meta, truth={"component_position": np.array([v.part_position for v in found])})
