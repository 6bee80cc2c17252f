"""A LeRobot v3.0 export read back by LeRobot's own reader (PyPI ``lerobot-dataset``, imported as
``ledataset``). Runs in ``.cache/lerobot-dataset-venv`` (torch, torchvision and LeRobot's reader; it
cannot share the project's environment), never imports the project, and prints one JSON object.

    python vla/data/lerobot_reader.py ROOT

What it reads: ``LeRobotDatasetMetadata`` (info, tasks, episodes, stats) and ``LeRobotDataset`` (its
frames' columns through its own Hugging Face dataset, and one item with its video frames when LeRobot's
decoder can run here: ``torchcodec`` needs FFmpeg's shared libraries and the ``pyav`` path
``torchvision.io.VideoReader``, which torchvision 0.25 removed; ``item_error`` says why when it cannot).
The videos are then decoded with PyAV, the library LeRobot's own encoder and ``pyav`` path use.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path


def read(root: Path) -> dict:
    import av
    import numpy as np
    from ledataset.datasets.lerobot_dataset import LeRobotDataset, LeRobotDatasetMetadata

    repo_id = f"local/{root.name}"
    meta = LeRobotDatasetMetadata(repo_id, root=root)
    dataset = LeRobotDataset(repo_id, root=root, video_backend="pyav")
    frames = dataset.hf_dataset.with_format(None)
    out = {
        "codebase_version": meta.info["codebase_version"], "fps": meta.fps,
        "total_episodes": meta.total_episodes, "total_frames": meta.total_frames,
        "num_frames": dataset.num_frames, "num_episodes": dataset.num_episodes,
        "tasks": {str(i): t for t, i in zip(meta.tasks.index, meta.tasks["task_index"], strict=True)},
        "video_keys": list(meta.video_keys), "camera_keys": list(meta.camera_keys),
        "stats": {k: {m: np.asarray(v).shape for m, v in s.items()} for k, s in meta.stats.items()},
        "action_sum": float(np.sum(np.asarray(frames["action"], dtype=float))),
        "state_sum": float(np.sum(np.asarray(frames["observation.state"], dtype=float))),
        "episode_index": sorted({int(e) for e in frames["episode_index"]}),
        "task_index": sorted({int(t) for t in frames["task_index"]}),
    }
    try:
        item = dataset[0]
        out["item"] = {k: list(v.shape) for k, v in item.items() if hasattr(v, "shape")}
        out["item_task"] = item["task"]
    except Exception as exc:  # noqa: BLE001 - reported, not hidden: the decoder this machine lacks
        out["item_error"] = f"{type(exc).__name__}: {exc}"[:300]
    videos = {}
    for key in meta.video_keys:
        for path in sorted((root / "videos" / key).rglob("*.mp4")):
            with av.open(str(path)) as container:
                decoded = [f.to_ndarray(format="rgb24") for f in container.decode(video=0)]
            videos.setdefault(key, []).append({"frames": len(decoded), "shape": list(decoded[0].shape),
                                               "mean": float(np.mean(decoded))})
    out["videos"] = videos
    return out


if __name__ == "__main__":
    print(json.dumps(read(Path(sys.argv[1]).resolve()), default=list))
