"""``selfvla bench policy``: a planner checkpoint on held-out placements, as an evaluation that stops
after the approach: the live services on an in-process cell (the checkpoint in the planner service,
fast pacing), each episode ended at the planner's stop token (episode option ``stop_after``). Where it
stopped comes from the supervisor's report (judged against ground truth by the evaluation, never
shown to the policy); the inference time per chunk from the planner service's status."""

from __future__ import annotations

import contextlib

from schemas.messages import EpisodeOptions
from selfvla.bus_client import cell_status
from selfvla.evaluate import run_on_cells, run_trials, trial_seeds
from selfvla.local_cell import local_cell
from services.common.config import load_config
from vla.policy_service import percentiles


def _stats(values) -> dict:
    return percentiles(values) or {}


def probe_cell(checkpoint: str, stop_probability: float = 0.5, execute_steps: int | None = None):
    """The in-process cell of the probe: the learned planner, fast pacing."""
    from vla.checkpoints import resolve_checkpoint
    from vla.compact.checkpoint import Checkpoint

    hz = Checkpoint.load(resolve_checkpoint(checkpoint)).hz
    runtime = {"rate_hz": float(hz), **({"execute_steps": execute_steps} if execute_steps else {})}
    return load_config(None).with_overrides({"services": {
        "robot_bridge": {"pacing": "fast"},
        "planner": {"backend": "torch", "checkpoint": checkpoint, "runtime": runtime,
                    "stop_probability": stop_probability},
        "supervisor": {"planner_backend": "torch"}}})


def approach_probe(checkpoint: str, task: str, trials: int, seed: int, split: str = "test", progress: bool = True,
                   stop_probability: float = 0.5, execute_steps: int | None = None, cells: int = 1) -> dict:
    cell = probe_cell(checkpoint, stop_probability, execute_steps)
    options = EpisodeOptions(split=split, stop_after="approach")
    statuses: list[dict] = []

    def run(session, running_cell, share, on_row):
        rows = run_trials(session, running_cell, task, "selfvla", share, options, 900.0, on_row)
        statuses.append(cell_status(session, running_cell))
        return rows

    @contextlib.contextmanager
    def open_cell(_index: int):
        with local_cell(cell) as running:
            yield running.session, running.cell

    rows, wall = run_on_cells(cells, open_cell, trial_seeds(seed, trials), run, f"approach {task}", not progress)
    stops = [r for r in rows if "stop_error" in r]
    planner = [s["services"]["planner"].get("extra", {}) for s in statuses]
    bridge = [s["services"]["robot_bridge"] for s in statuses]
    return {"checkpoint": checkpoint, "task": task, "split": split, "stop_probability": stop_probability,
            "trials": trials, "stopped": len(stops), "in_region": sum(bool(r["approaching"]) for r in rows),
            "error_mm": _stats([r["stop_error"]["distance_mm"] for r in stops]),
            "horizontal_mm": _stats([r["stop_error"]["horizontal_mm"] for r in stops]),
            "error_deg": _stats([r["stop_error"]["angle_deg"] for r in stops]),
            "inference_ms": [p.get("inference_ms") for p in planner],
            "clamped_steps": sum(p.get("clamped_steps", 0) for p in planner),
            "refused_commands": sum(b.get("rejected") or 0 for b in bridge), "wall_s": round(wall, 1),
            "episodes": rows}
