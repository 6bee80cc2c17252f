"""A LeRobot v3.0 export read back by LeRobot's own reader (PyPI ``lerobot-dataset``, imported as
``ledataset``). Runs in ``.cache/lerobot-dataset-venv`` (torch, torchvision, torchcodec and LeRobot's
reader; it cannot share the project's environment), never imports the project, and prints one JSON
object.

    python vla/data/lerobot_reader.py ROOT
    python vla/data/lerobot_reader.py --link-ffmpeg DIR   # once, by ``make lerobot-venv``

What it reads: ``LeRobotDatasetMetadata`` (info, tasks, episodes, stats) and ``LeRobotDataset`` (its
frames' columns through its own Hugging Face dataset, and items with their video frames decoded by
LeRobot's default decoder, ``torchcodec``; ``item_error`` says why when it cannot run: it needs FFmpeg's
shared libraries, which ``make lerobot-venv`` links from PyAV's wheel, on ``LD_LIBRARY_PATH``). The videos
are also decoded whole with PyAV, the library LeRobot's own encoder uses, to compare frame by frame.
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
    dataset = LeRobotDataset(repo_id, root=root)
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
    videos, whole = {}, {}
    for key in meta.video_keys:
        for path in sorted((root / "videos" / key).rglob("*.mp4")):
            with av.open(str(path)) as container:
                decoded = [f.to_ndarray(format="rgb24") for f in container.decode(video=0)]
            whole.setdefault(key, []).extend(decoded)
            videos.setdefault(key, []).append({"frames": len(decoded), "shape": list(decoded[0].shape),
                                               "mean": float(np.mean(decoded))})
    out["videos"] = videos
    out["video_backend"] = dataset.video_backend
    try:
        picks = sorted({0, len(dataset) // 2, len(dataset) - 1})
        items = [dataset[i] for i in picks]
    except Exception as exc:  # noqa: BLE001 - reported, not hidden: the decoder this machine lacks
        out["item_error"] = f"{type(exc).__name__}: {exc}"[:300]
        return out
    out["item"] = {k: list(v.shape) for k, v in items[0].items() if hasattr(v, "shape")}
    out["item_task"] = items[0]["task"]
    # each item's frame against the same frame decoded by PyAV: LeRobot's frames are float CHW in [0, 1]
    out["item_max_abs_diff"] = {
        key: max(float(np.abs(item[key].numpy().transpose(1, 2, 0) * 255.0 - whole[key][int(item["index"])]).max())
                 for item in items)
        for key in meta.video_keys}
    out["item_index"] = [int(item["index"]) for item in items]
    return out


def link_ffmpeg(into: Path) -> list[str]:
    """Link FFmpeg's libraries from PyAV's wheel (``av.libs``, renamed there by auditwheel) under the names
    torchcodec's loader asks for (``libavcodec.so.61``, ...): this machine has no system FFmpeg."""
    import av

    libs = Path(av.__file__).resolve().parent.parent / "av.libs"
    into.mkdir(parents=True, exist_ok=True)
    linked = []
    for lib in ("avutil", "avcodec", "avformat", "avdevice", "avfilter", "swscale", "swresample"):
        (found,) = libs.glob(f"lib{lib}-*.so.*")  # e.g. libavcodec-7ee0753d.so.61.19.101
        name = into / f"lib{lib}.so.{found.name.split('.so.')[1].split('.')[0]}"
        name.unlink(missing_ok=True)
        name.symlink_to(found)
        linked.append(name.name)
    return linked


if __name__ == "__main__":
    if sys.argv[1] == "--link-ffmpeg":
        print(" ".join(link_ffmpeg(Path(sys.argv[2]))))
    else:
        print(json.dumps(read(Path(sys.argv[1]).resolve()), default=list))
