"""How far off a corrector's part head is (``selfvla train --part-weight``) on recordings it did not
train on: correction frames only, by how far the part lies from the TCP horizontally.

Usage: .venv/bin/python scripts/part_head_error.py CHECKPOINT RECORDING_DIR [RECORDING_DIR ...]
(recordings made by ``selfvla record`` with ground truth, i.e. ``truth.npz`` beside each episode).
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import torch

from vla.compact.checkpoint import Checkpoint
from vla.compact.features import state_features, token_batch, view_images
from vla.compact.model import PART_SCALE_M, CompactVLA
from vla.data.episode import PHASES, list_episodes, read_episode

BANDS_M = ((0.0, 0.02), (0.02, 0.1), (0.1, 0.2), (0.2, 1.0))


def errors(checkpoint: Path, recordings: list[Path]) -> np.ndarray:
    """(frames, 2): the part's horizontal distance from the TCP and the 3-D error of the predicted offset (m)."""
    ck = Checkpoint.load(checkpoint)
    cfg, norm = ck.model_config, ck.norm
    if not cfg.part_head:
        raise SystemExit(f"{checkpoint} has no part head (trained without --part-weight)")
    model = CompactVLA(cfg)
    model.load_state_dict(ck.state_dict)
    model.eval()
    rows = []
    for _, path in (e for d in recordings for e in list_episodes(d)):
        ep = read_episode(path)
        f = ep.frames
        idx = np.flatnonzero(f["phase"] == PHASES.index("correction"))
        if not len(idx) or "component_position" not in ep.truth:
            continue
        views = np.stack([view_images({c: ep.images[c][i] for c in ep.images}, cfg.cameras, cfg.crops,
                                      cfg.image_size) for i in idx])
        images = torch.from_numpy(views).permute(0, 1, 4, 2, 3).float() / 255.0
        state = torch.from_numpy((state_features(f["tcp"][idx], f["gripper_width"][idx]) - norm.state_mean)
                                 / norm.state_std)
        text = torch.from_numpy(token_batch([ep.meta["instruction"]] * len(idx), cfg.text_buckets))
        with torch.no_grad():
            predicted = model.part(model.hidden(images, state, text)).numpy() * PART_SCALE_M
        true = ep.truth["component_position"][idx] - f["tcp"][idx, :3]
        rows += [(np.linalg.norm(t[:2]), np.linalg.norm(p - t)) for p, t in zip(predicted, true, strict=True)]
    return np.array(rows).reshape(-1, 2)


def main() -> None:
    if len(sys.argv) < 3:
        raise SystemExit(__doc__)
    r = errors(Path(sys.argv[1]), [Path(d) for d in sys.argv[2:]])
    for lo, hi in BANDS_M:
        band = (r[:, 0] >= lo) & (r[:, 0] < hi)
        if band.any():
            print(f"part {lo * 100:.0f}-{hi * 100:.0f} cm from the TCP: {band.sum()} frames, error p50 "
                  f"{np.median(r[band, 1]) * 1000:.0f} mm, p90 {np.percentile(r[band, 1], 90) * 1000:.0f} mm")


if __name__ == "__main__":
    main()
