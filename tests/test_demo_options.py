"""`selfvla demo` / `selfvla eval` options: the learned policies by default, and options that only one
backend honours refused with the other instead of silently ignored; `selfvla-ctl run`'s knock-out."""

import pytest

from schemas.errors import ConfigError
from selfvla.cli import build_parser
from selfvla.ctl import build_parser as ctl_parser
from selfvla.ctl import run_options
from selfvla.demo import policy_overrides


def test_the_learned_checkpoints_are_the_default():
    args = build_parser().parse_args(["demo"])
    assert args.planner == "torch"
    policies = policy_overrides(args.planner, args.hz)
    assert policies["planner"]["checkpoint"] == "planner_10hz"
    assert policies["corrector"]["checkpoint"] == "corrector_10hz"


def test_options_of_the_other_backend_are_refused():
    with pytest.raises(ConfigError, match="stop-offset-mm"):
        policy_overrides("torch", 10, stop_offset_mm=10.0)
    with pytest.raises(ConfigError, match="planner-checkpoint"):
        policy_overrides("scripted", 10, planner_checkpoint="planner_paper8_10hz")
    assert policy_overrides("scripted", 10, stop_offset_mm=10.0)["planner"]["scripted"] == {"stop_offset_mm": 10.0}


@pytest.mark.parametrize("command", ["demo", "eval"])
def test_a_carry_failure_is_an_episode_option_of_demo_and_eval(command):
    from selfvla.demo import episode_options

    extra = ["--task", "cpu"] if command == "eval" else []
    plain = episode_options(build_parser().parse_args([command, *extra]))
    knocked = episode_options(build_parser().parse_args([command, *extra, "--knock-out"]))
    descent = episode_options(build_parser().parse_args([command, *extra, "--knock-out", "--knock-out-phase",
                                                         "descent"]))
    fixed = episode_options(build_parser().parse_args([command, *extra, "--knock-out", "--knock-out-phase",
                                                       "placement"]))
    assert plain.knock_out is None and knocked.knock_out == "any"  # drawn, in any phase of the carry
    assert descent.knock_out == "descent" and fixed.knock_out == "placement"
    assert plain.split == knocked.split == "test"  # the held-out placements unless --split says otherwise


def test_ctl_run_draws_the_carry_failure_of_its_phase_as_eval_does():
    parser = ctl_parser()
    assert run_options(parser.parse_args(["run", "--task", "ram"])) == {}
    assert run_options(parser.parse_args(["run", "--task", "ram", "--knock-out"])) == {"knock_out": "any"}
    args = parser.parse_args(["run", "--task", "cpu", "--knock-out", "--knock-out-phase", "descent"])
    assert run_options(args) == {"knock_out": "descent"}


def test_a_command_does_not_take_over_a_cell_another_command_runs(tmp_path, monkeypatch):
    """A second `selfvla eval` beside a running one used its cell (episodes refused: "cannot run in mode
    e2e") and brought it down at its end, losing the first one's report: now it refuses before it
    touches that cell's config or state, and an evaluation before it makes its directory."""
    import os

    from selfvla.demo import running_cell
    from selfvla.procman import ProcessManagerError

    monkeypatch.setenv("SELFVLA_RUN_DIR", str(tmp_path))
    (tmp_path / "supervisord.pid").write_text(str(os.getpid()))  # a live supervisord, as its pid file says
    state = tmp_path / "demo-supervisor-state.json"
    state.write_text("{}")
    args = build_parser().parse_args(["eval", "--task", "cpu", "--out", str(tmp_path / "eval")])
    with pytest.raises(ProcessManagerError, match="already up"), running_cell(args, quiet=True):
        pass
    assert state.exists() and not (tmp_path / "demo-cell.yaml").exists()
    with pytest.raises(ProcessManagerError, match="already up"):
        args.fn(args)
    assert not (tmp_path / "eval").exists()  # refused before the evaluation's directory is made
