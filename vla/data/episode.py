"""One episode on disk: ``frames.npz`` (per-frame arrays), ``images.npz`` (JPEG bytes per camera,
concatenated, with offsets, exactly as the bridge published them), ``meta.json``, ``bus.msgpack`` (the
episode's other bus messages as they were on the wire: mode announcements, servo chunks, paths, stop
tokens, skill status, drop events, refusals, the report), ``privileged.json`` (labels from the
simulation's ground truth, for data curation only: no policy input is ever made from them) and
``truth.npz`` (per-frame ground truth, simulation only: training targets of auxiliary losses, never a
policy input either: ``component_position`` (N, 3) m, the part's base-frame position at each frame's
time). Written to a
temporary directory first and moved into place with ``os.replace``, so a directory named
``episode_NNNNNN`` is always complete.

Frame arrays (N frames):
  t (N,) s | joints (N, 6) rad | tcp (N, 6) UR pose | gripper_width (N,) m | gripper_command (N,) 0..1
  cmd_pose (N, 6) commanded TCP pose (servo reference or path setpoint) | action (N, 7) [base-frame
  commanded motion to the next frame, delta_between(cmd_pose[k], cmd_pose[k+1]),
  gripper command] | phase (N,) int8 (PHASES) | segment (N,) int8 (SEGMENTS: skill path segment) |
  obs_seq (N,) the bridge's observation sequence number | epoch (N,) the control epoch of the state.
"""

from __future__ import annotations

import json
import os
import re
import shutil
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import msgpack
import numpy as np

from .errors import DataError

PHASES = ("approach", "skill", "correction", "resume")
SEGMENTS = ("none", "pick", "lift", "place")
CAMERAS = ("wrist", "side")
FRAME_KEYS = ("t", "joints", "tcp", "gripper_width", "gripper_command", "cmd_pose", "action", "phase", "segment",
              "obs_seq", "epoch")
PRIVILEGED_NOTE = ("privileged: simulation ground truth, for data curation and evaluation only; "
                   "never a policy input")
# meta["kind"] of episodes that are views for the part head, not demonstrations (vla/data/part_views.py)
PART_VIEWS_KIND = "part_views"
_EPISODE_DIR = re.compile(r"^episode_(\d{6})$")


@dataclass
class Episode:
    frames: dict[str, np.ndarray]  # FRAME_KEYS -> (N, ...) arrays
    images: dict[str, list[bytes]]  # camera -> N JPEG images
    meta: dict = field(default_factory=dict)
    # Simulation ground-truth labels for curation (e.g. whether each correction ended holding the part).
    privileged: dict = field(default_factory=dict)
    # (key relative to the cell root, wire payload) of the episode's other bus messages, in arrival order.
    bus: list[tuple[str, bytes]] = field(default_factory=list)
    # Per-frame simulation ground truth ((N, ...) arrays; empty on a real cell): training targets only.
    truth: dict[str, np.ndarray] = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.frames["t"])

    def select(self, index: np.ndarray) -> Episode:
        """The frames at ``index`` (int array), same meta."""
        index = np.asarray(index, dtype=int)
        return Episode({k: v[index] for k, v in self.frames.items()},
                       {c: [imgs[i] for i in index] for c, imgs in self.images.items()}, dict(self.meta),
                       dict(self.privileged), truth={k: v[index] for k, v in self.truth.items()})


def encode_jpeg(rgb: np.ndarray, quality: int) -> bytes:
    ok, buf = cv2.imencode(".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, quality])
    if not ok:
        raise DataError("JPEG encoding failed")
    return buf.tobytes()


def decode_jpeg(data: bytes) -> np.ndarray:
    """RGB (H, W, 3) uint8."""
    bgr = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    if bgr is None:
        raise DataError("JPEG decoding failed")
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


def episode_dir(root: Path, index: int) -> Path:
    return Path(root) / f"episode_{index:06d}"


def list_episodes(root: Path) -> list[tuple[int, Path]]:
    """Complete episodes in ``root``, by index."""
    root = Path(root)
    if not root.is_dir():
        return []
    found = [(int(m.group(1)), p) for p in root.iterdir() if (m := _EPISODE_DIR.match(p.name)) and p.is_dir()]
    return sorted(found)


def write_episode(root: Path, index: int, episode: Episode) -> Path:
    """Atomically write ``episode`` as ``root/episode_NNNNNN``."""
    final = episode_dir(root, index)
    tmp = Path(root) / f".{final.name}.tmp-{os.getpid()}"
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir(parents=True)
    np.savez(tmp / "frames.npz", **episode.frames)
    packed = {}
    for cam, imgs in episode.images.items():
        packed[f"{cam}_offsets"] = np.cumsum([0] + [len(b) for b in imgs], dtype=np.int64)
        packed[f"{cam}_jpeg"] = np.frombuffer(b"".join(imgs), dtype=np.uint8)
    np.savez(tmp / "images.npz", **packed)
    (tmp / "meta.json").write_text(json.dumps(episode.meta, indent=2) + "\n", encoding="utf-8")
    if episode.privileged:
        (tmp / "privileged.json").write_text(json.dumps(
            {"note": PRIVILEGED_NOTE, **episode.privileged}, indent=2) + "\n", encoding="utf-8")
    if episode.truth:
        np.savez(tmp / "truth.npz", **episode.truth)
    if episode.bus:
        (tmp / "bus.msgpack").write_bytes(msgpack.packb([[k, v] for k, v in episode.bus], use_bin_type=True))
    if final.exists():
        shutil.rmtree(final)
    os.replace(tmp, final)
    return final


def read_episode(path: Path, images: bool = True, bus: bool = False) -> Episode:
    path = Path(path)
    try:
        meta = json.loads((path / "meta.json").read_text(encoding="utf-8"))
        privileged_file = path / "privileged.json"
        privileged = json.loads(privileged_file.read_text(encoding="utf-8")) if privileged_file.exists() else {}
        privileged.pop("note", None)
        messages: list[tuple[str, bytes]] = []
        if bus and (path / "bus.msgpack").exists():
            messages = [(k, v) for k, v in msgpack.unpackb((path / "bus.msgpack").read_bytes(), raw=False)]
        with np.load(path / "frames.npz") as f:
            frames = {k: f[k] for k in f.files}
        truth: dict[str, np.ndarray] = {}
        if (path / "truth.npz").exists():
            with np.load(path / "truth.npz") as f:
                truth = {k: f[k] for k in f.files}
    except (OSError, KeyError, ValueError) as exc:
        raise DataError(f"{path}: cannot read episode: {exc}") from None
    return Episode(frames, read_images(path) if images else {}, meta, privileged, messages, truth)


def read_images(path: Path) -> dict[str, list[bytes]]:
    """An episode's JPEG images, camera -> one per frame (without reading the rest of it again)."""
    try:
        imgs: dict[str, list[bytes]] = {}
        with np.load(Path(path) / "images.npz") as f:
            for cam in sorted({k.rsplit("_", 1)[0] for k in f.files}):
                off, flat = f[f"{cam}_offsets"], f[f"{cam}_jpeg"].tobytes()
                imgs[cam] = [flat[a:b] for a, b in zip(off[:-1], off[1:], strict=False)]
    except (OSError, KeyError, ValueError) as exc:
        raise DataError(f"{path}: cannot read episode images: {exc}") from None
    return imgs


def remove_stale_temporaries(root: Path) -> None:
    """Leftovers of an interrupted write (never a complete episode)."""
    for p in Path(root).glob(".episode_*.tmp-*"):
        shutil.rmtree(p, ignore_errors=True)
