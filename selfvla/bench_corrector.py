"""``selfvla bench corrector``: the corrector on knock-outs, faster to iterate than ``selfvla eval
--knock-out``: the live services on in-process cells (no supervisord), fast pacing, a failure of the
carry drawn from each trial's seed as the evaluation draws it (episode option ``knock_out``: its phase,
or ``placement`` for the fixed push out of the fingers in the transport), the skill resumed after the
corrector's stop token. A drawn push or slip may knock nothing out: such a trial is not a drop. The
planner is the scripted (privileged) one by default, so the probe measures the corrector alone;
``--planner torch`` puts the learned planner in front of it.

Per trial: whether the drop was seen (a corrector phase), whether the part was recovered (the episode's
final success after a correction), whether the corrector regrasped it (recovered, and the resumed
skill placed it: not a part that came to rest in the tray by itself while the corrector ran out of
time), the time from the drop to the corrector's stop token (its phase in
the timeline), its attempts; over all trials, the corrector's inference time per chunk from its
service's status."""

from __future__ import annotations

from schemas.messages import EpisodeOptions, EpisodeReport, Mode
from selfvla.bench_policy import probe_episodes
from selfvla.evaluate import trial_row, trial_seeds
from services.common.config import CellConfig, load_config
from services.common.service import percentiles


def probe_cell(corrector: str, checkpoint: str, planner: str, planner_checkpoint: str, hz: int) -> CellConfig:
    runtime = {"rate_hz": float(hz)}

    def section(backend: str, ckpt: str) -> dict:
        return {"backend": backend, "runtime": runtime, **({"checkpoint": ckpt} if backend == "torch" else {})}

    return load_config(None).with_overrides({"services": {
        "robot_bridge": {"pacing": "fast"},
        "planner": section(planner, planner_checkpoint), "corrector": section(corrector, checkpoint),
        "supervisor": {"planner_backend": planner, "corrector_backend": corrector}}})


def correction_row(seed: int, report: EpisodeReport | None, refusal: str = "", status: dict | None = None) -> dict:
    """One knock-out trial: the evaluation's row, plus what the corrector did (``status``: the cell's,
    after the episode: whether the corrector gave up, and why)."""
    row = trial_row(seed, report, refusal)
    corrector = ((status or {}).get("services", {}).get("corrector") or {}).get("extra") or {}
    same = report is not None and corrector.get("episode") == report.episode_id
    row["gave_up"] = (corrector.get("episode_gave_up") or "") if same else ""
    phases = [] if report is None else [e for e in report.timeline if e.mode is Mode.CORRECTOR]
    row["dropped"] = bool(phases)
    row["recovered"] = bool(phases) and bool(row["final_success"])
    row["regrasped"] = row["recovered"] and report is not None and report.timeline[-1].mode is Mode.DONE
    # from the first drop to the last corrector stop token (resumed skills in between included)
    row["recover_s"] = round(phases[-1].t_end - phases[0].t_start, 2) if phases else None
    return row


def corrector_probe(task: str, trials: int, seed: int, corrector: str = "torch", checkpoint: str | None = None,
                    planner: str = "scripted", planner_checkpoint: str | None = None, hz: int = 10,
                    split: str = "test", cells: int = 1, progress: bool = True, knock_out: str = "any") -> dict:
    checkpoint = checkpoint or f"corrector_{hz}hz"
    cell = probe_cell(corrector, checkpoint, planner, planner_checkpoint or f"planner_{hz}hz", hz)
    options = EpisodeOptions(split=split, knock_out=knock_out)
    rows, statuses, wall = probe_episodes(cell, task, options, trial_seeds(seed, trials), cells, correction_row,
                                          f"corrector {task}", progress, row_status=True)
    dropped = [r for r in rows if r["dropped"]]
    recovered = [r for r in dropped if r["recovered"]]
    regrasped = [r for r in recovered if r["regrasped"]]
    gave_up = [r for r in dropped if _given_up(r)]
    extra = [s["services"]["corrector"].get("extra", {}) for s in statuses]
    return {"task": task, "corrector": corrector, "checkpoint": checkpoint if corrector == "torch" else None,
            "planner": planner, "split": split, "knock_out": knock_out, "trials": trials, "dropped": len(dropped),
            "recovered": len(recovered), "recovery_rate": round(len(recovered) / len(dropped), 3) if dropped else None,
            "regrasped": len(regrasped), "gave_up": len(gave_up),
            "recovery_rate_not_given_up": _rate(len(recovered), len(dropped) - len(gave_up)),
            "by_failure": by_failure(rows),
            "time_to_recover_s": percentiles([r["recover_s"] for r in recovered]) or {},
            "corrector_attempts": percentiles([r["corrector_attempts"] for r in dropped]) or {},
            "categories": sorted({r["category"] for r in rows if r["category"]}),
            "inference_ms": [e.get("inference_ms") for e in extra],
            "workspace_clipped_steps": sum(e.get("workspace_clipped_steps", 0) for e in extra),
            "wall_s": round(wall, 1), "episodes": rows}


def by_failure(rows: list[dict]) -> dict[str, dict[str, int]]:
    """Trials, drops and recoveries by the drawn failure's phase and kind (e.g. ``lift slip``)."""
    out: dict[str, dict[str, int]] = {}
    for r in rows:
        f = r.get("carry_failure")
        name = f"{f['phase']} {f['kind']}" if f else "fixed"
        n = out.setdefault(name, {"trials": 0, "dropped": 0, "recovered": 0, "regrasped": 0, "gave_up": 0})
        n["trials"] += 1
        n["dropped"] += int(r["dropped"])
        n["recovered"] += int(r["recovered"])
        n["regrasped"] += int(r["regrasped"])
        n["gave_up"] += int(_given_up(r))
    return dict(sorted(out.items()))


def _given_up(row: dict) -> bool:
    """A drop the corrector gave up on and that was not recovered (a part may come to rest in the tray
    anyway)."""
    return bool(row["dropped"] and row["gave_up"] and not row["recovered"])


def _rate(k: int, n: int) -> float | None:
    return round(k / n, 3) if n > 0 else None
