"""Record a tiny demonstration, build the datasets, export both LeRobot formats and check them with
the independent reader lerobot-doctor (installed into .cache/lerobot-doctor-venv on first use) and with
LeRobot's own reader (where ``make lerobot-venv`` installed it), and the RLDS export with TFDS."""

import json
import os
import subprocess
import venv
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from selfvla.record import RecordConfig, record
from services.robot_bridge.service import BridgeConfig
from tests.tiny import tiny_cell
from vla.data.build import STOP_FRAMES
from vla.data.cli import build, export
from vla.data.episode import PHASES, list_episodes, read_episode

ROOT = Path(__file__).resolve().parents[2]
DOCTOR_VENV = ROOT / ".cache" / "lerobot-doctor-venv"
# Tiny settings: small images, the episode cut after 7 s of robot time (approach + start of the skill).
# The limits override: the skill library's 2 m/s^2 waypoints exceed the bridge's default 1.5 m/s^2.
TINY = RecordConfig(limits={"max_linear_accel": 2.0})
TINY_CELL = tiny_cell(episode_time_limit_s=7.0)


def doctor() -> Path | None:
    exe = DOCTOR_VENV / "bin" / "lerobot-doctor"
    if not exe.exists():
        try:
            venv.create(DOCTOR_VENV, with_pip=True)
            subprocess.run([str(DOCTOR_VENV / "bin" / "pip"), "install", "-q", "lerobot-doctor"], check=True,
                           timeout=600, capture_output=True)
        except (subprocess.SubprocessError, OSError):
            return None
    return exe if exe.exists() else None


@pytest.fixture(scope="module")
def pipeline(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("data")
    summary = record("cpu", 1, tmp / "raw", config=TINY, cell_config=TINY_CELL, progress=False)
    built = build([str(tmp / "raw")], str(tmp / "ds"))
    return tmp, summary, built


def test_recording_is_resumable_and_labelled(pipeline):
    tmp, summary, _ = pipeline
    assert summary["recorded"] == 1
    again = record("cpu", 1, tmp / "raw", config=TINY, cell_config=TINY_CELL, progress=False)
    assert again["recorded"] == 0 and again["skipped"] == 1
    ((_, path),) = list_episodes(tmp / "raw")
    ep = read_episode(path)
    assert ep.meta["fps"] == 30.0 and ep.meta["frames"] == len(ep) > 100
    assert ep.frames["phase"][0] == PHASES.index("approach")
    assert set(np.unique(ep.frames["phase"])) >= {PHASES.index("approach"), PHASES.index("skill")}
    # 30 Hz on the bridge's control grid (4 ms: 32 or 36 ms), 1/30 s on average
    period = TINY_CELL.section("robot_bridge", BridgeConfig).core.dt
    dt = np.diff(ep.frames["t"])
    assert np.all(np.abs(dt - 1 / 30.0) <= period + 1e-9) and abs(dt.mean() - 1 / 30.0) < 1e-3
    assert len(ep.images["wrist"]) == len(ep.images["side"]) == len(ep)
    assert np.all((ep.frames["action"][:, 6] >= 0) & (ep.frames["action"][:, 6] <= 1))


def test_built_datasets(pipeline):
    tmp, summary, built = pipeline
    raw = read_episode(list_episodes(tmp / "raw")[0][1], images=False)
    approach = raw.meta["phase_counts"]["approach"]
    assert built["planner_30hz"]["frames"] == approach + STOP_FRAMES
    assert built["planner_10hz"]["frames"] == -(-approach // 3) + STOP_FRAMES
    # cut short by its time limit, the episode is no demonstration of the whole task
    assert not raw.meta["report"]["final_success"] and built["e2e_30hz"]["episodes"] == 0
    stats = json.loads((tmp / "ds" / "planner_30hz" / "stats.json").read_text())
    assert stats["action_gripper_excludes_stop"] and stats["action"]["max"][6] <= 1.0


@pytest.mark.parametrize("fmt", ["lerobot-v2.1", "lerobot-v3.0"])
def test_export_passes_lerobot_doctor(pipeline, fmt):
    tmp, _, built = pipeline
    out = tmp / fmt
    summary = export(str(tmp / "ds" / "planner_30hz"), fmt, str(out))
    info = json.loads((out / "meta" / "info.json").read_text())
    assert info["fps"] == 30 and info["total_frames"] == built["planner_30hz"]["frames"]
    features = {"observation.images.wrist", "observation.images.side", "observation.state", "action"}
    assert features <= set(info["features"])
    data = pq.read_table(sorted((out / "data").rglob("*.parquet"))[0])
    raw = read_episode(list_episodes(tmp / "raw")[0][1], images=False)
    approach = raw.frames["phase"][: raw.meta["phase_counts"]["approach"]]
    assert np.array_equal(np.asarray(data.column("phase_index")), np.concatenate([approach, approach[-STOP_FRAMES:]]))
    if fmt == "lerobot-v3.0":
        # the tasks as LeRobot reads them: pandas restores the task sentence as the frame's index
        tasks = pq.read_table(out / "meta" / "tasks.parquet")
        assert tasks.schema.pandas_metadata["index_columns"] == ["task"]
        assert tasks.column("task").to_pylist() == [raw.meta["instruction"]]
        assert tasks.column("task_index").to_pylist() == [0]
        # and the cameras' statistics, which LeRobot's training normalisation needs, per channel (3, 1, 1)
        stats = json.loads((out / "meta" / "stats.json").read_text())
        for camera in ("observation.images.wrist", "observation.images.side"):
            assert np.asarray(stats[camera]["mean"]).shape == (3, 1, 1)
            assert 0.0 < np.asarray(stats[camera]["std"]).min() and np.asarray(stats[camera]["max"]).max() <= 1.0
    exe = doctor()
    if exe is None:
        pytest.skip("lerobot-doctor could not be installed (no package index reachable)")
    run = subprocess.run([str(exe), "check", str(out), "--json"], capture_output=True, text=True, timeout=120)
    report = json.loads(run.stdout)
    assert report["total_frames"] == summary["frames"] and report["fps"] == 30
    failed = [c["name"] for c in report["checks"] if c["severity"] == "FAIL"]
    assert not failed, failed
    assert next(c for c in report["checks"] if c["name"].startswith("Metadata"))["severity"] == "PASS"
    assert next(c for c in report["checks"] if c["name"].startswith("Video"))["severity"] == "PASS"


LEROBOT_VENV = ROOT / ".cache" / "lerobot-dataset-venv"
LEROBOT_PYTHON = LEROBOT_VENV / "bin" / "python"


def test_export_reads_back_with_lerobots_own_reader(pipeline):
    """LeRobot's ``LeRobotDataset`` (PyPI lerobot-dataset) on our v3.0 export, its videos decoded by its
    own decoder. Its venv needs a torch and torchvision pair, 6 GB here (the x86_64 torchvision wheels need
    torch's CUDA build): made by ``make lerobot-venv``, not on every test run."""
    if not LEROBOT_PYTHON.exists():
        pytest.skip("LeRobot's reader is not installed: `make lerobot-venv` (6 GB) to run this test")
    if not (LEROBOT_VENV / "ffmpeg").is_dir():
        pytest.skip("LeRobot's venv predates its video decoder: `make lerobot-venv` again to add it")
    tmp, _, built = pipeline
    out = tmp / "lerobot-reader-v3.0"
    export(str(tmp / "ds" / "planner_30hz"), "lerobot-v3.0", str(out))
    # torchcodec finds FFmpeg's shared libraries where `make lerobot-venv` linked them from PyAV's wheel
    env = {**os.environ, "LD_LIBRARY_PATH": str(LEROBOT_VENV / "ffmpeg")}
    run = subprocess.run([str(LEROBOT_PYTHON), str(ROOT / "vla" / "data" / "lerobot_reader.py"), str(out)],
                         capture_output=True, text=True, timeout=300, env=env)
    assert run.returncode == 0, run.stderr[-2000:]
    got = json.loads(run.stdout.strip().splitlines()[-1])
    frames = built["planner_30hz"]["frames"]
    assert got["codebase_version"] == "v3.0" and got["fps"] == 30
    assert got["total_frames"] == got["num_frames"] == frames and got["total_episodes"] == got["num_episodes"] == 1
    raw = read_episode(list_episodes(tmp / "raw")[0][1], images=False)
    assert got["tasks"] == {"0": raw.meta["instruction"]} and got["task_index"] == [0]
    cameras = ["observation.images.wrist", "observation.images.side"]
    assert sorted(got["video_keys"]) == sorted(cameras)
    for camera in cameras:  # the statistics LeRobot's normalisation reads, per channel
        assert got["stats"][camera]["mean"] == [3, 1, 1] and got["stats"][camera]["std"] == [3, 1, 1]
        (video,) = got["videos"][camera]
        assert video["frames"] == frames and video["shape"][2] == 3 and 5.0 < video["mean"] < 250.0
    data = pq.read_table(sorted((out / "data").rglob("*.parquet"))[0])
    assert got["action_sum"] == pytest.approx(float(np.sum(np.asarray(data.column("action").to_pylist()))), rel=1e-6)
    assert got["state_sum"] == pytest.approx(
        float(np.sum(np.asarray(data.column("observation.state").to_pylist()))), rel=1e-6)
    # LeRobot's own decoder (torchcodec) on the first, middle and last frame: both cameras, the task, and
    # the same pixels as PyAV's decode of the whole video (the frame LeRobot's timestamps picked)
    assert "item_error" not in got, got["item_error"]
    assert got["video_backend"] == "torchcodec" and got["item_task"] == raw.meta["instruction"]
    assert got["item_index"] == sorted({0, frames // 2, frames - 1})
    for camera in cameras:
        assert got["item"][camera] == [3, *got["videos"][camera][0]["shape"][:2]]
        assert got["item_max_abs_diff"][camera] < 0.5, got["item_max_abs_diff"]  # the same 8-bit pixels


def test_export_rlds_reads_back_with_tensorflow_datasets(pipeline):
    from vla.data.build import state_vector
    from vla.data.episode import decode_jpeg
    from vla.data.errors import DataError
    from vla.data.rlds import read_rlds, rlds_python

    tmp, _, built = pipeline
    data = tmp / "ds" / "planner_10hz"
    try:
        rlds_python()
    except (DataError, subprocess.SubprocessError, OSError) as exc:
        pytest.skip(f"tensorflow-datasets could not be installed (no package index reachable): {exc}")
    summary = export(str(data), "rlds", str(tmp / "rlds"))
    expected = built["planner_10hz"]
    assert (summary["episodes"], summary["frames"]) == (expected["episodes"], expected["frames"])
    back = read_rlds(Path(summary["dataset_dir"]))
    assert back["name"] == "selfvla_planner_10hz" and back["version"] == "1.0.0"
    found = list_episodes(data)
    assert len(back["episodes"]) == len(found)
    for got, (_, path) in zip(back["episodes"], found, strict=True):
        ep = read_episode(path)
        side = np.stack([decode_jpeg(j) for j in ep.images["side"]])
        assert got["steps"] == len(ep) and got["instruction"] == ep.meta["instruction"]
        assert got["image"] == got["wrist_image"] == [list(side.shape[1:]), "uint8"]
        assert got["is_first"] == [True, False] and got["is_last"] == [False, True]
        assert got["action_sum"] == pytest.approx(float(ep.frames["action"].astype(np.float32).sum(dtype=np.float64)),
                                                  rel=1e-5, abs=1e-4)
        assert got["state_sum"] == pytest.approx(float(state_vector(ep).sum(dtype=np.float64)), rel=1e-5, abs=1e-4)
        assert abs(got["image_mean"] - float(side.mean())) < 2.0  # re-encoded as JPEG by TFDS: a little loss
