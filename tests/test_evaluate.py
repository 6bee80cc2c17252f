"""The evaluation's statistics and its directory, without a cell."""

import json
import signal

import pytest

from selfvla.evaluate import EvalDir, EvalInfo, eval_info, trial_row, trial_seeds, wilson_interval


@pytest.mark.parametrize("k, n, expected", [
    (17, 20, (0.6396, 0.9476)),  # the paper's SELF-VLA CPU
    (0, 20, (0.0, 0.1611)),
    (20, 20, (0.8389, 1.0)),
    (0, 0, (0.0, 1.0)),
])
def test_wilson_intervals(k, n, expected):
    assert wilson_interval(k, n) == pytest.approx(expected, abs=1e-4)


def row(index, success, category=None, release=None):
    return {"index": index, "seed": 100 + index, "approaching": True, "disassembly": success,
            "final_success": success, "category": category, "time_to_release_s": release, "wall_s": 10.0}


def test_eval_info_is_lerobot_shaped_with_the_stages_and_categories():
    rows = [row(0, True, release=12.0), row(1, False, "no_stop"), row(2, True, release=18.0)]
    info = eval_info(rows, 30.0, ["videos/001_no_stop.mp4"])
    data = json.loads(info.model_dump_json())
    assert set(data) == {"per_episode", "aggregated", "video_paths"}
    assert data["aggregated"]["pc_success"] == pytest.approx(66.67)
    assert data["aggregated"]["stages"]["approaching"]["successes"] == 3
    assert data["aggregated"]["mean_success_time_s"] == 15.0  # the successes only
    assert data["aggregated"]["categories"] == {"no_stop": 1}
    assert [e["success"] for e in data["per_episode"]] == [True, False, True]
    assert EvalInfo.model_validate(data) == info


def test_a_missing_report_is_its_own_row_and_runs_again_on_resume(tmp_path):
    out = EvalDir(tmp_path / "eval")
    config = {"task": "ram", "trials": 3}
    out.start(config, resume=False)
    lost = {"index": 1, **trial_row(7, None, "report lost: no answer")}
    assert lost["category"] == "report_lost" and not lost["final_success"]
    refused = {"index": 2, **trial_row(8, None, "cannot run in mode estop")}
    assert refused["category"] == "run_refused"
    for r in ({**row(0, True), "seed": 6}, lost, refused):
        out.write_episode(r)
    assert list(out.finished()) == [0]  # the lost and the refused ones are run again
    with pytest.raises(SystemExit, match="--resume"):
        EvalDir(tmp_path / "eval").start(config, resume=False)
    with pytest.raises(SystemExit, match="trials"):
        EvalDir(tmp_path / "eval").start({**config, "trials": 4}, resume=True)
    EvalDir(tmp_path / "eval").start(config, resume=True)


def test_trial_seeds_are_reproducible_and_distinct():
    assert trial_seeds(3, 20) == trial_seeds(3, 20) and len(set(trial_seeds(3, 20))) == 20


_INTERRUPTED_CELLS = """
import contextlib, sys, threading, time
import zenoh
from selfvla import cli
from selfvla.evaluate import run_on_cells
from services.common.session import in_process_config
signal_handler = cli._exit_on_sigterm
printing = threading.Lock()

def say(line):
    with printing:  # print from two threads can put two lines on one
        print(line, flush=True)

@contextlib.contextmanager
def open_cell(index):
    session = zenoh.open(in_process_config())
    try:
        yield session, index
    finally:
        session.close()
        say(f"cell {index} closed")

def run_job(session, index, job):
    say(f"cell {index} runs job {job}")
    while True:  # a report that never comes, asked for as wait_for_report does
        list(session.get("nobody/answers", timeout=0.3))
        time.sleep(0.05)

import signal
signal.signal(signal.SIGTERM, signal_handler)
run_on_cells(2, open_cell, [0, 1, 2], run_job)
"""


def test_sigterm_during_an_evaluation_unwinds_every_cell_and_exits_cleanly():
    """The cells' threads are interrupted with the main thread and close their cells and sessions; a
    process ending with threads still inside Zenoh calls aborted ("FATAL: exception not rethrown", 134)."""
    import subprocess
    import sys

    child = subprocess.Popen([sys.executable, "-c", _INTERRUPTED_CELLS], stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, text=True)
    try:
        started = [child.stdout.readline() for _ in range(2)]
        child.send_signal(signal.SIGTERM)
        out, err = child.communicate(timeout=60)
    finally:
        child.kill()
        child.wait()
    assert sorted(line.split()[1:2] for line in started) == [["0"], ["1"]], (started, err)
    assert child.returncode == 128 + signal.SIGTERM, (out, err)
    assert "cell 0 closed" in out and "cell 1 closed" in out, (out, err)
