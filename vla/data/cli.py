"""What ``selfvla record`` and ``selfvla dataset build|export`` call."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from tqdm import tqdm

from .episode import list_episodes, remove_stale_temporaries, write_episode
from .errors import DataError

_RUN_FILE = "recording.json"


def episode_seed(seed: int, index: int) -> int:
    return int(np.random.SeedSequence([seed, index]).generate_state(1)[0] % (2**31 - 1))


def fails(index: int, share: float) -> bool:
    """Exactly ``share`` of every run of episodes gets an induced grasp failure, spread evenly."""
    return int((index + 1) * share) > int(index * share)


def failure_kind_of(kind: str, index: int, share: float) -> str:
    """Episode ``index``'s failure kind: "mixed" takes pickup and transport in turn over the failing
    episodes (counted as ``fails`` spreads them, so a share of 0.5 still mixes)."""
    if kind == "mixed":
        return ("pickup", "transport")[int(index * share) % 2]
    return kind


def record(task: str, episodes: int, out: str | Path, placements: str = "paper8", failure_share: float = 0.2,
           seed: int = 0, config=None, cell_config: str | None = None, progress: bool = True) -> dict:
    """Record episodes 0..episodes-1 into ``out``, skipping those already there (resume)."""
    from services.robot_bridge.sim import placements as pl

    from .recorder import EpisodeRecorder, EpisodeSpec, RecordConfig

    if placements not in ("paper8", "random"):
        raise DataError(f"placements must be paper8 or random, not {placements!r}")
    if not 0.0 <= failure_share <= 1.0:
        raise DataError(f"failure share {failure_share} outside [0, 1]")
    config = config or RecordConfig()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    run = {"task": task, "placements": placements, "failure_share": failure_share, "seed": seed,
           "fps": config.fps, "image_size": [config.image_height, config.image_width],
           "noise_m": config.noise_m, "stop_after": config.stop_after}
    # settings that change the demonstrations: a resume with other values is refused (absent when off,
    # so recordings made before they existed still resume)
    demonstration = ("noise_rad", "fine_angular_speed", "kick_m", "kick_rad", "kick_probability")
    run.update({k: getattr(config, k) for k in demonstration if getattr(config, k)})
    if config.failure_kind != "pickup":
        run["failure_kind"] = config.failure_kind
    if config.takeover_checkpoint is not None:
        run["takeover"] = {"checkpoint": config.takeover_checkpoint, "after_s": list(config.takeover_after_s)}
    run_file = out / _RUN_FILE
    if run_file.exists():
        before = json.loads(run_file.read_text())
        if before != run:
            raise DataError(f"{out} holds a recording with other settings {before}; use another --out")
    run_file.write_text(json.dumps(run, indent=2) + "\n")
    remove_stale_temporaries(out)
    done = {i for i, _ in list_episodes(out)}
    todo = [i for i in range(episodes) if i not in done]
    split = "paper8" if placements == "paper8" else "train"  # never the held-out test split
    recorder = EpisodeRecorder(config, cell_config)
    results = []
    try:
        for i in tqdm(todo, desc=f"record {task}", unit="ep", disable=not progress):
            s = episode_seed(seed, i)
            placement = pl.sample("paper8", i) if split == "paper8" else pl.sample("train", s)
            ep = recorder.record(EpisodeSpec(task, placement, split, s, fails(i, failure_share),
                                             failure_kind_of(config.failure_kind, i, failure_share)))
            ep.meta["episode_index"] = i
            write_episode(out, i, ep)
            results.append(ep.meta)
    finally:
        recorder.close()
    return {"out": str(out), "recorded": len(results), "skipped": len(done & set(range(episodes))),
            "success": sum(m["success"] for m in results), "corrections": sum(m["corrections"] for m in results),
            "frames": sum(m["frames"] for m in results)}


def build(raw: list[str], out: str, hz: list[int] | None = None, kinds: list[str] | None = None) -> dict:
    from .build import KINDS, build_datasets

    built = build_datasets([Path(r) for r in raw], Path(out), tuple(hz or (30, 10)), tuple(kinds or KINDS))
    return {b.name: {"episodes": b.episodes, "frames": b.frames, "path": str(b.path)} for b in built}


def export(data: str, fmt: str, out: str) -> dict:
    from .lerobot import export as do_export

    return do_export(Path(data), fmt, Path(out))
