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
* :func:`drop_latency`: episodes with a failure of the carry drawn from each trial's seed as the
  evaluation draws it (``selfvla eval --knock-out --knock-out-phase any``: pushes of drawn direction,
  speed and force in the lift, transport or descent, slips in the lift), RAM and CPU on the same held-out
  trials, each aborted once its drop event is in. A failure that loses nothing ends the episode with no
  event (counted). What is on the bus: the drop event (``robot/events/drop``, stamped with the robot
  time of the monitor tick that fired) and the ground truth (``sim/truth``), published for these
  episodes every control period (``robot_bridge.truth_hz`` set to the control rate; at its default
  10 Hz it could not time a latency of a few monitor periods). From the truth's flags:
  ``component_perturbed`` (the failure's first step) and ``component_touched`` (a pad still touches
  the part). Two latencies on the robot clock: ``failure_to_event_ms``, from the failure to the event,
  which includes the part's own time in the fingers (a push that wedges the pads open, a part rattling
  between them, a slow slip); and ``part_out_to_event_ms``, from the first step at which no pad touches
  the part any more (the last such stretch before the event) to the event: the monitor's latency, the
  fingers' closing on the emptied grip and the 50 Hz tick. No reading a 2F-85 gives can show a lost part
  earlier: while a pad touches it, the fingers cannot close. An event that came while a pad still
  touched the part (the fingers already closing past it) is counted as ``before_part_out``.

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
    RobotState,
    ServiceStatus,
    StatusQuery,
)
from selfvla.bus_client import query, tool_session
from selfvla.ctl import start_episode, wait_for_report
from selfvla.evaluate import trial_seeds
from selfvla.local_cell import LocalCell, local_cell
from selfvla.procman import scratch_cell
from services.common.config import CellConfig, load_config
from services.robot_bridge.drop_monitor import DropMonitor, DropMonitorConfig
from services.robot_bridge.service import BridgeConfig

EPISODE_TIMEOUT_S = 900.0  # wall seconds an episode (or a knock-out) may take
DROP_SEED = 12  # the drawn failures' trials: those of ``selfvla bench corrector --seed 12``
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


def drop_latency(trials: int = 20, seed: int = DROP_SEED) -> dict:
    """Drawn failure -> drop event on the robot clock over ``trials`` held-out episodes per task, and the
    monitor's wall-clock period (see the module doc)."""
    core = bench_cell("fast").section("robot_bridge", BridgeConfig).core
    monitor = core.drop_monitor()
    config = bench_cell("fast", truth_hz=1.0 / core.dt, core={"state_hz": 1.0 / core.dt})
    runs = [(task, s) for task in ("ram", "cpu") for s in trial_seeds(seed, trials)]
    events = []
    keys = {"truth": "sim_truth", "state": "robot_state", "drop": "event_drop", "report": "supervisor_status"}
    with _cell(config, keys) as (running, tap):
        for task, trial_seed in tqdm(runs, desc="drop latency", unit="episode", leave=False):
            tap.clear()
            drop = _failed_carry(running, tap, task, trial_seed)
            row = {"task": task, "seed": trial_seed}
            if isinstance(drop, EpisodeReport):
                events.append({**row, "drop": None, "final_success": drop.final_success, "category": drop.category})
                continue
            truths = [codec.decode(b, GroundTruth) for _, b in tap.of("truth")]
            failed_at, part_out = drop_times(truths, drop)
            states = [codec.decode(b, RobotState) for _, b in tap.of("state")]
            shown = None if failed_at is None else echo_shows_drop(states, drop, failed_at, monitor)
            events.append({**row, "drop": drop.reason, "failure_to_event_ms": _ms(drop.t, failed_at),
                           "part_out_to_event_ms": _ms(drop.t, part_out), "echo_to_event_ms": _ms(drop.t, shown)})
    dropped = [e for e in events if e["drop"]]
    kept = [e["final_success"] for e in events if e["drop"] is None]

    def latency(name: str) -> dict:
        return _stats([e[name] for e in dropped if e[name] is not None])

    return {"trials": len(runs), "seed": seed, "knock_out": "any", "drops": len(dropped),
            "no_drop": {"final_success": sum(kept), "not_final_success": len(kept) - sum(kept)},
            "part_out_to_event_ms": latency("part_out_to_event_ms"),
            "before_part_out": sum(1 for e in dropped if e["part_out_to_event_ms"] is None),
            "failure_to_event_ms": latency("failure_to_event_ms"), "echo_to_event_ms": latency("echo_to_event_ms"),
            "bound_ms": _r((monitor.period + core.dt) * 1e3),
            "events": events, "monitor_period_ms": _monitor_period(), "target_p99_ms": 25.0}


def _failed_carry(running: LocalCell, tap: _Tap, task: str, seed: int) -> DropEvent | EpisodeReport:
    """Run an episode with a drawn failure of the carry up to its drop event, then abort it (the recovery
    is not measured); its report when it ended without one."""
    episode_id, _ = _start(running, task, seed, {"knock_out": "any", "split": "test"})
    deadline = time.monotonic() + EPISODE_TIMEOUT_S
    while time.monotonic() < deadline:
        found = tap.first("drop", 0.25)
        if found is not None:
            drop = codec.decode(found[1], DropEvent)
            query(running.session, running.cell.keys.supervisor_ctl, ControlRequest(command="abort"), ControlReply, 5.0)
            wait_for_report(running.session, running.cell, episode_id, 120.0)
            return drop
        for _, payload in tap.of("report"):
            report = codec.decode(payload, EpisodeReport)
            if report.episode_id == episode_id:
                return report
    raise RuntimeError(f"episode {episode_id} neither dropped its part nor reported in {EPISODE_TIMEOUT_S:.0f} s")


def _knocked_out(running: LocalCell, tap: _Tap, task: str, seed: int) -> DropEvent | None:
    """Run an episode with the fixed knock-out of the transport up to its drop event, then abort it."""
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


def drop_times(truths: list[GroundTruth], drop: DropEvent) -> tuple[float | None, float | None]:
    """Robot times of the failure before ``drop`` (the first truth step with ``component_perturbed``) and
    of the part leaving the fingers (the first step of the last stretch without ``component_touched``
    up to the event); None where not found, and for the part when a pad still touched it at the event."""
    truths = [m for m in _since_reset(truths) if m.t <= drop.t + 1e-9]
    failed = [m.t for m in truths if m.flags.get("component_perturbed", False)]
    if not failed:
        return None, None
    after = [m for m in truths if m.t >= failed[0]]
    touched = [i for i, m in enumerate(after) if m.flags.get("component_touched", True)]
    last = touched[-1] if touched else -1
    part_out = after[last + 1].t if last + 1 < len(after) else None
    return failed[0], part_out


def echo_shows_drop(states: list[RobotState], drop: DropEvent, since: float,
                    monitor: DropMonitorConfig) -> float | None:
    """Robot time of the first state (one per control period) after ``since`` on whose gripper echo the
    drop monitor's rule holds: the bridge's monitor itself, armed with the event's held width and ticked
    at every state instead of its 50 Hz. None if none up to the event."""
    replay = DropMonitor(monitor)
    replay.arm(drop.width_at_arm)
    for s in _since_reset(states):
        if since <= s.t <= drop.t + 1e-9 and replay.update(s.t, s.gripper_width, s.object_detected) is not None:
            return s.t
    return None


def _ms(t: float, since: float | None) -> float | None:
    return None if since is None else _r((t - since) * 1e3)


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
