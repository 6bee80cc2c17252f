"""``selfvla record``: demonstrations from the live services.

A cell is brought up in this process (every service on one in-process Zenoh session, the scripted
operator as the planner's and the corrector's backend, fast pacing), or ``--attach`` joins a running
cell as a client. Each episode is started with the control request any operator would send, and
written by a :class:`~vla.data.recorder.BusRecorder` from what the services published. Episodes are
written atomically (``episode_NNNNNN``) and a rerun resumes where the last one stopped. An episode that
cannot be recorded (refused, or its report or last observation never comes) is aborted on the cell,
counted as lost and left for the rerun; three lost in a row stop the recording. ``--cells N`` records on
N independent cells, one process each.
"""

from __future__ import annotations

import contextlib
import functools
import json
import logging
import multiprocessing as mp
import multiprocessing.connection
import os
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Literal

import numpy as np
from tqdm import tqdm

from schemas.messages import ControlReply, ControlRequest, EpisodeOptions, OperatorVariation
from selfvla.bus_client import CellUnreachable, query, tool_session
from selfvla.ctl import start_episode
from services.common.config import CellConfig, Frozen, load_config
from services.common.lifetime import die_with_parent
from services.common.logs import log_event
from vla.data.episode import PHASES, list_episodes, remove_stale_temporaries, write_episode
from vla.data.errors import DataError
from vla.data.recorder import BusRecorder, assemble_episode, episode_report

_RUN_FILE = "recording.json"
MAX_LOST_IN_A_ROW = 3  # episodes that could not be recorded, one after the other: the cell is stuck
MAX_CELL_DEATHS = 3  # cell processes of one recording that died (replaced until then)
_log = logging.getLogger("record")
FailureKind = Literal["pickup", "transport", "carry", "mixed"]


class RecordConfig(Frozen):
    # Human-like variation of the operator per episode: speed scale range, wander amplitude range (m).
    speed_scale: tuple[float, float] = (0.8, 1.2)
    wander_m: tuple[float, float] = (0.004, 0.015)
    # Operator's DART-style execution noise (m, per-step std; ScriptedConfig.noise_m) and yaw noise (rad).
    noise_m: float = 0.0
    noise_rad: float = 0.0
    # Operator's angular speed in the last 2 cm (rad/s; None: its angular speed), scaled like its speed.
    fine_angular_speed: float | None = None
    # Operator's kicks near the goal (ScriptedConfig.kick_m, kick_rad, kick_probability).
    kick_m: float = 0.0
    kick_rad: float = 0.0
    kick_probability: float = 0.0
    # Where an episode's induced failure strikes: "pickup" (the skill's grasp fails as the component
    # leaves its seat), "transport" (knocked out of the fingers in the transport, onto the board),
    # "carry" (a failure of the carry drawn as ``selfvla eval --knock-out`` draws it, from the episode's
    # seed: services/common/carry_failure.py), "mixed" (pickup and transport in turn).
    failure_kind: FailureKind = "pickup"
    # End the episode at the planner's stop token ("approach": all a planner dataset needs), at the
    # corrector's ("correction"), or record it all ("end").
    stop_after: Literal["end", "approach", "correction"] = "end"
    # Overrides of the bridge's motion limits (fields of MotionLimits), on top of the cell config's.
    limits: dict[str, float] = {}
    # Expert takeover (HG-DAgger): a learned checkpoint drives first, seeing only what the bridge
    # publishes: a planner's the approach, a corrector's each correction (the checkpoint's role says
    # which). The operator takes over when it emits its stop token or after a time drawn from
    # takeover_after_s (s, robot time, from the start of the phase), and only the operator's part of
    # that phase is recorded.
    takeover_checkpoint: str | None = None
    takeover_after_s: tuple[float, float] = (2.0, 12.0)
    # The bridge's observation rate while recording (Hz; None: the cell config's, 30 Hz by default).
    # A recording only a 10 Hz dataset is built from can be made at 10 Hz: a third of the rendering.
    obs_hz: float | None = None
    # Wall time an episode may take before the recording gives up on the cell (s).
    episode_timeout_s: float = 900.0


def episode_seed(seed: int, index: int) -> int:
    return int(np.random.SeedSequence([seed, index]).generate_state(1)[0] % (2**31 - 1))


def fails(index: int, share: float) -> bool:
    """Exactly ``share`` of every run of episodes gets an induced grasp failure, spread evenly."""
    return int((index + 1) * share) > int(index * share)


def failure_kind_of(kind: FailureKind, index: int, share: float) -> Literal["pickup", "transport", "carry"]:
    """Episode ``index``'s failure kind: "mixed" takes pickup and transport in turn over the failing
    episodes (counted as ``fails`` spreads them, so a share of 0.5 still mixes)."""
    if kind == "mixed":
        return ("pickup", "transport")[int(index * share) % 2]
    return kind


def operator_variation(config: RecordConfig, seed: int) -> OperatorVariation:
    """The scripted operator's settings for one episode, drawn from its seed."""
    from vla.backends.scripted import ScriptedConfig

    rng = np.random.default_rng(seed)
    scale = float(rng.uniform(*config.speed_scale))
    base = ScriptedConfig()
    fine = config.fine_angular_speed
    takeover = float(rng.uniform(*config.takeover_after_s)) if config.takeover_checkpoint else None
    return OperatorVariation(takeover_after_s=takeover,
        speed=base.speed * scale, angular_speed=base.angular_speed * scale,
        wander_m=float(rng.uniform(*config.wander_m)),
        noise_m=config.noise_m, noise_rad=config.noise_rad, fine_angular_speed=None if fine is None else fine * scale,
        kick_m=config.kick_m, kick_rad=config.kick_rad, kick_probability=config.kick_probability, seed=seed)


class EpisodePlan(Frozen):
    """One episode of a recording: everything that makes it what it is, from its index."""

    index: int
    seed: int  # the episode's seed: the operator's draws, and the placement's on the train split
    placement_seed: int  # the sim reset's seed
    split: Literal["paper8", "train"]
    grasp_failure: bool
    failure_kind: Literal["pickup", "transport", "carry"] | None
    options: EpisodeOptions


def plan_episode(config: RecordConfig, index: int, placements: str, failure_share: float, seed: int) -> EpisodePlan:
    s = episode_seed(seed, index)
    split: Literal["paper8", "train"] = "paper8" if placements == "paper8" else "train"  # never held out
    failing = fails(index, failure_share)
    kind = failure_kind_of(config.failure_kind, index, failure_share) if failing else None
    options = EpisodeOptions(
        split=split, operator=operator_variation(config, s),
        stop_after=None if config.stop_after == "end" else config.stop_after,
        grasp_failure="next" if kind == "pickup" else None,
        knock_out={"transport": "placement", "carry": "any"}.get(kind or ""))
    return EpisodePlan(index=index, seed=s, placement_seed=index if split == "paper8" else s, split=split,
                       grasp_failure=failing, failure_kind=kind, options=options)


def takeover_role(config: RecordConfig) -> str | None:
    """The role whose phases the learned checkpoint drives before the operator takes over, if any."""
    return None if config.takeover_checkpoint is None else _checkpoint_role(config.takeover_checkpoint)


@functools.cache
def _checkpoint_role(checkpoint: str) -> str:
    from vla.checkpoints import resolve_checkpoint
    from vla.compact.checkpoint import Checkpoint

    role = Checkpoint.load(resolve_checkpoint(checkpoint)).role
    if role not in ("planner", "corrector"):
        raise DataError(f"an expert takes over from a planner or a corrector, not from a {role} checkpoint")
    return role


def recording_cell(config: RecordConfig, cell_config: str | CellConfig | None = None) -> CellConfig:
    """The cell a recording brings up: the cell config's, in fast pacing, with the scripted operator."""
    base = cell_config if isinstance(cell_config, CellConfig) else load_config(cell_config)
    bridge: dict = {"pacing": "fast", "limits": dict(config.limits)}
    if config.obs_hz is not None:
        bridge["core"] = {"obs_hz": config.obs_hz}
    role = takeover_role(config)
    return base.with_overrides({"services": {
        "robot_bridge": bridge,
        **{r: {"backend": "scripted", "takeover_checkpoint": config.takeover_checkpoint if r == role else None}
           for r in ("planner", "corrector")},
        "supervisor": {"planner_backend": "scripted", "corrector_backend": "scripted"},
    }})


def _placement_meta(plan: EpisodePlan) -> dict:
    from services.robot_bridge.sim import placements as pl

    p = pl.sample(plan.split, plan.placement_seed)
    return {"x": p.x, "y": p.y, "yaw_deg": p.yaw_deg, "split": plan.split}


def _wait_for(predicate, timeout_s: float, what: str):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        found = predicate()
        if found:
            return found
        time.sleep(0.02)
    raise CellUnreachable(f"{what} did not come within {timeout_s:.0f} s")


def record_one(session, cell: CellConfig, recorder: BusRecorder, task: str, plan: EpisodePlan,
               config: RecordConfig, simulated: bool = True):
    """Run one episode on the cell and assemble it from the bus."""
    recorder.take()  # what came before belongs to no episode of ours
    reply = start_episode(session, cell, task, "selfvla", plan.placement_seed, plan.options, wait_ready_s=60.0)
    if not reply.ok:
        raise DataError(f"the cell refused episode {plan.index}: {reply.message}")
    episode_id = reply.episode_id
    report = _wait_for(lambda: episode_report(recorder.snapshot(), episode_id), config.episode_timeout_s,
                       f"the report of {episode_id}")
    terminal = report.timeline[-1].t_start if report.timeline else 0.0
    # the bridge renders asynchronously: the episode's last frames are out once a later one is
    _wait_for(lambda: any(m.key.endswith("robot/obs") and m.message.t > terminal + 1e-9
                          for m in recorder.snapshot()), 30.0, f"the last observation of {episode_id}")
    meta = {"seed": plan.seed, "episode_index": plan.index, "grasp_failure_induced": plan.grasp_failure,
            "failure_kind": plan.failure_kind, "options": plan.options.model_dump(mode="json", exclude_none=True)}
    if simulated:
        meta["placement"] = _placement_meta(plan)
    episode = assemble_episode(recorder.take(), episode_id, meta)
    role = takeover_role(config)
    if role is None:
        return episode
    taken_over = _corrections_taken_over if role == "corrector" else _approach_taken_over
    return taken_over(episode, plan, config)


def _policy_answers(episode, role: str) -> list:
    """The role's chunks and stop tokens on the episode's bus, in order."""
    from schemas import codec

    answers = [codec.decode(v) for k, v in episode.bus if k in ("robot/cmd/servo", f"{role}/stop")]
    return [a for a in answers if a.source == role]


def _corrections_taken_over(episode, plan: EpisodePlan, config: RecordConfig):
    """After expert takeovers of the corrector, only the operator's part of each correction: its frames
    from the first observation the operator answered in that correction (the learned corrector's
    frames before it are left out, its chunks stay on the bus). A correction the operator never took
    over is left out whole. The rest of the episode (approach, skill) is the operator's already."""
    answers = _policy_answers(episode, "corrector")
    f = episode.frames
    correction = f["phase"] == PHASES.index("correction")
    keep = ~correction
    after_s = plan.options.operator.takeover_after_s
    taken = []
    for epoch in np.unique(f["epoch"][correction]):
        mine = [a for a in answers if a.epoch == epoch]
        first = next((a for a in mine if a.policy == "scripted"), None)
        phase = correction & (f["epoch"] == epoch)
        if first is None or not (from_taken := phase & (f["obs_seq"] >= first.obs_seq)).any():
            taken.append({"epoch": int(epoch), "because": "never"})
            continue
        keep |= from_taken
        # from the learned corrector's first answer (the takeover's clock) to the operator's
        taken.append({"epoch": int(epoch), **_takeover_time(episode, mine[0].obs_seq, first.obs_seq, after_s)})
    return _operator_frames(episode, keep, {"role": "corrector", "checkpoint": config.takeover_checkpoint,
                                            "corrections": taken})


def _frame_time(episode, obs_seq: int) -> float:
    return float(episode.frames["t"][episode.frames["obs_seq"] == obs_seq][0])


def _takeover_time(episode, first_learned_seq: int, taken_seq: int, after_s: float) -> dict:
    """Why and when the operator took over: at the drawn time, or earlier at the learned policy's stop."""
    t = _frame_time(episode, taken_seq) - _frame_time(episode, first_learned_seq)
    return {"because": "time" if t >= after_s - 1e-6 else "stop", "t_s": round(t, 3), "after_s": round(after_s, 3)}


def _operator_frames(episode, keep: np.ndarray, takeover: dict):
    """The episode's frames where ``keep``, its takeover noted, its whole bus kept."""
    part = episode.select(np.flatnonzero(keep))
    part.meta["takeover"] = takeover
    part.meta["frames"] = len(part)
    part.bus = episode.bus
    return part


def _approach_taken_over(episode, plan: EpisodePlan, config: RecordConfig):
    """After an expert takeover, only the operator's part: the frames from the first observation the
    operator answered (the state taken over: it may stop at once, and that is a stop example too)."""
    planner = _policy_answers(episode, "planner")
    taken = next((a for a in planner if a.policy == "scripted"), None)
    if taken is None or not planner:
        raise DataError(f"episode {plan.index}: the operator never took over from {config.takeover_checkpoint}")
    t0 = _frame_time(episode, planner[0].obs_seq)
    last_learned = [a for a in planner if a.policy != "scripted" and a.obs_seq < taken.obs_seq][-1:]
    t_learned = _frame_time(episode, last_learned[0].obs_seq) if last_learned else t0
    when = _takeover_time(episode, planner[0].obs_seq, taken.obs_seq, plan.options.operator.takeover_after_s)
    return _operator_frames(episode, episode.frames["obs_seq"] >= taken.obs_seq, {
        "role": "planner", **when, "last_learned_t_s": round(t_learned - t0, 3),
        "checkpoint": config.takeover_checkpoint})


@contextlib.contextmanager
def cell_session(config: RecordConfig, cell_config: str | CellConfig | None, attach: str | None) -> Iterator[tuple]:
    """(session, cell config) of a new in-process cell, or of a running one (``attach``: its config)."""
    if attach is not None:
        cell = load_config(attach)
        with tool_session(cell) as session:
            yield session, cell
        return
    from selfvla.local_cell import local_cell

    with local_cell(recording_cell(config, cell_config)) as running:
        yield running.session, running.cell


def _run_settings(task: str, placements: str, failure_share: float, seed: int, config: RecordConfig) -> dict:
    # settings absent while off, so recordings made before they existed still resume
    optional = {name for name in ("obs_hz", "takeover_checkpoint") if getattr(config, name) is None}
    if config.takeover_checkpoint is None:
        optional.add("takeover_after_s")
    settings = config.model_dump(mode="json", exclude={"episode_timeout_s", *optional})
    return {"task": task, "placements": placements, "failure_share": failure_share, "seed": seed, "source": "bus",
            "config": settings}


def _record_share(task: str, todo: list[int], out: str, placements: str, failure_share: float, seed: int,
                  config: RecordConfig, cell_config: str | CellConfig | None, attach: str | None,
                  progress: bool) -> list[dict]:
    """Record the episodes ``todo``; returns a row per episode written, or per episode lost (``lost``:
    why): one that cannot be recorded (the cell refuses it, its report or its last observation does not
    come) is aborted on the cell, left out (a rerun records it) and the next one starts;
    ``MAX_LOST_IN_A_ROW`` lost one after the other stop the recording: the cell is stuck."""
    results: list[dict] = []
    in_a_row = 0
    with cell_session(config, cell_config, attach) as (session, cell):
        recorder = BusRecorder(session, cell.keys)
        try:
            for i in tqdm(todo, desc=f"record {task}", unit="ep", disable=not progress):
                plan = plan_episode(config, i, placements, failure_share, seed)
                try:
                    episode = record_one(session, cell, recorder, task, plan, config,
                                         simulated=cell.profile == "sim")
                except (CellUnreachable, DataError) as exc:
                    in_a_row += 1
                    results.append({"episode_index": i, "lost": str(exc)})
                    log_event(_log, logging.WARNING, "episode lost", episode_index=i, error=str(exc),
                              in_a_row=in_a_row)
                    _abort(session, cell)
                    if in_a_row >= MAX_LOST_IN_A_ROW:
                        raise DataError(f"{in_a_row} episodes lost in a row, the last {i}: {exc}") from exc
                    continue
                in_a_row = 0
                write_episode(Path(out), i, episode)
                results.append(_row(episode))
        finally:
            recorder.close()
    return results


def _abort(session, cell: CellConfig) -> None:
    """End whatever episode the cell still runs (the lost one), so the next can start."""
    try:
        query(session, cell.keys.supervisor_ctl, ControlRequest(command="abort"), ControlReply, 5.0)
    except CellUnreachable as exc:
        log_event(_log, logging.WARNING, "abort not answered", error=str(exc))


def _cell_worker(conn, share: tuple) -> None:
    """One cell's process: its rows when its share is done, or the error that ended it."""
    die_with_parent()  # a recording never runs on unowned
    try:
        conn.send(("rows", _record_share(*share)))
    except Exception as exc:
        conn.send(("error", f"{type(exc).__name__}: {exc}"))
    conn.close()


def _record_on_cells(shares: list[tuple], out: Path, bar: tqdm) -> tuple[list[dict], list[str]]:
    """Each share on a cell process of its own; returns the rows and the cells that died. A cell
    process that dies without its rows (a native crash, a kill) is replaced by a new one for what of
    its share is not on disk yet: what it wrote stays, and the rows of those episodes are read back
    from disk. ``MAX_CELL_DEATHS`` deaths stop the recording (the rerun resumes)."""
    ctx = mp.get_context("spawn")
    rows: list[dict] = []
    deaths: list[str] = []
    running: list[tuple] = []
    before = {i for i, _ in list_episodes(out)}

    def launch(share: tuple) -> None:
        ours, theirs = ctx.Pipe(duplex=False)
        process = ctx.Process(target=_cell_worker, args=(theirs, share), daemon=True)
        process.start()
        theirs.close()
        running.append((process, ours, share))

    try:
        for share in shares:
            launch(share)
        while running:
            mp.connection.wait([c for _, c, _ in running] + [p.sentinel for p, _, _ in running], timeout=1.0)
            bar.update(len(list_episodes(out)) - len(before) - bar.n)
            for entry in list(running):
                process, conn, share = entry
                answer = _answer(conn)
                if answer is None and process.is_alive():
                    continue
                running.remove(entry)
                process.join(timeout=30)
                if answer is not None and answer[0] == "error":
                    raise DataError(f"a recording cell stopped: {answer[1]}")
                if answer is not None:
                    rows += answer[1]
                    continue
                todo = share[1]
                written = {i for i, _ in list_episodes(out)}
                rows += [_row_on_disk(out, i) for i in todo if i in written]
                left = [i for i in todo if i not in written]
                deaths.append(f"a cell died (exit {process.exitcode}) with {len(left)} of its episodes left")
                log_event(_log, logging.WARNING, "recording cell died", exitcode=process.exitcode, left=len(left))
                if len(deaths) >= MAX_CELL_DEATHS:
                    raise DataError(f"{len(deaths)} recording cells died, the last with exit {process.exitcode}; "
                                    "rerun to resume")
                if left:
                    launch((share[0], left, *share[2:]))
    finally:
        for process, conn, _ in running:
            process.terminate()
            process.join(timeout=10)
            conn.close()
    return rows, deaths


def _answer(conn) -> tuple | None:
    try:
        return conn.recv() if conn.poll() else None
    except EOFError:  # the cell's end closed without an answer: it died
        return None


def _row(episode) -> dict:
    """A written episode's row of the recording's summary."""
    return {**episode.meta, "success": episode.privileged.get("success", False)}


def _row_on_disk(out: Path, index: int) -> dict:
    from vla.data.episode import episode_dir, read_episode

    return _row(read_episode(episode_dir(out, index), images=False))


def record(task: str, episodes: int, out: str | Path, placements: str = "paper8", failure_share: float = 0.2,
           seed: int = 0, config: RecordConfig | None = None, cell_config: str | CellConfig | None = None,
           progress: bool = True,
           attach: str | None = None, cells: int = 1) -> dict:
    """Record episodes 0..episodes-1 into ``out``, skipping those already there (resume)."""
    if placements not in ("paper8", "random"):
        raise DataError(f"placements must be paper8 or random, not {placements!r}")
    if not 0.0 <= failure_share <= 1.0:
        raise DataError(f"failure share {failure_share} outside [0, 1]")
    if cells < 1 or (attach is not None and cells != 1):
        raise DataError("--cells N needs N >= 1, and attaches to one running cell only")
    config = config or RecordConfig()
    if takeover_role(config) == "corrector" and failure_share == 0.0:
        raise DataError("a corrector takeover needs failures to correct: a --failure-share above 0")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    run = _run_settings(task, placements, failure_share, seed, config)
    run_file = out / _RUN_FILE
    if run_file.exists():
        before = json.loads(run_file.read_text())
        if before != run:
            raise DataError(f"{out} holds a recording with other settings {before}; use another --out")
    tmp = run_file.with_name(f".{_RUN_FILE}.tmp-{os.getpid()}")  # a kill mid-write leaves the old file whole
    tmp.write_text(json.dumps(run, indent=2) + "\n")
    os.replace(tmp, run_file)
    remove_stale_temporaries(out)
    done = {i for i, _ in list_episodes(out)}
    todo = [i for i in range(episodes) if i not in done]
    t0 = time.monotonic()
    deaths: list[str] = []
    if cells == 1:
        results = _record_share(task, todo, str(out), placements, failure_share, seed, config, cell_config, attach,
                                progress)
    else:
        shares = [(task, todo[k::cells], str(out), placements, failure_share, seed, config, cell_config, None, False)
                  for k in range(cells)]
        with tqdm(total=len(todo), desc=f"record {task} ({cells} cells)", unit="ep", disable=not progress) as bar:
            results, deaths = _record_on_cells([s for s in shares if s[1]], out, bar)
    lost = [r for r in results if "lost" in r]
    results = [r for r in results if "lost" not in r]
    minutes = (time.monotonic() - t0) / 60.0
    return {"out": str(out), "recorded": len(results), "skipped": len(done & set(range(episodes))), "cells": cells,
            "cell_deaths": deaths,
            "lost": {r["episode_index"]: r["lost"] for r in lost},
            "episodes_per_minute": round(len(results) / minutes, 2) if results and minutes > 0 else None,
            "success": sum(bool(m["success"]) for m in results), "corrections": sum(m["corrections"] for m in results),
            "frames": sum(m["frames"] for m in results)}
