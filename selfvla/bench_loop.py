"""``selfvla bench loop``: reaction times of the SELF-VLA loop across real processes, in real-time pacing.

Observation -> chunk is measured by the bridge itself (its status: from publishing an observation to the
arrival of the first servo chunk that answers it), with a planner that computes nothing (the ``zero``
backend) and with the shipped learned one. Stop token -> first skill path command and drop event -> first
corrector servo command are measured at a tool attached to the cell's router (every message reaches it
over the same path). openpi's own websocket transport is the yardstick, measured in the same run twice:
back to back (both processes kept busy, the wire at its fastest) and paced like the cell's observations
(one trip per 30 Hz period, each starting from idle, as each observation reaches a policy service that
has waited for it; on this kind of machine an idle core's wake-up is most of such a trip)."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
from tqdm import tqdm

from schemas import codec
from schemas.messages import ControlReply, ControlRequest, ServiceStatus, ServoChunk, StatusQuery
from selfvla.bus_client import CellUnreachable, query, tool_session
from selfvla.ctl import start_episode, wait_for_report
from selfvla.procman import scratch_cell
from services.common.config import repo_root
from services.robot_bridge.service import BridgeConfig

OBS_HZ = BridgeConfig().core.obs_hz  # the rate the bridge publishes observations at


class _Clock:
    """Wall-clock arrival of each message of interest. This is a measuring tool, not a service: its
    callbacks only stamp and append (no blocking work), so the stamps are arrival times."""

    def __init__(self, session, keys):
        self.arrivals: list[tuple[str, float, bytes]] = []
        names = {keys.planner_stop: "stop", keys.cmd_path: "path", keys.event_drop: "drop", keys.cmd_servo: "servo"}
        self._subs = [session.declare_subscriber(key, self._stamp(name)) for key, name in names.items()]

    def _stamp(self, name: str):
        def on_sample(sample) -> None:
            self.arrivals.append((name, time.perf_counter(), sample.payload.to_bytes()))
        return on_sample

    def drain(self) -> None:
        """Nothing to do: arrivals are stamped as they come."""

    def latencies(self, trigger: str, reaction: str, source: str | None = None,
                  episode_start: str = "stop") -> list[float]:
        """Trigger -> first reaction, never paired across episodes (a planner stop starts the next)."""
        out, pending = [], None
        for kind, t, payload in sorted(self.arrivals, key=lambda a: a[1]):
            if kind == trigger:
                pending = t
            elif kind == episode_start:
                pending = None
            elif kind == reaction and pending is not None:
                if source is None or codec.decode(payload, ServoChunk).source == source:
                    out.append((t - pending) * 1e3)
                    pending = None
        return out


def bench_loop(episodes: int = 4, seconds: float = 20.0, openpi: bool = True) -> dict:
    """Everything in real-time pacing, each on a cell of its own: observation -> chunk at the bridge with
    the zero backend (no policy compute) and with the shipped learned planner; stop token -> first skill
    command and drop -> first corrector command over SELF-VLA episodes (scripted policies, knock-outs in
    the transport); and, with ``openpi``, openpi's websocket transport on the same machine."""
    result: dict = {"obs_to_chunk_ms": {}}
    if openpi:  # first, on a quiet machine: a cell just taken down still has processes exiting
        result["openpi_websocket_round_trip_ms"] = openpi_round_trip()
        result["openpi_websocket_round_trip_paced_ms"] = openpi_round_trip(300, period_s=1.0 / OBS_HZ)
    # the zero backend asked at every 10 Hz step (one executed step a chunk): 10 samples a second
    for name, planner in (("zero_backend", {"backend": "zero", "runtime": {"execute_steps": 1}}),
                          ("planner_10hz", {"backend": "torch", "checkpoint": "planner_10hz",
                                            "runtime": {"rate_hz": 10.0}})):
        result["obs_to_chunk_ms"][name] = _obs_to_chunk(planner, seconds)
    overrides = {"services": {"robot_bridge": {"pacing": "realtime"}}}
    with scratch_cell("benchloop", overrides) as (_procs, cell), tool_session(cell) as session:
        clock = _Clock(session, cell.keys)
        for i in tqdm(range(episodes), desc="bench loop: episodes", unit="episode"):
            reply = start_episode(session, cell, "cpu", seed=10 + i, options={"knock_out": "placement"})
            if reply.ok:
                _wait(session, cell, reply.episode_id, clock)
        result["obs_to_chunk_ms"]["scripted"] = _bridge_extra(session, cell)["obs_to_chunk_ms"]
    stop_to_path = np.array(clock.latencies("stop", "path") or [np.nan])
    drop_to_corrector = np.array(clock.latencies("drop", "servo", source="corrector") or [np.nan])
    result |= {"episodes": episodes,
               "stop_token_to_first_skill_command_ms": _stats(stop_to_path),
               "drop_to_first_corrector_command_ms": _stats(drop_to_corrector),
               "target_stop_to_skill_p99_ms": 30.0}
    if openpi:
        zero = result["obs_to_chunk_ms"]["zero_backend"]
        for ratio, ref in (("zero_backend_p99_over_openpi_p99", "openpi_websocket_round_trip_ms"),
                           ("zero_backend_p99_over_openpi_paced_p99", "openpi_websocket_round_trip_paced_ms")):
            if zero and "p99" in (result[ref] or {}):
                result[ratio] = round(zero["p99"] / result[ref]["p99"], 2)
    return result


def _obs_to_chunk(planner: dict, seconds: float) -> dict | None:
    """The planner phase of one episode for ``seconds`` in real time; the bridge's observation -> chunk
    latencies (from publishing the observation to the chunk that answers it arriving)."""
    overrides = {"services": {"robot_bridge": {"pacing": "realtime"}, "planner": planner,
                              "supervisor": {"planner_backend": planner["backend"]}}}
    with scratch_cell("benchloop", overrides) as (_procs, cell), tool_session(cell) as session:
        reply = start_episode(session, cell, "ram", seed=3, wait_ready_s=60.0)
        if not reply.ok:
            raise CellUnreachable(f"episode refused: {reply.message}")
        for _ in tqdm(range(int(seconds)), desc=f"bench loop: {planner['backend']} planner", unit="s"):
            time.sleep(1.0)
        stats = _bridge_extra(session, cell)["obs_to_chunk_ms"]
        query(session, cell.keys.supervisor_ctl, ControlRequest(command="abort"), ControlReply, 5.0)
    return stats


def _bridge_extra(session, cell) -> dict:
    return query(session, cell.keys.service_status("robot_bridge"), StatusQuery(), ServiceStatus, 5.0).extra


def openpi_python() -> Path:
    """The python of .venv-openpi, which has the real openpi-client and openpi-server (they pin numpy<2,
    so not in .venv); created on first use."""
    venv = repo_root() / ".venv-openpi"
    python = venv / "bin" / "python"
    if not python.exists():
        subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True)
        subprocess.run([str(python), "-m", "pip", "install", "-q", "openpi-client", "openpi-server",
                        "typing_extensions"], check=True, timeout=900)
    return python


def openpi_round_trip(trips: int = 1000, period_s: float = 0.0) -> dict | None:
    """selfvla/openpi_transport.py in .venv-openpi; ``period_s``: a trip every so often, not back to back."""
    script = Path(__file__).with_name("openpi_transport.py")
    done = subprocess.run([str(openpi_python()), str(script), "--trips", str(trips), "--period-s", str(period_s)],
                          capture_output=True, text=True, timeout=600)
    if done.returncode != 0:
        return {"error": done.stderr.strip()[-500:]}
    return json.loads(done.stdout.strip().splitlines()[-1])


def _wait(session, cell, episode_id, clock):
    deadline = time.monotonic() + 600
    while time.monotonic() < deadline:
        clock.drain()
        try:
            return wait_for_report(session, cell, episode_id, timeout_s=0.5)
        except CellUnreachable:  # not finished yet
            continue
    raise TimeoutError(f"episode {episode_id} did not finish")


def _stats(samples: np.ndarray) -> dict:
    return {"n": int(np.isfinite(samples).sum()), "p50": round(float(np.nanpercentile(samples, 50)), 2),
            "p99": round(float(np.nanpercentile(samples, 99)), 2), "max": round(float(np.nanmax(samples)), 2)}
