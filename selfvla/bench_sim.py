"""``selfvla bench sim``: how fast the live cell runs with its cameras, and how quickly its drop monitor
reports a part knocked out of the gripper. Both run SELF-VLA episodes (scripted planner and corrector)
and measure only what reaches a tool on the bus. They print numbers; they are not timed tests.

* :func:`speed`: one CPU episode in ``fast`` pacing, on two cells: ``processes``, every service a process
  of its own under supervisord (as ``selfvla eval`` and ``demo`` run them), and ``in_process``, every
  service in this process (:func:`selfvla.local_cell.local_cell`, as the tests run them). In one process
  the five services share one GIL: the bridge lets go of it for every MuJoCo call (each physics step,
  the IK's kinematics) and then waits while another service's Python runs (here a physics step takes
  69 us at p50 and 1 ms at p99 in one process, 41 us alone), so that cell is slower for reasons that
  are not the simulation's. Real-time factor = robot seconds (the episode
  report's ``duration_s``, counted by the supervisor from the simulation reset, so it includes the
  reset's 0.3 s settle, which the bridge steps while it answers the reset, before the wall clock starts)
  / wall seconds (from the supervisor's reply to the run request to the arrival of the episode report
  on ``supervisor/status``). The bridge renders only while someone subscribes to ``robot/obs``: the
  policies do while they hold control, a recorder does all the time. So the episode runs twice on each
  cell: as an evaluation runs it (this tool does not subscribe; the observations are counted from the
  bridge's ``obs_seq`` in its status before and after), and ``with_camera_subscriber``, with this tool
  on ``robot/obs`` for the whole episode like a recorder (observations counted as they arrive).
* :func:`drop_latency`: episodes with ``{"knock_out": "placement"}`` (the bridge knocks the part out of
  the fingers in the transport to the tray), RAM and CPU in turn, each aborted once its drop event is in.
  The knock-out itself is not on the bus; what is: the drop event (``robot/events/drop``, stamped with
  the robot time of the monitor tick that fired) and the ground truth (``sim/truth``: component pose,
  ``component_held``). For these episodes the truth is published every physics step
  (``robot_bridge.truth_hz`` set to the physics rate; at its default 10 Hz it could not time a latency
  of a few monitor periods). ``knock_out_to_event_ms``, on the robot clock: from the knock-out to the
  drop event's ``t``. The knock-out, from the truth: the first physics step of the last stretch of
  steps (within ``SEARCH_S`` before the event, no gap over ``QUIET_S``) at which the component's
  acceleration (second difference of its per-step position) exceeds ``KNOCK_OUT_ACCEL``, the part still
  held at that first step. A held part moves with the TCP (at most the path's 2 m/s^2 in the
  transport; the bridge caps any command at 3 m/s^2), while the knock-out's poke accelerates it at
  50-250 m/s^2 from the step after the one the bridge issued it in, so the step found is the knock-out's
  to within one physics step (2 ms). ``contact_lost_to_event_ms``: from the first step after it at
  which the pads no longer both touch the part (``component_held`` false) to the event: the part of the
  latency that is the monitor's, where the rest is the part sliding out between the pads. Each event
  lists its ``reason`` and the highest acceleration of the held part before the knock-out (the margin
  to the threshold).

  ``monitor_period_ms``: wall-clock period of the monitor's checks while armed in ``realtime``
  pacing, from one RAM knock-out episode, as the bridge times them (its status).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from types import SimpleNamespace
from typing import Any, Protocol

import numpy as np
from tqdm import tqdm

from schemas import codec
from schemas.messages import (
    ControlReply,
    ControlRequest,
    DropEvent,
    EpisodeReport,
    GroundTruth,
    Observation,
    ServiceStatus,
    StatusQuery,
)
from selfvla.bus_client import query, tool_session
from selfvla.ctl import start_episode, wait_for_report
from selfvla.local_cell import LocalCell, local_cell
from selfvla.procman import scratch_cell
from services.common.config import CellConfig, load_config
from services.robot_bridge.service import BridgeConfig

KNOCK_OUT_ACCEL = 20.0  # m/s^2: the component accelerating harder than this has been knocked out
SEARCH_S = 1.0  # the knock-out is looked for this far back from the drop event (robot time)
QUIET_S = 0.02  # hard steps closer than this belong to one knock-out (the poke eases for a step or two)
EPISODE_TIMEOUT_S = 900.0  # wall seconds an episode (or a knock-out) may take
KNOCK_OUT = {"knock_out": "placement"}


def bench_cell(pacing: str, **bridge) -> CellConfig:
    """The built-in cell (scripted planner and corrector) with the bridge's pacing and extra settings."""
    return load_config(None).with_overrides({"services": {"robot_bridge": {"pacing": pacing, **bridge}}})


class _Tap:
    """Wall-clock arrival of every message on some keys. A measuring tool, not a service: its callbacks
    only stamp and append (decoding comes later), so the stamps are arrival times. Kept per key: with the
    truth on every physics step a shared list grows by thousands a second, and a scan of it on every
    poll would hold the GIL the in-process services need."""

    def __init__(self, session, keys: dict[str, str]):
        self._arrivals: dict[str, list[tuple[float, bytes]]] = {name: [] for name in keys.values()}
        self._arrived = {name: threading.Event() for name in keys.values()}
        self._subs = [session.declare_subscriber(key, self._stamp(name)) for key, name in keys.items()]

    def _stamp(self, name: str):
        def on_sample(sample) -> None:
            self._arrivals[name].append((time.perf_counter(), sample.payload.to_bytes()))
            self._arrived[name].set()
        return on_sample

    def clear(self) -> None:
        for name in self._arrivals:
            self._arrived[name].clear()
            self._arrivals[name] = []

    def of(self, name: str, since: float = -np.inf, until: float = np.inf) -> list[tuple[float, bytes]]:
        return [(t, b) for t, b in list(self._arrivals.get(name, ())) if since <= t <= until]  # not tapped: none

    def first(self, name: str, timeout_s: float) -> tuple[float, bytes] | None:
        if not self._arrived[name].wait(timeout_s):
            return None
        return self._arrivals[name][0]

    def close(self) -> None:
        for sub in self._subs:
            sub.undeclare()


class _Running(Protocol):
    """A running cell as these benchmarks use it: a session on its bus and its config."""
    session: Any
    cell: CellConfig


@contextmanager
def _tapped(session, cell: CellConfig, keys: dict[str, str]) -> Iterator[_Tap]:
    """A tap on ``keys`` (tap name -> attribute of ``cell.keys``)."""
    tap = _Tap(session, {getattr(cell.keys, attr): name for name, attr in keys.items()})
    try:
        yield tap
    finally:
        tap.close()


@contextmanager
def _cell(config: CellConfig, keys: dict[str, str]) -> Iterator[tuple[LocalCell, _Tap]]:
    """The cell's services running in this process, and a tap on ``keys``."""
    with local_cell(config) as running, _tapped(running.session, config, keys) as tap:
        yield running, tap


def _start(running: _Running, task: str, seed: int, options: dict) -> tuple[str, float]:
    reply = start_episode(running.session, running.cell, task, "selfvla", seed, options, wait_ready_s=60)
    if not reply.ok:
        raise RuntimeError(f"the supervisor refused the episode: {reply.message}")
    return reply.episode_id, time.perf_counter()


# --- real-time factor ----------------------------------------------------------------------------


def speed(task: str = "cpu", seed: int = 0, bridge: dict | None = None) -> dict:
    """Real-time factor and camera rate of one SELF-VLA episode in fast pacing, as an evaluation runs it,
    and again with a subscriber on the cameras for the whole episode, on each cell (see the module doc);
    ``bridge``: settings of the bridge on top of the built-in cell's (e.g. its cameras)."""
    result = {}
    for where in ("processes", "in_process"):
        result[where] = _speed(task, seed, bridge, watch_cameras=False, where=where)
        result[where]["with_camera_subscriber"] = _speed(task, seed, bridge, watch_cameras=True, where=where)
    return result


@contextmanager
def _speed_cell(where: str, bridge: dict, keys: dict[str, str]) -> Iterator[tuple[_Running, _Tap]]:
    if where == "in_process":
        with _cell(bench_cell("fast", **bridge), keys) as (running, tap):
            yield running, tap
        return
    overrides = {"services": {"robot_bridge": {"pacing": "fast", **bridge}}}
    with scratch_cell("benchsim", overrides) as (_procs, cell), tool_session(cell) as session, \
            _tapped(session, cell, keys) as tap:
        yield SimpleNamespace(session=session, cell=cell), tap


def _speed(task: str, seed: int, bridge: dict | None, watch_cameras: bool, where: str) -> dict:
    keys = {"report": "supervisor_status", **({"obs": "robot_obs"} if watch_cameras else {})}
    with _speed_cell(where, bridge or {}, keys) as (running, tap):
        obs_hz = running.cell.section("robot_bridge", BridgeConfig).core.obs_hz
        seq0 = _obs_seq(running)
        episode_id, wall0 = _start(running, task, seed, {})
        report = wait_for_report(running.session, running.cell, episode_id, EPISODE_TIMEOUT_S)
        wall1 = next((t for t, b in tap.of("report", since=wall0)
                      if codec.decode(b, EpisodeReport).episode_id == episode_id), time.perf_counter())
        frames = tap.of("obs", since=wall0, until=wall1)
        observations = len(frames) if watch_cameras else _obs_seq(running) - seq0
    wall, robot = wall1 - wall0, report.duration_s
    images = sorted({f"{i.camera} {i.width}x{i.height}" for i in codec.decode(frames[0][1], Observation).images}) \
        if frames else []
    return {"task": task, "seed": seed, "final_success": report.final_success, "robot_s": round(robot, 2),
            "wall_s": round(wall, 2), "realtime_factor": round(robot / wall, 2),
            "observations": observations, "observations_per_robot_s": round(observations / robot, 2),
            "obs_hz_configured": obs_hz, **({"images": images} if watch_cameras else {}),
            "target_realtime_factor": 6.0}


def _obs_seq(running: _Running) -> int:
    """Observations the bridge has published so far (its status, over the bus)."""
    status = query(running.session, running.cell.keys.service_status("robot_bridge"), StatusQuery(),
                   ServiceStatus, 5.0)
    return int(status.extra["obs_seq"])


# --- drop monitor --------------------------------------------------------------------------------


def drop_latency(trials: int = 8) -> dict:
    """Knock-out -> drop event on the robot clock over ``trials`` knock-out episodes (RAM and CPU in
    turn), and the monitor's wall-clock period (see the module doc)."""
    dt = bench_cell("fast").section("robot_bridge", BridgeConfig).core.dt
    config = bench_cell("fast", truth_hz=1.0 / dt)
    latencies, after_contact_lost, events = [], [], []
    with _cell(config, {"truth": "sim_truth", "drop": "event_drop"}) as (running, tap):
        for trial in tqdm(range(trials), desc="drop latency", unit="episode", leave=False):
            task = ("ram", "cpu")[trial % 2]
            tap.clear()
            drop = _knocked_out(running, tap, task, trial)
            if drop is None:
                events.append({"task": task, "seed": trial, "drop": None})
                continue
            truths = [codec.decode(b, GroundTruth) for _, b in tap.of("truth")]
            knock_out, contact_lost, held_accel = knock_out_times(truths, drop)
            latency = None if knock_out is None else _r((drop.t - knock_out) * 1e3)
            after_contact = None if contact_lost is None else _r((drop.t - contact_lost) * 1e3)
            if latency is not None:
                latencies.append(latency)
            if after_contact is not None:
                after_contact_lost.append(after_contact)
            events.append({"task": task, "seed": trial, "reason": drop.reason, "knock_out_to_event_ms": latency,
                           "contact_lost_to_event_ms": after_contact, "held_accel_max": held_accel})
    return {"trials": trials, "knock_out_accel": KNOCK_OUT_ACCEL, "knock_out_to_event_ms": _stats(latencies),
            "contact_lost_to_event_ms": _stats(after_contact_lost),
            "events": events, "monitor_period_ms": _monitor_period(), "target_p99_ms": 25.0}


def _knocked_out(running: LocalCell, tap: _Tap, task: str, seed: int) -> DropEvent | None:
    """Run a knock-out episode up to its drop event, then abort it (the recovery is not measured)."""
    episode_id, _ = _start(running, task, seed, KNOCK_OUT)
    found = tap.first("drop", EPISODE_TIMEOUT_S)
    query(running.session, running.cell.keys.supervisor_ctl, ControlRequest(command="abort"), ControlReply, 5.0)
    wait_for_report(running.session, running.cell, episode_id, 120.0)
    return None if found is None else codec.decode(found[1], DropEvent)


def _since_reset(messages: list) -> list:
    """The messages of the current robot clock, in publication order (``seq``; callbacks may deliver a
    few out of order): the last run whose time only grows (a reset restarts the clock)."""
    messages = sorted(messages, key=lambda m: m.seq)
    start = 0
    for i in range(1, len(messages)):
        if messages[i].t < messages[i - 1].t:
            start = i
    return messages[start:]


def knock_out_times(truths: list[GroundTruth], drop: DropEvent) -> tuple[float | None, float | None, float | None]:
    """Robot times of the knock-out before ``drop`` and of the pads' last contact with the part after it
    (the first truth step with ``component_held`` false; None if not found), and the held part's highest
    acceleration (m/s^2) in the search window before the knock-out (all of the window if none was found)."""
    truths = [m for m in _since_reset(truths) if drop.t - SEARCH_S <= m.t <= drop.t + 1e-9]
    if len(truths) < 3:
        return None, None, None
    t = np.array([m.t for m in truths])
    position = np.array([m.component_pose[:3] for m in truths])
    held = np.array([m.flags.get("component_held", False) for m in truths])
    # acceleration at each inner step, from its neighbours (one physics step apart: truth every step)
    accel = np.linalg.norm(position[2:] - 2 * position[1:-1] + position[:-2], axis=1) / np.diff(t[:-1]) / np.diff(t[1:])
    held = held[1:-1]
    hard = np.flatnonzero(accel > KNOCK_OUT_ACCEL)
    k = int(hard[-1]) if hard.size else len(accel)
    for i in reversed(hard[:-1]):  # back through the last stretch of hard steps (the poke may ease briefly)
        if t[k + 1] - t[i + 1] > QUIET_S:
            break
        k = int(i)
    before = accel[:k][held[:k]]
    found = hard.size > 0 and bool(held[k])
    lost = np.flatnonzero(~held[k:])
    contact_lost = float(t[k + 1 + lost[0]]) if found and lost.size else None
    return (float(t[k + 1]) if found else None), contact_lost, (_r(before.max()) if before.size else None)


def _monitor_period() -> dict:
    """Wall-clock period of the drop monitor's checks while armed, in realtime pacing, from one RAM
    knock-out episode: the bridge times them itself (``drop_monitor_period_ms`` in its status)."""
    config = bench_cell("realtime")
    core = config.section("robot_bridge", BridgeConfig).core
    monitor_s = max(1, round(1.0 / (core.drop_monitor_hz * core.dt))) * core.dt  # whole steps, as the bridge ticks it
    with _cell(config, {"drop": "event_drop"}) as (running, tap):
        drop = _knocked_out(running, tap, "ram", 0)
        status = query(running.session, config.keys.service_status("robot_bridge"), StatusQuery(), ServiceStatus, 5.0)
    period = status.extra.get("drop_monitor_period_ms")
    return {"episodes": 1, "detected": int(drop is not None), "configured": _r(monitor_s * 1e3),
            **({"checks": period["n"] + 1, **{k: period[k] for k in ("p50", "p90", "p99", "max")}} if period else {})}


def _stats(samples: list[float]) -> dict:
    if not samples:
        return {"n": 0}
    x = np.asarray(samples)
    return {"n": int(x.size), "p50": _r(np.percentile(x, 50)), "p99": _r(np.percentile(x, 99)), "max": _r(x.max())}


def _r(x) -> float:
    return round(float(x), 2)
