"""``selfvla eval``: N episodes on held-out placements drawn from a seed, on one running cell, and the
paper's per-stage counts (approaching, disassembly, final success)."""

from __future__ import annotations

import json

import numpy as np
from tqdm import tqdm

from selfvla.ctl import start_episode, wait_for_report
from selfvla.demo import episode_options, running_cell

STAGES = ("approaching", "disassembly", "final_success")


def trial_seeds(seed: int, trials: int) -> list[int]:
    """Placement seeds of the trials: reproducible from ``seed``, distinct."""
    rng = np.random.default_rng(seed)
    return [int(s) for s in rng.choice(2**31 - 1, size=trials, replace=False)]


def summarize(task: str, mode: str, planner: str, seed: int, rows: list[dict]) -> dict:
    counts = {stage: sum(bool(r[stage]) for r in rows) for stage in STAGES}
    return {"task": task, "mode": mode, "planner": planner, "seed": seed, "trials": len(rows), **counts,
            "episodes": rows}


def run_eval(args) -> int:
    rows = []
    with running_cell(args, args.json) as (session, cell):
        for placement_seed in tqdm(trial_seeds(args.seed, args.trials), desc=f"eval {args.task} {args.mode}",
                                   unit="ep", disable=args.json):
            reply = start_episode(session, cell, args.task, args.mode, placement_seed, episode_options(args))
            if not reply.ok:
                rows.append({"seed": placement_seed, **{s: False for s in STAGES}, "ended_because": reply.message})
                continue
            report = wait_for_report(session, cell, reply.episode_id, args.timeout)
            rows.append({"seed": placement_seed, **{s: getattr(report, s) for s in STAGES},
                         "corrector_attempts": report.corrector_attempts, "ended_because": report.ended_because,
                         "duration_s": round(report.duration_s, 2)})
    result = summarize(args.task, args.mode, args.planner, args.seed, rows)
    result["knock_out"] = bool(args.knock_out)
    if args.json:
        print(json.dumps(result))
    else:
        for r in rows:
            marks = " ".join("x" if r[s] else "." for s in STAGES)
            print(f"  seed {r['seed']:>10}  {marks}  {r['ended_because']}")
        n = result["trials"]
        knocked = ", knocked out in the transport" if args.knock_out else ""
        print(f"{args.task} {args.mode} ({args.planner}{knocked}): " + ", ".join(f"{s} {result[s]}/{n}" for s in STAGES))
    return 0
