"""``selfvla demo``: the main job. Bring the simulated cell up under the process manager, run one
SELF-VLA episode, print its report, bring everything down. ``selfvla eval`` runs many episodes on
one cell and counts the paper's stages."""

from __future__ import annotations

import contextlib
import json
from collections.abc import Iterator

from schemas.errors import ConfigError
from schemas.messages import EpisodeOptions
from selfvla.bus_client import tool_session
from selfvla.ctl import print_report, report_json, start_episode, wait_for_report
from selfvla.procman import CellProcesses, ProcessManagerError
from services.common.config import default_config_path, load_config, write_derived_config
from vla.checkpoints import SHIPPED_DIR

# The shipped learned policies per rate (vla/checkpoints; `make checkpoints` rebuilds them).
LEARNED = {hz: {"planner": f"planner_{hz}hz", "corrector": f"corrector_{hz}hz", "e2e": f"e2e_{hz}hz"}
           for hz in (10, 30)}


# In fast pacing the demo's and the evaluation's cells render each observation a policy is asked and,
# between those, one once none went out for six periods (5 Hz, the rollout videos' rate): the policies
# see what they would at 30 Hz. Filming at 10 Hz, an end-to-end episode that runs to its 240 s limit
# took 60 s of wall time, at 5 Hz 50 s (the same episode, the same outcome).
FILM_EVERY = 6


def policy_overrides(backend: str, hz: int, stop_offset_mm: float = 0.0, planner_checkpoint: str | None = None) -> dict:
    runtime = {"rate_hz": float(hz)}
    if backend == "torch" and stop_offset_mm:
        raise ConfigError("--stop-offset-mm moves the scripted planner's stop: use it with --planner scripted")
    if backend == "scripted" and planner_checkpoint:
        raise ConfigError("--planner-checkpoint is a learned planner: use it with --planner torch")
    if backend == "torch":
        names = LEARNED[hz]
        planner = {"backend": "torch", "runtime": runtime, "checkpoint": planner_checkpoint or names["planner"]}
        if (SHIPPED_DIR / f"{names['e2e']}.pt").is_file():
            planner["e2e_checkpoint"] = names["e2e"]
        corrector = {"backend": "torch", "runtime": runtime, "checkpoint": names["corrector"]}
    else:
        planner = {"backend": backend, "runtime": runtime, "scripted": {"stop_offset_mm": stop_offset_mm}}
        corrector = {"backend": backend, "runtime": runtime}
    return {"planner": planner, "corrector": corrector}


def cell_overrides(args) -> dict:
    policies = policy_overrides(args.planner, args.hz, args.stop_offset_mm, getattr(args, "planner_checkpoint", None))
    return {"services": {
        # every observation a policy is asked, and at most a sixth of the 30 Hz stream beside (5 Hz films)
        "robot_bridge": {"pacing": args.pacing, "fast_obs_every": FILM_EVERY},
        **policies,
        "supervisor": {"planner_backend": args.planner, "corrector_backend": args.planner, "sim_split": args.split},
    }}


def _cell_processes(index: int, config: str | None = None) -> CellProcesses:
    """Cell ``index``'s processes: the default run directory for the first, ``cell<index>`` in it for another."""
    run_dir = str(CellProcesses.for_profile("sim").run_dir / f"cell{index}") if index else None
    return CellProcesses.for_profile("sim", config, run_dir=run_dir)


def _refuse_if_up(procs: CellProcesses) -> None:
    if (pid := procs.supervisord_pid()) is not None:
        raise ProcessManagerError(
            f"a cell is already up in {procs.run_dir} (supervisord pid {pid}): wait for the command that "
            "started it, or `selfvla down` it (a cell of `selfvla up` runs episodes with `selfvla-ctl run`)")


def refuse_if_cells_up(indices) -> None:
    """Raise unless cells ``indices`` are down: another command's (`selfvla up`, or a demo or an evaluation
    still running), taken over, would run with that cell's config and be brought down under its owner."""
    for index in indices:
        _refuse_if_up(_cell_processes(index))


@contextlib.contextmanager
def running_cell(args, quiet: bool, index: int = 0) -> Iterator:
    """The simulated cell under supervisord with the policies ``args`` asks for; yields (session, cell).
    ``index`` > 0: another cell beside the first, with its own cell id, endpoint and run directory."""
    base = args.config or default_config_path("sim")
    overrides = cell_overrides(args)
    if index:
        endpoint = load_config(base).zenoh.endpoint
        host, port = endpoint.rsplit(":", 1)
        overrides.update(cell=f"cell{index}", zenoh={"endpoint": f"{host}:{int(port) + index}"})
    procs = _cell_processes(index)
    _refuse_if_up(procs)
    # A cell for this command only starts from a clean supervisor state (an estop latched in an earlier
    # demo stays with that demo), kept apart from a `selfvla up` cell's in the same run directory.
    state = procs.run_dir / "demo-supervisor-state.json"
    state.unlink(missing_ok=True)
    overrides["services"]["supervisor"]["state_file"] = str(state)
    config = write_derived_config(base, overrides, procs.run_dir / "demo-cell.yaml")
    procs = _cell_processes(index, str(config))
    if not quiet:
        print(f"bringing the cell up ({args.planner} policies at {args.hz} Hz, {args.pacing} pacing) ...")
    try:
        procs.up(owned=True)
        cell = load_config(config)
        with tool_session(cell) as session:
            yield session, cell
    finally:
        procs.down()


def knock_out_phase(args) -> str | None:
    """The ``knock_out`` episode option of `demo`'s and `eval`'s ``--knock-out [--knock-out-phase P]``."""
    return args.knock_out_phase if args.knock_out else None


def episode_options(args) -> EpisodeOptions:
    """The supervisor's episode options from `demo`'s and `eval`'s arguments."""
    return EpisodeOptions(split=args.split, knock_out=knock_out_phase(args))


def run_demo(args) -> int:
    with running_cell(args, args.json) as (session, cell):
        reply = start_episode(session, cell, args.task, args.mode, args.seed, episode_options(args))
        if not reply.ok:
            print(json.dumps({"ok": False, "error": reply.message}) if args.json else f"refused: {reply.message}")
            return 1
        report = wait_for_report(session, cell, reply.episode_id, args.timeout)
    print(json.dumps(report_json(report))) if args.json else print_report(report)
    return 0 if report.final_success else 1
