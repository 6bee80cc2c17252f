"""Behaviour cloning of the compact VLA on a built dataset (``selfvla dataset build``): L1 on the
normalised action chunk (motion steps only), binary cross-entropy on the per-step stop label; with a
part head (``ModelConfig.part_head``), an auxiliary L1 on where the part is relative to the TCP, on the
frames whose recording has the simulation's ground truth (``truth.npz``), and on part views
(``selfvla dataset part-views``: frames of the part lying anywhere, no actions) drawn beside each batch."""

from __future__ import annotations

import hashlib
import json
import math
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch import nn
from tqdm import tqdm

from schemas.messages import STOP_TOKEN
from services.common.config import Frozen
from vla.data.episode import CAMERAS, PART_VIEWS_KIND, list_episodes, read_episode, read_images
from vla.data.errors import DataError

from .checkpoint import Checkpoint, Normalization
from .features import state_features, token_batch, view_images
from .model import PART_SCALE_M, CompactVLA, ModelConfig, parameter_count

ROLES = ("planner", "corrector", "e2e")


class TrainConfig(Frozen):
    steps: int = 4000
    batch_size: int = 64
    lr: float = 1e-3
    weight_decay: float = 1e-4
    stop_weight: float = 1.0
    # Weight of the (rare: ~3 per episode) stop frames in the stop loss, so the stop fires at the goal.
    stop_pos_weight: float = 3.0
    part_weight: float = 1.0
    part_views_batch: int = 32  # part views beside each batch (with ``part_views`` data)
    validation_share: float = 0.05
    seed: int = 0
    threads: int = 2
    log_every: int = 100


@dataclass
class Samples:
    """Every frame of a dataset as arrays: images (N, views, S, S, 3) uint8, state (N, STATE_DIM),
    chunk actions (N, steps, 7) and stop labels (N, steps), token ids (N, L), episode of each frame;
    the part's base-frame offset from the TCP (N, 3) m, NaN where the recording has no ground truth."""

    images: np.ndarray
    state: np.ndarray
    actions: np.ndarray
    stop: np.ndarray
    text: np.ndarray
    episode: np.ndarray
    fps: float
    tasks: list[str]
    part_offset: np.ndarray

    def __len__(self) -> int:
        return len(self.state)


def chunk_targets(action: np.ndarray, steps: int) -> tuple[np.ndarray, np.ndarray]:
    """(N, 7) per-frame actions -> (N, steps, 7) chunks starting at each frame and (N, steps) stop
    labels. Past the end: no motion, the last gripper value (the stop token stays the stop token)."""
    n = len(action)
    pad = np.repeat(action[-1:], steps, axis=0)
    pad[:, :6] = 0.0
    padded = np.concatenate([action, pad])
    chunks = np.stack([padded[k: k + steps] for k in range(n)])
    return chunks, chunks[:, :, 6] == STOP_TOKEN


def load_samples(data_dirs: list[Path], model: ModelConfig, progress: bool = True) -> Samples:
    found = [(d, p) for d in map(Path, data_dirs) for _, p in list_episodes(d)]
    if not found:
        raise DataError(f"no dataset episodes in {[str(d) for d in data_dirs]}")
    if not {*model.cameras, *(c.camera for c in model.crops)} <= set(CAMERAS):
        raise DataError(f"cameras {model.cameras} (crops {[c.camera for c in model.crops]}) "
                        f"not in the recordings' {CAMERAS}")
    parts: dict[str, list] = {k: [] for k in ("state", "actions", "stop", "instruction", "episode", "part_offset")}
    fps, tasks = set(), set()
    for index, (_, path) in enumerate(found):
        ep = read_episode(path, images=False)
        if ep.meta.get("kind") == PART_VIEWS_KIND:
            raise DataError(f"{path}: part views carry no actions; give them with part_views (--part-views)")
        f = ep.frames
        fps.add(float(ep.meta["fps"]))
        tasks.add(ep.meta.get("task", "?"))
        chunks, stop = chunk_targets(f["action"], model.chunk_steps)
        parts["state"].append(state_features(f["tcp"], f["gripper_width"]))
        parts["actions"].append(chunks.astype(np.float32))
        parts["stop"].append(stop)
        parts["instruction"] += [ep.meta["instruction"]] * len(ep)
        parts["episode"].append(np.full(len(ep), index))
        part = ep.truth.get("component_position")
        parts["part_offset"].append((part - f["tcp"][:, :3]).astype(np.float32) if part is not None
                                    else np.full((len(ep), 3), np.nan, np.float32))
    if len(fps) != 1:
        raise DataError(f"datasets at different rates {sorted(fps)}: train one rate at a time")
    episode = np.concatenate(parts["episode"])
    images = _views([p for _, p in found], [len(e) for e in parts["episode"]], model, progress)
    return Samples(images, np.concatenate(parts["state"]), np.concatenate(parts["actions"]),
                   np.concatenate(parts["stop"]), token_batch(parts["instruction"], model.text_buckets),
                   episode, fps.pop(), sorted(tasks), np.concatenate(parts["part_offset"]))


def _views(paths: list[Path], counts: list[int], model: ModelConfig, progress: bool) -> np.ndarray:
    """Every frame's model views (N, views, S, S, 3) uint8, filled in place: a list of per-episode arrays
    concatenated at the end needs twice the memory (a corrector dataset's 170k frames of three 96x96 views
    are 14 GB)."""
    images = np.empty((sum(counts), len(model.cameras) + len(model.crops), model.image_size, model.image_size, 3),
                      np.uint8)
    at = 0
    for path, n in tqdm(list(zip(paths, counts, strict=True)), desc="load", unit="ep", disable=not progress):
        jpegs = read_images(path)
        for i in range(n):
            images[at + i] = view_images({cam: frames[i] for cam, frames in jpegs.items()}, model.cameras,
                                         model.crops, model.image_size)
        at += n
    return images


@dataclass
class PartViews:
    """Frames for the part head alone: views, state, token ids, the part's offset from the TCP (N, 3) m,
    the scene of each frame."""

    images: np.ndarray
    state: np.ndarray
    text: np.ndarray
    part_offset: np.ndarray
    scene: np.ndarray

    def __len__(self) -> int:
        return len(self.state)


def load_part_views(data_dirs: list[Path], model: ModelConfig, progress: bool = True) -> PartViews:
    found = [p for d in map(Path, data_dirs) for _, p in list_episodes(d)]
    eps = [read_episode(p, images=False) for p in found]
    if not eps or any(e.meta.get("kind") != PART_VIEWS_KIND for e in eps):
        raise DataError(f"{[str(d) for d in data_dirs]}: not part views (selfvla dataset part-views)")
    return PartViews(_views(found, [len(e) for e in eps], model, progress),
                     np.concatenate([state_features(e.frames["tcp"], e.frames["gripper_width"]) for e in eps]),
                     token_batch([e.meta["instruction"] for e in eps for _ in range(len(e))], model.text_buckets),
                     np.concatenate([e.truth["component_position"] - e.frames["tcp"][:, :3] for e in eps]
                                    ).astype(np.float32),
                     np.concatenate([np.full(len(e), i) for i, e in enumerate(eps)]))


def normalization(samples: Samples, index: np.ndarray) -> Normalization:
    state = samples.state[index]
    moving = samples.actions[index][~samples.stop[index]]  # (M, 7) motion steps
    floor = np.array([1e-4] * 6 + [1e-2], dtype=np.float32)
    return Normalization(state.mean(0), np.maximum(state.std(0), 1e-3), moving.mean(0),
                         np.maximum(moving.std(0), floor))


def data_hash(data_dirs: list[Path]) -> str:
    h = hashlib.sha256()
    for d in map(Path, data_dirs):
        for _, path in list_episodes(d):
            for name in ("frames.npz", "meta.json"):
                h.update((path / name).read_bytes())
    return h.hexdigest()


def split_episodes(samples: Samples, share: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    return split_groups(samples.episode, share, seed)


def split_groups(group: np.ndarray, share: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Train and validation frame indices, whole groups (episodes, scenes) held out."""
    groups = np.unique(group)
    n_val = 0 if len(groups) < 2 or share <= 0 else min(max(1, round(share * len(groups))), len(groups) - 1)
    held = np.random.default_rng(seed).choice(groups, size=n_val, replace=False)
    val = np.isin(group, held)
    return np.flatnonzero(~val), np.flatnonzero(val)


class _Batches:
    def __init__(self, samples: Samples, norm: Normalization):
        self.s = samples
        self.state = (samples.state - norm.state_mean) / norm.state_std
        self.actions = (samples.actions - norm.action_mean) / norm.action_std

    def get(self, idx: np.ndarray):
        s = self.s
        images = torch.from_numpy(s.images[idx]).permute(0, 1, 4, 2, 3).float() / 255.0
        return (images, torch.from_numpy(self.state[idx]), torch.from_numpy(s.text[idx]),
                torch.from_numpy(self.actions[idx]), torch.from_numpy(s.stop[idx]),
                torch.from_numpy(s.part_offset[idx] / PART_SCALE_M))


class ViewBatches:
    """Part views as the model's tensors, the state normalised with ``state_mean`` and ``state_std``."""

    def __init__(self, views: PartViews, state_mean: np.ndarray, state_std: np.ndarray):
        self.v = views
        self.state = ((views.state - state_mean) / state_std).astype(np.float32)

    def get(self, idx: np.ndarray):
        images = torch.from_numpy(self.v.images[idx]).permute(0, 1, 4, 2, 3).float() / 255.0
        return (images, torch.from_numpy(self.state[idx]), torch.from_numpy(self.v.text[idx]),
                torch.from_numpy(self.v.part_offset[idx] / PART_SCALE_M))


def views_loss(model: CompactVLA, batch) -> torch.Tensor:
    """L1 of the part head on part views (in units of PART_SCALE_M)."""
    images, state, text, part = batch
    return (model.part(model.hidden(images, state, text)) - part).abs().mean()


@torch.no_grad()
def evaluate_views(model: CompactVLA, batches: ViewBatches, index: np.ndarray) -> float:
    """Mean absolute error per axis (m) of the part head on these part views."""
    model.eval()
    total = 0.0
    for start in range(0, len(index), 256):
        idx = index[start: start + 256]
        total += views_loss(model, batches.get(idx)).item() * len(idx)
    model.train()
    return round(total / len(index) * PART_SCALE_M, 5)


def optimizer(model: CompactVLA, lr: float, weight_decay: float, steps: int):
    """AdamW with a cosine decay of the learning rate to zero over ``steps``."""
    opt = torch.optim.AdamW(model.parameters(), lr=lr, weight_decay=weight_decay)
    return opt, torch.optim.lr_scheduler.LambdaLR(opt, lambda i: 0.5 * (1 + math.cos(math.pi * min(i, steps) / steps)))


def losses(model: CompactVLA, batch, stop_weight: float, stop_pos_weight: float = 1.0,
           part_weight: float = 1.0) -> tuple[torch.Tensor, dict]:
    images, state, text, target, stop, part = batch
    h = model.hidden(images, state, text)
    actions, logits = model.heads(h)
    motion = (~stop).unsqueeze(-1).float()
    l1 = ((actions - target).abs() * motion).sum() / (motion.sum() * actions.shape[-1]).clamp(min=1.0)
    bce = nn.functional.binary_cross_entropy_with_logits(logits, stop.float(),
                                                         pos_weight=torch.tensor(stop_pos_weight))
    accuracy = ((logits > 0) == stop).float().mean().item()
    loss = l1 + stop_weight * bce
    parts = {"l1": l1.item(), "bce": bce.item(), "stop_accuracy": accuracy}
    known = ~torch.isnan(part[:, 0])
    if model.part is not None and bool(known.any()):
        part_l1 = (model.part(h[known]) - part[known]).abs().mean()
        loss = loss + part_weight * part_l1
        parts["part_m"] = part_l1.item() * PART_SCALE_M  # mean absolute error per axis
    return loss, parts


@torch.no_grad()
def evaluate(model: CompactVLA, batches: _Batches, index: np.ndarray, config: TrainConfig) -> dict:
    model.eval()
    tot: dict[str, float] = {}
    n: dict[str, int] = {}
    for start in range(0, len(index), 256):
        idx = index[start: start + 256]
        batch = batches.get(idx)
        _, parts = losses(model, batch, config.stop_weight)
        for k, v in parts.items():
            tot[k] = tot.get(k, 0.0) + v * len(idx)
            n[k] = n.get(k, 0) + len(idx)
    model.train()
    return {k: round(v / n[k], 5) for k, v in tot.items()}


def train(role: str, data_dirs: list[Path], out: Path, hz: float, model_config: ModelConfig = ModelConfig(),
          config: TrainConfig = TrainConfig(), progress: bool = True, command: str = "",
          init: Path | None = None, part_views: list[Path] | None = None) -> dict:
    """``init``: a checkpoint of the same role and rate to go on from (fine-tuning on new data, e.g.
    expert takeovers): its weights, its model config and its normalisation, so what it learned keeps
    its meaning; ``model_config`` is then unused. ``part_views``: directories of part views
    (:mod:`vla.data.part_views`), trained by the part head alone, beside each batch."""
    if role not in ROLES:
        raise DataError(f"role must be one of {ROLES}, not {role!r}")
    start = Checkpoint.load(init) if init is not None else None
    if start is not None:
        if start.role != role or abs(start.hz - hz) > 1e-6:
            raise DataError(f"{init} is a {start.hz:g} Hz {start.role} checkpoint: it cannot start a {hz:g} Hz {role}")
        model_config = start.model_config
    torch.manual_seed(config.seed)
    torch.set_num_threads(config.threads)
    samples = load_samples(data_dirs, model_config, progress)
    if abs(samples.fps - hz) > 1e-6:
        raise DataError(f"the data is at {samples.fps:g} Hz, not the {hz:g} Hz asked for")
    train_idx, val_idx = split_episodes(samples, config.validation_share, config.seed)
    norm = start.norm if start is not None else normalization(samples, train_idx)
    batches = _Batches(samples, norm)
    views = view_batches = None
    if part_views:
        if not model_config.part_head:
            raise DataError("part views train the part head alone: a model with one (--part-weight > 0)")
        views = load_part_views(part_views, model_config, progress)
        view_batches = ViewBatches(views, norm.state_mean, norm.state_std)
        views_train, views_val = split_groups(views.scene, config.validation_share, config.seed)
    model = CompactVLA(model_config)
    if start is not None:
        model.load_state_dict(start.state_dict)
    opt, sched = optimizer(model, config.lr, config.weight_decay, config.steps)
    rng = np.random.default_rng(config.seed)
    log_path = Path(out).with_suffix(".train.jsonl")
    log_path.parent.mkdir(parents=True, exist_ok=True)
    history, t0 = [], time.perf_counter()
    with log_path.open("w") as log, tqdm(range(config.steps), desc=f"train {role} {hz:g} Hz", unit="step",
                                         disable=not progress) as bar:
        for step in bar:
            batch = batches.get(rng.choice(train_idx, config.batch_size))
            loss, parts = losses(model, batch, config.stop_weight, config.stop_pos_weight, config.part_weight)
            if view_batches is not None:
                views_l1 = views_loss(model, view_batches.get(rng.choice(views_train, config.part_views_batch)))
                loss = loss + config.part_weight * views_l1
                parts["views_part_m"] = views_l1.item() * PART_SCALE_M
            opt.zero_grad(set_to_none=True)
            loss.backward()
            nn.utils.clip_grad_norm_(model.parameters(), 1.0)
            opt.step()
            sched.step()
            if (step + 1) % config.log_every == 0 or step + 1 == config.steps:
                row = {"step": step + 1, "loss": round(loss.item(), 5), **{k: round(v, 5) for k, v in parts.items()},
                       "lr": sched.get_last_lr()[0], "elapsed_s": round(time.perf_counter() - t0, 1)}
                if len(val_idx) and ((step + 1) % (config.log_every * 10) == 0 or step + 1 == config.steps):
                    row["val"] = evaluate(model, batches, val_idx, config)
                    if view_batches is not None and len(views_val):
                        row["val"]["views_part_m"] = evaluate_views(model, view_batches, views_val)
                log.write(json.dumps(row) + "\n")
                log.flush()
                history.append(row)
                bar.set_postfix(loss=f"{loss.item():.4f}", bce=f"{parts['bce']:.4f}")
    metrics = history[-1] if history else {}
    meta = {"train_config": config.model_dump(mode="json"), "data": [str(d) for d in data_dirs],
            "data_hash": data_hash(data_dirs), "frames": len(samples), "train_frames": int(len(train_idx)),
            "val_frames": int(len(val_idx)), "tasks": samples.tasks, "parameters": parameter_count(model),
            "metrics": metrics, "train_seconds": round(time.perf_counter() - t0, 1), "command": command,
            **({"part_views": [str(d) for d in part_views], "part_view_frames": len(views)} if views else {}),
            "torch": str(torch.__version__),
            **({"init": {"checkpoint": str(init), "data_hash": start.meta.get("data_hash"),
                         "data": start.meta.get("data")}} if start is not None else {})}
    state = {k: v.detach().clone() for k, v in model.state_dict().items()}
    path = Checkpoint(model_config, norm, state, role, hz, meta).save(out)
    return {"checkpoint": str(path), "size_bytes": path.stat().st_size, "log": str(log_path),
            **{k: meta[k] for k in ("frames", "parameters", "train_seconds", "metrics", "data_hash")}}
