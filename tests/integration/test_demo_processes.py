"""`selfvla demo` across real processes under supervisord: one SELF-VLA episode, its JSON report, and
nothing left running afterwards."""

import json
import os
import subprocess
import sys

import pytest

from .test_supervisord import cell_config_file


@pytest.mark.parametrize("task,seed,split", [("ram", 7, "test"), ("cpu", 3, "paper8")])
def test_demo_reports_final_success_and_leaves_nothing_running(tmp_path, task, seed, split):
    config = cell_config_file(tmp_path)
    env = dict(os.environ, SELFVLA_RUN_DIR=str(tmp_path / "run"))
    result = subprocess.run(
        [sys.executable, "-m", "selfvla.cli", "demo", "--task", task, "--seed", str(seed), "--split", split,
         "--planner", "scripted", "--json", "--config", str(config)],
        env=env, capture_output=True, text=True, timeout=900)
    assert result.returncode == 0, result.stdout + result.stderr
    report = json.loads(result.stdout.strip().splitlines()[-1])
    assert {"task", "mode", "planner", "corrector", "seed", "approaching", "disassembly", "final_success",
            "duration_s", "timeline"} <= set(report)
    assert report["task"] == task and report["planner"] == "scripted" and report["seed"] == seed
    assert report["approaching"] and report["disassembly"] and report["final_success"], report
    assert not (tmp_path / "run" / "supervisord.pid").exists()
    leftovers = subprocess.run(["pgrep", "-f", str(tmp_path)], capture_output=True, text=True).stdout.split()
    assert leftovers == [], f"processes left running: {leftovers}"
