"""How far off a corrector's part head is (``selfvla train --part-weight``) on recordings it did not
train on: correction frames only, by how far the part lies from the TCP horizontally.

Usage: .venv/bin/python scripts/part_head_error.py CHECKPOINT RECORDING_DIR [RECORDING_DIR ...]
(recordings made by ``selfvla record`` with ground truth, i.e. ``truth.npz`` beside each episode).

Or, what the compact model's views can locate at all, without the actions competing for its trunk: a
fresh trunk and part head trained on part views alone (``selfvla dataset part-views``), the corrector's
views (96x96, the wrist crop), then measured the same way (nothing is saved):
.venv/bin/python scripts/part_head_error.py --views-only VIEW_DIR [VIEW_DIR ...] --on RECORDING_DIR [...]
    [--steps 3000]
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from vla.compact.checkpoint import Checkpoint
from vla.compact.features import state_features, token_batch, view_images
from vla.compact.model import PART_SCALE_M, CompactVLA, CropConfig, ModelConfig
from vla.compact.train import (
    PartViews,
    ViewBatches,
    evaluate_views,
    load_part_views,
    optimizer,
    split_groups,
    views_loss,
)
from vla.data.episode import PHASES, list_episodes, read_episode

BANDS_M = ((0.0, 0.02), (0.02, 0.1), (0.1, 0.2), (0.2, 1.0))


def errors(checkpoint: Path, recordings: list[Path]) -> np.ndarray:
    """(frames, 2): the part's horizontal distance from the TCP and the 3-D error of the predicted offset (m)."""
    ck = Checkpoint.load(checkpoint)
    if not ck.model_config.part_head:
        raise SystemExit(f"{checkpoint} has no part head (trained without --part-weight)")
    model = CompactVLA(ck.model_config)
    model.load_state_dict(ck.state_dict)
    return model_errors(model, ck.norm.state_mean, ck.norm.state_std, recordings)


def model_errors(model: CompactVLA, state_mean: np.ndarray, state_std: np.ndarray,
                 recordings: list[Path]) -> np.ndarray:
    cfg = model.config
    model.eval()
    rows = []
    for _, path in (e for d in recordings for e in list_episodes(d)):
        ep = read_episode(path)
        f = ep.frames
        idx = np.flatnonzero(f["phase"] == PHASES.index("correction"))
        if not len(idx) or "component_position" not in ep.truth:
            continue
        true = (ep.truth["component_position"][idx] - f["tcp"][idx, :3]).astype(np.float32)
        frames = PartViews(np.stack([view_images({c: ep.images[c][i] for c in ep.images}, cfg.cameras, cfg.crops,
                                                 cfg.image_size) for i in idx]),
                           state_features(f["tcp"][idx], f["gripper_width"][idx]),
                           token_batch([ep.meta["instruction"]] * len(idx), cfg.text_buckets), true,
                           np.zeros(len(idx), int))
        images, state, text, _ = ViewBatches(frames, state_mean, state_std).get(np.arange(len(idx)))
        with torch.no_grad():
            predicted = model.part(model.hidden(images, state, text)).numpy() * PART_SCALE_M
        rows += [(np.linalg.norm(t[:2]), np.linalg.norm(p - t)) for p, t in zip(predicted, true, strict=True)]
    return np.array(rows).reshape(-1, 2)


def views_only(view_dirs: list[Path], recordings: list[Path], steps: int) -> np.ndarray:
    """A fresh corrector-sized trunk and part head trained on part views alone; their errors on ``recordings``."""
    cfg = ModelConfig(image_size=96, crops=(CropConfig(camera="wrist", center_x=0.5, center_y=0.64, size=0.42),),
                      part_head=True)
    views = load_part_views(view_dirs, cfg)
    train_idx, val_idx = split_groups(views.scene, 0.05, 0)
    mean, std = views.state[train_idx].mean(0), np.maximum(views.state[train_idx].std(0), 1e-3)
    batches = ViewBatches(views, mean, std)
    torch.manual_seed(0)
    torch.set_num_threads(2)
    model = CompactVLA(cfg)
    opt, sched = optimizer(model, lr=1e-3, weight_decay=1e-4, steps=steps)
    rng = np.random.default_rng(0)
    for _ in tqdm(range(steps), desc="part views only", unit="step"):
        loss = views_loss(model, batches.get(rng.choice(train_idx, 64)))
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        sched.step()
    error = evaluate_views(model, batches, val_idx)
    print(f"views' validation ({len(val_idx)} frames): {error * 1000:.0f} mm per axis")
    return model_errors(model, mean, std, recordings)


def main() -> None:
    if len(sys.argv) < 3:
        raise SystemExit(__doc__)
    if sys.argv[1] == "--views-only":
        args = sys.argv[2:]
        steps = int(args[args.index("--steps") + 1]) if "--steps" in args else 3000
        args = args[: args.index("--steps")] if "--steps" in args else args
        at = args.index("--on")
        r = views_only([Path(d) for d in args[:at]], [Path(d) for d in args[at + 1:]], steps)
    else:
        r = errors(Path(sys.argv[1]), [Path(d) for d in sys.argv[2:]])
    for lo, hi in BANDS_M:
        band = (r[:, 0] >= lo) & (r[:, 0] < hi)
        if band.any():
            print(f"part {lo * 100:.0f}-{hi * 100:.0f} cm from the TCP: {band.sum()} frames, error p50 "
                  f"{np.median(r[band, 1]) * 1000:.0f} mm, p90 {np.percentile(r[band, 1], 90) * 1000:.0f} mm")


if __name__ == "__main__":
    main()
