"""``selfvla eval``: N episodes on held-out placements drawn from a seed, and the paper's per-stage
counts (approaching, disassembly, final success; the criteria are ``services/supervisor/report.py``'s).
Each episode is a run request to a live cell, its outcome the supervisor's report. ``--cells N`` brings
up N independent cells (one supervisord process group each, their own cell id and endpoint) and hands
each the next trial when it is free.

What an evaluation leaves in its directory (``--out``, default ``runs/eval-<time>/``), written as each
episode ends, so that a kill loses only the episode that was running and ``--resume`` runs only what is
missing:

- ``eval_config.json``: what was asked (task, mode, rate, policies and their checkpoints' hashes, seeds);
- ``episodes/NNN_seed<S>.json``: one per episode (:func:`episode_row`);
- ``videos/NNN_<outcome>.mp4``: both cameras side by side, from the observations the bridge published,
  for every failure and the first ``--videos`` successes;
- ``eval_info.json``: LeRobot's shape (``per_episode``, ``aggregated`` with ``pc_success``), plus the
  stages' counts with Wilson 95% intervals, the failure categories and the mean time of the successes.
"""

from __future__ import annotations

import contextlib
import ctypes
import hashlib
import json
import math
import os
import queue
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import zenoh
from pydantic import BaseModel
from tqdm import tqdm

from schemas.messages import FAILURE_CATEGORIES, EpisodeOptions, EpisodeReport, Observation
from selfvla.bus_client import CellUnreachable
from selfvla.ctl import start_episode, wait_for_report

STAGES = ("approaching", "disassembly", "final_success")
# Categories of an episode the cell never reported, beside the supervisor's (FAILURE_CATEGORIES): the run
# request was refused, or the report did not arrive in time. ``--resume`` runs these again.
NOT_RUN = ("run_refused", "report_lost")
CATEGORIES = (*FAILURE_CATEGORIES, *NOT_RUN)


def trial_seeds(seed: int, trials: int) -> list[int]:
    """Placement seeds of the trials: reproducible from ``seed``, distinct."""
    rng = np.random.default_rng(seed)
    return [int(s) for s in rng.choice(2**31 - 1, size=trials, replace=False)]


def trial_row(seed: int, report: EpisodeReport | None, refusal: str = "") -> dict:
    """One episode's outcome (``report`` None: never reported; ``refusal`` says why)."""
    if report is None:
        return {"seed": seed, **{s: False for s in STAGES}, "ended_because": refusal,
                "category": "report_lost" if refusal.startswith("report lost") or not refusal else "run_refused"}
    row = {"seed": seed, **{s: getattr(report, s) for s in STAGES}, "category": report.category,
           "corrector_attempts": report.corrector_attempts, "ended_because": report.ended_because,
           "duration_s": round(report.duration_s, 2), "time_to_release_s": _rounded(report.time_to_release_s),
           "refused_commands": report.refused_commands, "refused_by_reason": report.refused_by_reason}
    if report.stop_error is not None:
        row["stop_error"] = report.stop_error.model_dump()
    if report.carry_failure is not None:
        row["carry_failure"] = report.carry_failure.model_dump(mode="json")
    return row


def _rounded(value: float | None, digits: int = 2) -> float | None:
    return None if value is None else round(value, digits)


def run_episode(session, cell, task: str, mode: str, seed: int, options: EpisodeOptions,
                timeout_s: float) -> tuple[EpisodeReport | None, str]:
    """One episode on a running cell: its report (None if refused or lost) and the refusal."""
    reply = start_episode(session, cell, task, mode, seed, options, wait_ready_s=60.0)
    if not reply.ok:
        return None, reply.message
    try:
        return wait_for_report(session, cell, reply.episode_id, timeout_s), ""
    except CellUnreachable as exc:
        return None, f"report lost: {exc}"


INTERRUPT_WAIT_S = 30.0  # the longest an interrupted cell's thread is waited for (a query times out in 15 s)


def _interrupt(thread: threading.Thread) -> None:
    """KeyboardInterrupt in ``thread`` at its next Python instruction (a call it is blocked in returns first)."""
    ctypes.pythonapi.PyThreadState_SetAsyncExc(ctypes.c_ulong(thread.ident), ctypes.py_object(KeyboardInterrupt))


def run_on_cells(cells: int, open_cell: Callable, jobs: Sequence, run_job: Callable, bar: tqdm | None = None,
                 after_cell: Callable | None = None) -> tuple[dict, float]:
    """Run ``jobs`` on ``cells`` cells (``open_cell(index)``: a context manager yielding (session, cell)),
    each cell taking the next job when it is free: ``run_job(session, cell, job)`` gives the job's row.
    ``after_cell(session, cell)`` runs on each cell after its last job. The rows by job, and the wall
    time (s) from the first cell's start to the last row."""
    if not jobs:
        return {}, 0.0  # nothing left (a resumed evaluation that was complete): no cell to start
    todo: queue.SimpleQueue = queue.SimpleQueue()
    for job in jobs:
        todo.put(job)
    rows: dict = {}
    errors: list[BaseException] = []
    lock = threading.Lock()

    finished = [threading.Event() for _ in range(max(1, min(cells, len(jobs))))]

    def one(index: int) -> None:
        try:
            with open_cell(index) as (session, cell):
                while not errors:
                    try:
                        job = todo.get_nowait()
                    except queue.Empty:
                        break
                    row = run_job(session, cell, job)
                    with lock:
                        rows[job] = row
                        if bar is not None:
                            bar.update(1)
                if after_cell is not None:
                    after_cell(session, cell)
        except BaseException as exc:  # re-raised in the caller's thread
            errors.append(exc)
        finally:
            finished[index].set()

    t0 = time.monotonic()
    threads = [threading.Thread(target=one, args=(k,), name=f"eval-cell{k}", daemon=True)
               for k in range(len(finished))]
    try:
        for t in threads:
            t.start()
        for done in finished:  # not Thread.join: interrupted, it takes the thread for stopped (Python 3.11)
            done.wait()
    except BaseException:
        # Ctrl-C or SIGTERM (cli.main makes it SystemExit) in this thread: each cell's thread is interrupted
        # too and unwinds (its episode left, its cell brought down, its session closed) before this one goes
        # on. A process that ends with threads still inside Zenoh calls aborts ("FATAL: exception not
        # rethrown") instead of exiting; each cell's supervisord dies with it anyway (CellProcesses.up(owned=True)).
        deadline = time.monotonic() + INTERRUPT_WAIT_S
        started = [(t, done) for t, done in zip(threads, finished, strict=True) if t.ident is not None]
        for t, done in started:
            if not done.is_set():
                _interrupt(t)
        for _t, done in started:
            done.wait(max(0.0, deadline - time.monotonic()))
        raise
    if errors:
        raise errors[0]
    return rows, time.monotonic() - t0


# --- statistics ------------------------------------------------------------------------------------


def wilson_interval(successes: int, trials: int, z: float = 1.959964) -> tuple[float, float]:
    """The Wilson score interval of a success rate (95% by default); (0, 1) without trials."""
    if trials == 0:
        return 0.0, 1.0
    p = successes / trials
    centre = (p + z * z / (2 * trials)) / (1 + z * z / trials)
    half = z * math.sqrt(p * (1 - p) / trials + z * z / (4 * trials * trials)) / (1 + z * z / trials)
    return round(max(0.0, centre - half), 4), round(min(1.0, centre + half), 4)


class StageResult(BaseModel):
    successes: int
    trials: int
    pc: float
    wilson95: tuple[float, float]


class Aggregated(BaseModel):
    avg_sum_reward: float
    avg_max_reward: float
    pc_success: float
    eval_s: float
    eval_ep_s: float
    stages: dict[str, StageResult]
    mean_success_time_s: float | None
    categories: dict[str, int]


class PerEpisode(BaseModel):
    episode_ix: int
    seed: int
    sum_reward: float  # 1 at final success (the only reward this evaluation knows), else 0
    max_reward: float
    success: bool
    approaching: bool
    disassembly: bool
    category: str | None


class EvalInfo(BaseModel):
    """``eval_info.json``: LeRobot's ``lerobot-eval`` layout and the stages' statistics."""

    per_episode: list[PerEpisode]
    aggregated: Aggregated
    video_paths: list[str]


def eval_info(rows: list[dict], eval_s: float, videos: list[str]) -> EvalInfo:
    n = len(rows)
    stages = {}
    for stage in STAGES:
        k = sum(bool(r[stage]) for r in rows)
        stages[stage] = StageResult(successes=k, trials=n, pc=round(100.0 * k / n, 2) if n else 0.0,
                                    wilson95=wilson_interval(k, n))
    times = [r["time_to_release_s"] for r in rows if r["final_success"] and r.get("time_to_release_s") is not None]
    categories: dict[str, int] = {}
    for r in rows:
        if r.get("category"):
            categories[r["category"]] = categories.get(r["category"], 0) + 1
    success = stages["final_success"].pc / 100.0
    return EvalInfo(
        per_episode=[PerEpisode(episode_ix=r["index"], seed=r["seed"], sum_reward=float(r["final_success"]),
                                max_reward=float(r["final_success"]), success=bool(r["final_success"]),
                                approaching=bool(r["approaching"]), disassembly=bool(r["disassembly"]),
                                category=r.get("category")) for r in rows],
        aggregated=Aggregated(avg_sum_reward=success, avg_max_reward=success, pc_success=stages["final_success"].pc,
                              eval_s=round(eval_s, 1), eval_ep_s=round(eval_s / n, 2) if n else 0.0, stages=stages,
                              mean_success_time_s=round(float(np.mean(times)), 1) if times else None,
                              categories=categories),
        video_paths=videos)


# --- the evaluation directory ---------------------------------------------------------------------


def _write_json(path: Path, data: Any) -> None:
    """Whole or not at all: a kill mid-write leaves the old file (or none), never half a file."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(json.dumps(data, indent=2) + "\n", encoding="utf-8")
    os.replace(tmp, path)


def checkpoint_hashes(names: dict[str, str]) -> dict[str, dict[str, str]]:
    """Each role's checkpoint, by name and the sha256 of its file."""
    from vla.checkpoints import resolve_checkpoint

    out = {}
    for role, name in names.items():
        path = resolve_checkpoint(name)
        out[role] = {"checkpoint": name, "sha256": hashlib.sha256(Path(path).read_bytes()).hexdigest()}
    return out


@dataclass(eq=False)
class EvalDir:
    """One evaluation's directory: its config, an episode file per finished trial, the videos, the summary."""

    root: Path
    successes_filmed: int = 0
    lock: threading.Lock = field(default_factory=threading.Lock)

    def episode_path(self, index: int, seed: int) -> Path:
        return self.root / "episodes" / f"{index:03d}_seed{seed}.json"

    def start(self, config: dict, resume: bool) -> None:
        """Write the config; resuming, it must be the one the directory was started with."""
        path = self.root / "eval_config.json"
        if path.exists():
            old = json.loads(path.read_text())
            if not resume:
                raise SystemExit(f"{self.root} holds an evaluation already: --resume to finish it, or another --out")
            if old != config:
                changed = sorted(k for k in set(old) | set(config) if old.get(k) != config.get(k))
                raise SystemExit(f"{self.root} was started with other settings ({', '.join(changed)}): "
                                 "resume it with the same arguments")
        _write_json(path, config)
        for row in self.finished().values():
            self.successes_filmed += bool(row["final_success"] and row.get("video"))

    def finished(self) -> dict[int, dict]:
        """The rows of the episodes that ran to a report, by trial index."""
        rows = {}
        for path in sorted((self.root / "episodes").glob("*.json")):
            try:
                row = json.loads(path.read_text())
            except (OSError, json.JSONDecodeError):
                continue  # unreadable: the trial runs again
            if row.get("category") not in NOT_RUN:
                rows[row["index"]] = row
        return rows

    def write_episode(self, row: dict) -> None:
        _write_json(self.episode_path(row["index"], row["seed"]), row)

    def wants_video(self, success: bool, first_successes: int) -> bool:
        with self.lock:
            if not success:
                return True
            if self.successes_filmed < first_successes:
                self.successes_filmed += 1
                return True
            return False

    def write_summary(self, rows: list[dict]) -> EvalInfo:
        """``eval_info.json``; its ``eval_s`` is the episodes' wall time (cells' start-up not counted)."""
        videos = [r["video"] for r in rows if r.get("video")]
        info = eval_info(rows, sum(r.get("wall_s", 0.0) for r in rows), videos)
        _write_json(self.root / "eval_info.json", info.model_dump(mode="json"))
        return info


class RolloutFilm:
    """The observations a cell publishes, kept for one episode at a time: the JPEGs (both cameras) of
    one observation per ``period_s`` of robot time, written as one side-by-side MP4 on request.
    Subscribing makes the bridge render observations for the whole episode, skill included (in fast
    pacing one in six periods at least, the asked ones counted: ``selfvla.demo.FILM_EVERY``)."""

    def __init__(self, session, cell, period_s: float = 0.1, max_frames: int = 6000):
        self.period_s, self.max_frames = period_s, max_frames
        self._lock = threading.Lock()
        self._frames: list[list[bytes]] = []
        self._times: list[float] = []
        self._recording = False
        # A channel drained by a thread of ours, not a callback: a callback runs in a thread of Zenoh's
        # that can outlive the subscription, and a process that ends with a thread inside Zenoh aborts
        # ("FATAL: exception not rethrown", seen at the end of evaluations). This one ends with the channel.
        self._sub = session.declare_subscriber(cell.keys.robot_obs, zenoh.handlers.RingChannel(64))
        self._drain = threading.Thread(target=self._drain_channel, args=(self._sub.handler,),
                                       name="rollout-film", daemon=True)
        self._drain.start()

    def _drain_channel(self, channel) -> None:
        while True:
            try:
                sample = channel.recv()
            except zenoh.ZError:  # the subscription was undeclared: the channel is closed and empty
                return
            self._on_obs(sample)

    def _on_obs(self, sample) -> None:
        from schemas import codec
        from schemas.errors import DecodeError

        with self._lock:
            if not self._recording or len(self._frames) >= self.max_frames:
                return
        try:
            obs = codec.decode(bytes(sample.payload.to_bytes()), Observation)
        except DecodeError:
            return
        with self._lock:
            if not self._recording:
                return
            since = obs.t - self._times[-1] if self._times else None
            if since is not None and since < 0.0:  # the clock restarted at the episode's reset: start anew
                self._frames, self._times, since = [], [], None
            if since is None or since >= self.period_s - 1e-3:
                self._frames.append([img.jpeg for img in obs.images])
                self._times.append(obs.t)

    def start(self) -> None:
        with self._lock:
            self._frames, self._times, self._recording = [], [], True

    def stop(self) -> tuple[list[list[bytes]], list[float]]:
        """The episode's frames and their robot times."""
        with self._lock:
            self._recording = False
            frames, times, self._frames, self._times = self._frames, self._times, [], []
        return frames, times

    def write(self, film: tuple[list[list[bytes]], list[float]], path: Path) -> bool:
        """One MP4 in robot time (the frames' rate on the robot clock, whatever the pacing)."""
        from vla.data.episode import decode_jpeg
        from vla.data.video import VideoWriter

        frames, times = film
        if len(frames) < 2:
            return False
        span = times[-1] - times[0]
        fps = (len(times) - 1) / span if span > 0 else 10.0
        first = np.hstack([decode_jpeg(j) for j in frames[0]])
        height, width = first.shape[:2]
        writer = VideoWriter(path, fps, width + width % 2, height + height % 2, keyframe_every=30, preview=True)
        try:
            for jpegs in frames:
                image = np.hstack([decode_jpeg(j) for j in jpegs])
                if image.shape != first.shape:
                    continue  # a camera changed size mid-episode: not filmed
                writer.add(np.pad(image, ((0, height % 2), (0, width % 2), (0, 0))))
        finally:
            writer.close()
        return True

    def close(self) -> None:
        self._sub.undeclare()
        self._drain.join(timeout=10.0)


# --- one evaluation (a column of the table) ---------------------------------------------------------


@dataclass(frozen=True)
class EvalSpec:
    """What one evaluation runs: a task and mode on a cell at a policy rate, ``trials`` placements."""

    task: str
    mode: str
    trials: int
    seed: int
    options: EpisodeOptions
    timeout_s: float = 900.0
    videos: int = 3  # successes filmed (every failure is)
    policies: dict = field(default_factory=dict, compare=False)  # what runs it (eval_policies)

    @property
    def seeds(self) -> list[int]:
        return trial_seeds(self.seed, self.trials)


@dataclass(eq=False)  # a job is itself (hashed by identity): two columns may ask the same seeds
class Job:
    spec: EvalSpec
    out: EvalDir
    index: int
    seed: int


def episode_row(session, cell, job: Job, film: RolloutFilm | None) -> dict:
    """Run one trial and write its episode file: stages, category, timeline, durations, corrector
    attempts, refusals, policy latency, placement, policies; and its video when it is wanted."""
    from selfvla.bus_client import cell_status

    spec = job.spec
    if film is not None:
        film.start()
    t0 = time.monotonic()
    report, refusal = run_episode(session, cell, spec.task, spec.mode, job.seed, spec.options, spec.timeout_s)
    wall = time.monotonic() - t0
    frames = film.stop() if film is not None else ([], [])
    row = {"index": job.index, **trial_row(job.seed, report, refusal), "task": spec.task, "mode": spec.mode,
           "policies": spec.policies, "wall_s": round(wall, 2)}
    if report is not None:
        latency = {}
        with contextlib.suppress(CellUnreachable):
            services = cell_status(session, cell)["services"]
            for role in ("planner", "corrector"):
                extra = services.get(role, {}).get("extra") or {}
                if extra.get("episode") == report.episode_id and extra.get("episode_inference_ms"):
                    latency[role] = extra["episode_inference_ms"]
        row.update(episode_id=report.episode_id, placement_pose=report.placement_pose, policy_latency_ms=latency,
                   timeline=[e.model_dump(mode="json") for e in report.timeline])
        if film is not None and job.out.wants_video(report.final_success, spec.videos):
            outcome = "success" if report.final_success else (report.category or "failed")
            name = f"videos/{job.index:03d}_{outcome}.mp4"
            if film.write(frames, job.out.root / name):
                row["video"] = name
    job.out.write_episode(row)
    return row


def evaluate_columns(columns: list[tuple[EvalSpec, EvalDir]], cells: int, open_cell: Callable,
                     bar: tqdm | None = None, film: bool = True) -> dict[EvalDir, list[dict]]:
    """Run every column's missing trials on ``cells`` cells; each column's rows in trial order."""
    jobs, done = [], {}
    for spec, out in columns:
        done[id(out)] = out.finished()
        jobs += [Job(spec, out, i, s) for i, s in enumerate(spec.seeds) if i not in done[id(out)]]
    if bar is not None:
        bar.update(sum(len(d) for d in done.values()))

    @contextlib.contextmanager
    def filmed_cell(index: int) -> Iterator:
        with open_cell(index) as (session, cell):
            rolling = RolloutFilm(session, cell) if film else None
            try:
                yield session, (cell, rolling)
            finally:
                if rolling is not None:
                    rolling.close()

    rows, _ = run_on_cells(cells, filmed_cell, jobs,
                           lambda session, cf, job: episode_row(session, cf[0], job, cf[1]), bar)
    out = {}
    for _spec, eval_dir in columns:
        found = {**done[id(eval_dir)], **{j.index: r for j, r in rows.items() if j.out is eval_dir}}
        out[eval_dir] = [found[i] for i in sorted(found)]
    return out


def default_out(kind: str) -> Path:
    return Path("runs") / f"{kind}-{time.strftime('%Y%m%d-%H%M%S')}"


def eval_policies(args, mode: str) -> dict:
    """The policies an evaluation in ``mode`` runs, with their checkpoints' hashes (torch)."""
    from selfvla.demo import LEARNED

    if args.planner != "torch":
        return {"backend": args.planner, "hz": args.hz}
    names = dict(LEARNED[args.hz])
    if getattr(args, "planner_checkpoint", None):
        names["planner"] = args.planner_checkpoint
    roles = ("e2e",) if mode == "e2e" else ("planner", "corrector")
    return {"backend": "torch", "hz": args.hz, **checkpoint_hashes({r: names[r] for r in roles})}


def start_column(args, task: str, mode: str, out: Path, resume: bool) -> tuple[EvalSpec, EvalDir]:
    """One evaluation's spec from the command's arguments, and its directory, started (or resumed)."""
    from selfvla.demo import episode_options

    spec = EvalSpec(task, mode, args.trials, args.seed, episode_options(args), args.timeout, args.videos,
                    eval_policies(args, mode))
    eval_dir = EvalDir(out)
    eval_dir.start({"task": task, "mode": mode, "trials": spec.trials, "seed": spec.seed,
                    "options": spec.options.model_dump(mode="json"), "policies": spec.policies,
                    "pacing": args.pacing}, resume)
    return spec, eval_dir


def run_eval(args) -> int:
    from selfvla.demo import refuse_if_cells_up, running_cell

    refuse_if_cells_up(range(args.cells))  # before the evaluation's directory is made
    spec, out = start_column(args, args.task, args.mode, Path(args.out) if args.out else default_out("eval"),
                             args.resume)
    if not args.json:
        print(f"evaluation in {out.root}", flush=True)
    t0 = time.monotonic()
    with tqdm(total=spec.trials, desc=f"eval {args.task} {args.mode}", unit="ep", disable=args.json) as bar:
        rows = evaluate_columns([(spec, out)], args.cells, lambda k: running_cell(args, quiet=True, index=k),
                                bar, film=args.videos >= 0)[out]
    info = out.write_summary(rows)
    wall = time.monotonic() - t0
    knocked_out = spec.options.knock_out
    result = {"task": args.task, "mode": args.mode, "planner": args.planner, "seed": args.seed, "trials": len(rows),
              **{s: info.aggregated.stages[s].successes for s in STAGES}, "cells": args.cells,
              "knock_out": knocked_out, "out": str(out.root),
              "mean_success_time_s": info.aggregated.mean_success_time_s, "categories": info.aggregated.categories,
              "wall_s": round(wall, 1), "episodes": rows,
              "episodes_per_minute": round(len(rows) / (wall / 60.0), 2) if wall > 0 else None}
    if args.json:
        print(json.dumps(result))
        return 0
    for r in rows:
        marks = " ".join("x" if r[s] else "." for s in STAGES)
        print(f"  {r['index']:>3} seed {r['seed']:>10}  {marks}  {r.get('category') or '':<22} {r['ended_because']}")
    n = result["trials"]
    knocked = f", carry failures: {knocked_out}" if knocked_out else ""
    print(f"{args.task} {args.mode} ({args.planner}{knocked}): "
          + ", ".join(f"{s} {result[s]}/{n} {list(info.aggregated.stages[s].wilson95)}" for s in STAGES))
    print(f"mean time of the successes: {info.aggregated.mean_success_time_s} s; {args.cells} cell(s): "
          f"{result['episodes_per_minute']} episodes per minute ({wall:.0f} s, cells' start-up included); "
          f"written to {out.root}")
    return 0
