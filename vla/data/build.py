"""The paper's datasets from raw recordings (docs/architecture.md, "Datasets"), as pure functions over episodes.

- planner: each approach segment + the stop action;
- corrector: each correction segment that ended holding the component, and each skill pick-and-lift
  that extracted it (the skill's pick and lift path segments), + the stop action;
- e2e: full episodes that ended with the part placed (the report's final success), + the stop action:
  the baseline's own end condition, as the stop token is the planner's and the corrector's.
Each at the recording rate (30 Hz) and downsampled (10 Hz). The stop action: three consecutive frames
repeating the segment's last observation, with zero delta motion and gripper STOP_TOKEN. Downsampling
keeps every ``factor``-th frame and re-accumulates its action (commanded motion) over the skipped frames.
"""

from __future__ import annotations

import json
import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from geometry import pose as P
from schemas.messages import STOP_TOKEN

from .episode import PHASES, SEGMENTS, Episode, list_episodes, read_episode, remove_stale_temporaries, write_episode
from .errors import DataError

STOP_FRAMES = 3
KINDS = ("planner", "corrector", "e2e")
STATE_KEYS = ("tcp", "gripper_width")  # observation.state = [x, y, z, rx, ry, rz, gripper_width]


def runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """Maximal runs [start, end) where the boolean mask (N,) is true."""
    m = np.concatenate([[False], np.asarray(mask, dtype=bool), [False]])
    edges = np.flatnonzero(m[1:] != m[:-1])
    return [(int(a), int(b)) for a, b in zip(edges[::2], edges[1::2], strict=True)]


def phase_segments(episode: Episode, phase: str) -> list[tuple[int, int]]:
    return runs(episode.frames["phase"] == PHASES.index(phase))


def pick_and_lift_segments(episode: Episode) -> list[tuple[int, int]]:
    """The skill phase's pick and lift path segments that extracted the component: the skill went on to
    its placement. A pick-and-lift whose grasp check failed ends with empty closed fingers, and as a
    corrector example (+ the stop action) it would teach stopping with nothing in the gripper."""
    f = episode.frames
    skill = f["phase"] == PHASES.index("skill")
    picking = np.isin(f["segment"], [SEGMENTS.index("pick"), SEGMENTS.index("lift")])
    placing = skill & (f["segment"] == SEGMENTS.index("place"))
    kept = []
    for a, b in runs(skill & picking):
        rest = skill[b:]
        end = b + (int(np.argmin(rest)) if not rest.all() else len(rest))  # the skill phase's end
        if placing[b:end].any():
            kept.append((a, b))
    return kept


def correction_segments(episode: Episode) -> list[tuple[int, int]]:
    """The correction segments that ended holding the component (the recorder notes it at each
    corrector stop token from the cell's ground truth, in ``Episode.privileged``: a data-curation label no policy
    sees)."""
    found = phase_segments(episode, "correction")
    held = episode.privileged.get("correction_held")
    if held is None:  # no ground truth (a real cell): every correction is kept
        return found
    return [s for s, ok in zip(found, held, strict=False) if ok]


def with_stop(episode: Episode, n: int = STOP_FRAMES) -> Episode:
    """Append ``n`` stop frames: the last frame's observation, zero delta, gripper STOP_TOKEN."""
    if len(episode) == 0:
        raise DataError("cannot append stop frames to an empty segment")
    last = len(episode) - 1
    out = episode.select(np.concatenate([np.arange(len(episode)), np.full(n, last)]))
    period = 1.0 / float(episode.meta.get("fps", 30.0))
    out.frames["t"][-n:] = episode.frames["t"][last] + period * np.arange(1, n + 1)
    out.frames["action"][-n:] = 0.0
    out.frames["action"][-n:, 6] = STOP_TOKEN
    out.frames["is_stop"] = out.frames["action"][:, 6] == STOP_TOKEN
    return out


# Trailing frames already this close to where the segment ends (m, rad) are stop frames too: the
# operator stops within ~1 mm, a camera cannot tell 1 mm from 2, and "final precision is set by the
# stop label's threshold" (docs/architecture.md, "Datasets").
STOP_RADIUS = (0.0015, 0.026)


def label_trailing_stop(episode: Episode, radius: tuple[float, float] = STOP_RADIUS) -> Episode:
    """Mark the trailing frames whose TCP is within ``radius`` of the last one as stop frames (zero
    motion, gripper STOP_TOKEN); the frame before them keeps its motion toward the stop pose."""
    f = episode.frames
    last = f["tcp"][-1]
    k = len(episode)
    while k > 1:  # frame 0 keeps its motion
        d = P.delta_between(f["tcp"][k - 1], last)
        if np.linalg.norm(d[:3]) > radius[0] or np.linalg.norm(d[3:]) > radius[1]:
            break
        k -= 1
    out = episode.select(np.arange(len(episode)))
    out.frames["action"][k:, :6] = 0.0
    out.frames["action"][k:, 6] = STOP_TOKEN
    return out


def downsample(episode: Episode, factor: int) -> Episode:
    """Keep frames 0, factor, 2 factor, ...; the action of kept frame k becomes the commanded motion over
    its window, ``delta_between(cmd_k, cmd_end)`` with end = min(k + factor, N - 1) (the composition of
    the window's per-frame increments), with the gripper command of the window's last frame."""
    if factor < 1:
        raise DataError(f"downsampling factor {factor} < 1")
    f = episode.frames
    n = len(episode)
    keep = np.arange(0, n, factor)
    out = episode.select(keep)
    action = np.zeros((len(keep), 7))
    for i, k in enumerate(keep):
        action[i, :6] = P.delta_between(f["cmd_pose"][k], f["cmd_pose"][min(k + factor, n - 1)])
        action[i, 6] = f["action"][min(k + factor, n) - 1, 6]
    out.frames["action"] = action
    out.meta["fps"] = float(episode.meta.get("fps", 30.0)) / factor
    return out


def state_vector(episode: Episode) -> np.ndarray:
    """(N, 7) float32: TCP pose and measured gripper width."""
    f = episode.frames
    return np.column_stack([f["tcp"], f["gripper_width"]]).astype(np.float32)


def _moments(x: np.ndarray) -> dict:
    if len(x) == 0:
        return {"mean": [], "std": [], "min": [], "max": [], "count": 0}
    return {"mean": x.mean(0).tolist(), "std": x.std(0).tolist(), "min": x.min(0).tolist(),
            "max": x.max(0).tolist(), "count": int(len(x))}


def statistics(episodes: list[Episode]) -> dict:
    """Per-dimension mean/std/min/max of observation.state and action. The gripper dimension of the
    action is computed over non-stop frames only (``action_gripper_excludes_stop``)."""
    states = np.concatenate([state_vector(e) for e in episodes]) if episodes else np.zeros((0, 7))
    actions = np.concatenate([e.frames["action"] for e in episodes]) if episodes else np.zeros((0, 7))
    stats = {"observation.state": _moments(states), "action": _moments(actions)}
    moving = actions[actions[:, 6] != STOP_TOKEN]
    if len(moving):
        g = _moments(moving[:, 6:7])
        for key in ("mean", "std", "min", "max"):
            stats["action"][key][6] = g[key][0]
    stats["action_gripper_excludes_stop"] = True
    stats["stop_token"] = STOP_TOKEN
    stats["stop_frames"] = int(np.sum(actions[:, 6] == STOP_TOKEN))
    return stats


def in_test_region(meta: dict) -> bool:
    from services.robot_bridge.sim.placements import Placement, split_of

    p = meta.get("placement")
    return p is not None and split_of(Placement(x=p["x"], y=p["y"], yaw_deg=p["yaw_deg"])) == "test"


def dataset_episodes(kind: str, raw: Episode) -> list[Episode]:
    """The dataset episodes of one raw episode (before downsampling; stop frames added here)."""
    if kind == "planner":
        parts = [(s, "approach") for s in phase_segments(raw, "approach")]
    elif kind == "corrector":
        parts = [(s, "correction") for s in correction_segments(raw)]
        parts += [(s, "pick_and_lift") for s in pick_and_lift_segments(raw)]
    elif kind == "e2e":  # whole successful episodes only: not those a recording cut short (--stop-after)
        report = raw.meta.get("report", {})  # nor those an expert took over (a learned policy's frames left out)
        cut = raw.meta.get("ended_because", "").startswith("stopped after")
        done = report.get("final_success", False) and not cut and "takeover" not in raw.meta
        return [raw.select(np.arange(len(raw)))] if done else []
    else:
        raise DataError(f"unknown dataset kind {kind!r}; have {KINDS}")
    out = []
    for (a, b), source in parts:
        seg = raw.select(np.arange(a, b))
        seg.meta["segment_source"] = source
        seg.meta["segment_frames"] = [a, b]
        out.append(seg)
    return out


@dataclass(frozen=True)
class BuiltDataset:
    name: str
    path: Path
    episodes: int
    frames: int


def build_datasets(raw_dirs: list[Path], out: Path, rates: tuple[int, ...] = (30, 10),
                   kinds: tuple[str, ...] = KINDS) -> list[BuiltDataset]:
    """Write ``out/<kind>_<hz>hz/`` (episodes + info.json + stats.json) for every kind and rate."""
    raws = [(d, i, p) for d in map(Path, raw_dirs) for i, p in list_episodes(d)]
    if not raws:
        raise DataError(f"no recorded episodes in {[str(d) for d in raw_dirs]}")
    built = []
    for kind in kinds:
        for hz in rates:
            built.append(_build_one(kind, hz, raws, Path(out) / f"{kind}_{hz}hz"))
    return built


def _build_one(kind: str, hz: int, raws, dest: Path) -> BuiltDataset:
    dest.mkdir(parents=True, exist_ok=True)
    remove_stale_temporaries(dest)
    for _, old in list_episodes(dest):


        shutil.rmtree(old)
    index, written, frames, held_out = 0, [], 0, 0
    for _raw_dir, raw_index, path in raws:
        raw = read_episode(path)
        if in_test_region(raw.meta):
            held_out += 1  # recorded before the split moved, or by hand: never train on test placements
            continue
        fps = float(raw.meta["fps"])
        factor = int(round(fps / hz))
        if factor < 1 or abs(fps / factor - hz) > 1e-6:
            raise DataError(f"{path}: {fps} Hz recording cannot be downsampled to {hz} Hz")
        for ep in dataset_episodes(kind, raw):
            ep = downsample(ep, factor) if factor > 1 else ep
            if kind == "planner":
                ep = label_trailing_stop(ep)
            ep = with_stop(ep)
            ep.meta.update({"dataset": kind, "source": str(path), "source_index": raw_index, "fps": float(hz)})
            write_episode(dest, index, ep)
            written.append(Episode(ep.frames, {}, ep.meta))
            frames += len(ep)
            index += 1
    info = {"kind": kind, "fps": hz, "episodes": index, "frames": frames, "skipped_test_placements": held_out,
            "stop_frames": STOP_FRAMES,
            "state": ["x", "y", "z", "rx", "ry", "rz", "gripper_width"],
            "action": ["dx", "dy", "dz", "drx", "dry", "drz", "gripper"]}
    (dest / "info.json").write_text(json.dumps(info, indent=2) + "\n", encoding="utf-8")
    (dest / "stats.json").write_text(json.dumps(statistics(written), indent=2) + "\n", encoding="utf-8")
    return BuiltDataset(dest.name, dest, index, frames)
