"""``selfvla bench sim``: how fast the simulated cell runs with cameras, and how quickly the drop
monitor reports a slip. Numbers, not a timed test."""

from __future__ import annotations

import time

import numpy as np
from tqdm import tqdm

from services.robot_bridge.core import BridgeCore, CoreConfig
from services.robot_bridge.motion import MotionLimits
from services.robot_bridge.service import _reset_sim


def _new_core(task: str, seed: int, obs_hz: float):
    from services.robot_bridge.sim.cell import SimCell
    from services.robot_bridge.sim.config import SimConfig

    sim = SimCell(SimConfig())
    _reset_sim(sim, task, "test", seed)
    return sim, BridgeCore(CoreConfig(obs_hz=obs_hz), sim, MotionLimits())


def speed(sim_seconds: float = 10.0, size: int = 128, policy_hz: float = 10.0) -> dict:
    """Real-time factor in fast pacing with both cameras rendered at the policy rate."""
    sim, core = _new_core("cpu", 0, policy_hz)
    steps = int(sim_seconds / core.config.dt)
    render_s = 0.0
    t0 = time.perf_counter()
    for _ in tqdm(range(steps), desc="bench sim", unit="step", leave=False):
        out = core.step()
        if out.obs_due:
            r0 = time.perf_counter()
            for cam in ("wrist", "side"):
                sim.render(cam, size, size)
            render_s += time.perf_counter() - r0
    wall = time.perf_counter() - t0
    return {"sim_s": sim_seconds, "wall_s": round(wall, 3), "realtime_factor": round(sim_seconds / wall, 2),
            "render_share": round(render_s / wall, 3), "image": f"{size}x{size}", "policy_hz": policy_hz,
            "target_realtime_factor": 5.0}


def drop_latency(trials: int = 10) -> dict:
    """Sim time from the slip (the component leaves the fingers, ground truth) to the drop event, and
    the wall-clock period of the 50 Hz monitor when paced in real time."""
    from services.robot_bridge.sim import reference

    latencies, periods = [], []
    for trial in tqdm(range(trials), desc="drop latency", leave=False):
        sim, core = _new_core("ram", trial, 30.0)
        held_at = reference.grasp_and_lift(sim, core)
        core.monitor.arm(sim.time, sim.gripper_width(), sim.object_detected())
        sim.knock_out()
        slip_t, event_t = None, None
        wall_prev = None
        for _ in range(int(2.0 / core.config.dt)):
            step_start = time.perf_counter()
            out = core.step()
            if slip_t is None and not sim.truth()["component_held"]:
                slip_t = sim.time
            if core._step_count % core._monitor_every == 0:
                if wall_prev is not None:
                    periods.append(step_start - wall_prev)
                wall_prev = step_start
            if out.drop is not None:
                event_t = out.drop.t
                break
            spare = core.config.dt - (time.perf_counter() - step_start)
            if spare > 0:
                time.sleep(spare)  # real-time pacing, as the bridge runs on a robot
        if slip_t is not None and event_t is not None:
            latencies.append((event_t - slip_t) * 1e3)
    lat = np.array(latencies) if latencies else np.array([np.nan])
    per = np.array(periods) * 1e3 if periods else np.array([np.nan])
    return {"trials": trials, "detected": len(latencies),
            "latency_ms": {"p50": round(float(np.percentile(lat, 50)), 2), "p99": round(float(np.percentile(lat, 99)), 2)},
            "monitor_period_ms": {"mean": round(float(np.mean(per)), 3), "std": round(float(np.std(per)), 3),
                                  "p99": round(float(np.percentile(per, 99)), 3)},
            "target_latency_p99_ms": 25.0}
