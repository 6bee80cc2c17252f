"""Export a built dataset to RLDS (the TFDS layout OpenVLA and OpenVLA-OFT fine-tune on).

TensorFlow is not in the project's environment, so the export stages every episode as plain arrays
(decoded images, state, action) in a temporary directory and hands them to ``rlds_builder.py`` running
in ``.venv-rlds`` (``tensorflow-cpu`` and ``tensorflow-datasets``, made on first use), which writes the
dataset with TFDS's own builder. ``observation/image`` is the side camera, ``observation/wrist_image``
the wrist camera, ``observation/state`` the TCP pose and the measured gripper width (7), ``action`` the
dataset's action (base-frame TCP delta and gripper command, 0 open .. 1 closed; a stop frame carries
255 there, the paper's stop token).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from services.common.config import repo_root

from .build import state_vector
from .episode import decode_jpeg, list_episodes, read_episode
from .errors import DataError

RLDS_PACKAGES = ("tensorflow-cpu>=2.16,<2.23", "tensorflow-datasets>=4.9,<5")
BUILDER = Path(__file__).with_name("rlds_builder.py")
_TIMEOUT_S = 3600


def rlds_python() -> Path:
    """The python of .venv-rlds (TensorFlow and TFDS), created on first use."""
    venv = repo_root() / ".venv-rlds"
    python = venv / "bin" / "python"
    if not python.exists():
        subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True)
        done = subprocess.run([str(python), "-m", "pip", "install", "-q", *RLDS_PACKAGES], capture_output=True,
                              text=True, timeout=1800)
        if done.returncode != 0:
            python.unlink(missing_ok=True)  # a half-made venv is made again next time
            raise DataError(f"could not install {' '.join(RLDS_PACKAGES)} into {venv}: {done.stderr[-500:]}")
    return python


def run_builder(*args: str) -> dict:
    done = subprocess.run([str(rlds_python()), str(BUILDER), *args], capture_output=True, text=True,
                          timeout=_TIMEOUT_S, env={**os.environ, "TF_CPP_MIN_LOG_LEVEL": "2"})
    if done.returncode != 0:
        raise DataError(f"rlds_builder.py {args[0]} failed: {done.stderr.strip()[-1000:]}")
    return json.loads(done.stdout.strip().splitlines()[-1])


def dataset_name(data_dir: Path) -> str:
    """TFDS names are snake case: ``selfvla_<the built dataset's directory name>``."""
    name = "".join(c if c.isalnum() else "_" for c in data_dir.resolve().name.lower())
    return f"selfvla_{name}"


def export_rlds(data_dir: Path, out: Path) -> dict:
    found = list_episodes(data_dir)
    if not found:
        raise DataError(f"{data_dir}: no episodes")
    name = dataset_name(data_dir)
    with tempfile.TemporaryDirectory(prefix="rlds-stage-") as tmp:
        staged = Path(tmp)
        episodes, height, width, fps = [], 0, 0, 0.0
        for k, (_, path) in enumerate(found):
            ep = read_episode(path)
            side = np.stack([decode_jpeg(j) for j in ep.images["side"]])
            wrist = np.stack([decode_jpeg(j) for j in ep.images["wrist"]])
            height, width, fps = side.shape[1], side.shape[2], float(ep.meta["fps"])
            file = f"episode_{k:06d}.npz"
            np.savez(staged / file, image=side, wrist_image=wrist, state=state_vector(ep),
                     action=ep.frames["action"].astype(np.float32))
            report = ep.meta.get("report") or {}
            episodes.append({"file": file, "source": str(path), "instruction": ep.meta["instruction"],
                             "success": bool(report.get("final_success", False)), "steps": len(ep)})
        meta = {"episodes": episodes, "height": height, "width": width, "fps": fps,
                "description": f"SELF-VLA simulated disassembly demonstrations ({data_dir.name}, {fps:g} Hz)"}
        (staged / "episodes.json").write_text(json.dumps(meta), encoding="utf-8")
        written = run_builder("write", str(staged), str(Path(out).resolve()), name)
    return {"episodes": len(episodes), "frames": sum(e["steps"] for e in episodes), "name": name,
            "dataset_dir": written["dataset_dir"], "tasks": sorted({e["instruction"] for e in episodes})}


def read_rlds(dataset_dir: Path) -> dict:
    """The dataset as ``tensorflow_datasets`` reads it (see ``rlds_builder.read``)."""
    return run_builder("read", str(Path(dataset_dir).resolve()))
