"""``selfvla bench sim``: how fast the simulated cell runs with its cameras, and how quickly the drop
monitor reports a slip. Both drive the bridge core (executor, IK, physics) through the scripted
reference skill; they print numbers and are not timed tests."""

from __future__ import annotations

import time

import numpy as np
from tqdm import tqdm

from schemas.messages import Mode, ModeAnnouncement, PathCommand, PathWaypoint
from services.robot_bridge.core import BridgeCore, CoreConfig
from services.robot_bridge.motion import MotionLimits
from services.robot_bridge.service import reset_sim


def _core(task: str, seed: int, obs_hz: float):
    from services.robot_bridge.sim.cell import SimCell
    from services.robot_bridge.sim.config import SimConfig

    sim = SimCell(SimConfig())
    reset_sim(sim, task, "test", seed)
    core = BridgeCore(CoreConfig(obs_hz=obs_hz), sim, MotionLimits())
    core.update_mode(ModeAnnouncement(mode=Mode.SKILL, epoch=1, controller="skills", t=0.0))
    return sim, core


def _reference_path(sim, until: int | None = None) -> PathCommand:
    """Approach the pre-grasp pose, then the task's reference skill (up to waypoint ``until``)."""
    start = sim.pregrasp_pose()
    skill = sim.task.reference_skill(sim.placement)
    waypoints = [PathWaypoint(pose=list(map(float, start)), speed=0.25, accel=1.0, blend=0.0)]
    for w in skill.as_dicts()[:until]:
        waypoints.append(PathWaypoint(pose=list(map(float, w["pose"])), speed=w["speed"], accel=w["accel"],
                                      blend=w["blend"], gripper=w["gripper"]))
    return PathCommand(source="skills", epoch=1, path_id="bench", waypoints=waypoints)


def _run_path(core: BridgeCore, on_step=None, max_steps: int = 100_000) -> None:
    for _ in range(max_steps):
        out = core.step()
        if on_step is not None:
            on_step(out)
        if any(p.state != "running" for p in out.progress):
            return


def speed(size: int = 128, policy_hz: float = 10.0) -> dict:
    """Real-time factor in fast pacing over a whole CPU reference skill, both cameras rendered at the
    policy rate the way the bridge renders them (captured on the simulation thread, rasterised on the
    render thread). ``render_blocked_s``: time the simulation thread spent capturing scenes or waiting
    for the render thread."""
    sim, core = _core("cpu", 0, policy_hz)
    blocked_s, frames = 0.0, 0

    def render(out):
        nonlocal blocked_s, frames
        r0 = time.perf_counter()
        if out.obs_due:
            sim.render_async(None, size, size)
        frames += len(sim.rendered())
        blocked_s += time.perf_counter() - r0

    sim.render_async(None, size, size)  # start the render thread (its GL context) before the clock
    sim.rendered(wait=True)
    core.path(_reference_path(sim))
    t_sim, t0 = sim.time, time.perf_counter()
    _run_path(core, render)
    frames += len(sim.rendered(wait=True))
    wall, simulated = time.perf_counter() - t0, sim.time - t_sim
    sim.close()
    return {"sim_s": round(simulated, 2), "wall_s": round(wall, 2), "realtime_factor": round(simulated / wall, 2),
            "render_blocked_s": round(blocked_s, 2), "frames": frames, "cameras": 2, "image": f"{size}x{size}",
            "policy_hz": policy_hz, "target_realtime_factor": 5.0}


SLIP_MM = 0.5  # the component has slipped once it moved this far relative to the TCP


def drop_latency(trials: int = 8) -> dict:
    """Sim time from the slip (ground truth: the component moved SLIP_MM relative to the fingers) to the
    drop event, RAM module and CPU in turn, then the wall-clock period of the 50 Hz monitor with the
    bridge paced in real time."""
    latencies = []
    for trial in tqdm(range(trials), desc="drop latency", unit="trial", leave=False):
        sim, core = _extracted(("ram", "cpu")[trial % 2], trial)
        grip = _component_in_tcp(sim)
        core.monitor.arm(sim.gripper_width())
        sim.knock_out()
        slip_t = None
        for _ in range(int(2.0 / core.config.dt)):
            out = core.step()
            if slip_t is None and np.linalg.norm(_component_in_tcp(sim) - grip) * 1e3 > SLIP_MM:
                slip_t = sim.time
            if out.drop is not None:
                latencies.append((out.drop.t - (slip_t if slip_t is not None else out.drop.t)) * 1e3)
                break
        sim.close()
    lat = np.array(latencies or [np.nan])
    return {"trials": trials, "detected": len(latencies),
            "slip_to_event_ms": {"p50": _r(np.nanpercentile(lat, 50)), "p99": _r(np.nanpercentile(lat, 99)),
                                 "max": _r(np.nanmax(lat))},
            "monitor_period_ms": _monitor_period(), "target_p99_ms": 25.0}


def _extracted(task: str, seed: int):
    """The component extracted and lifted by the task's reference skill, held in the gripper."""
    sim, core = _core(task, seed, 30.0)
    place_start = sim.task.reference_skill(sim.placement).place_start
    core.path(_reference_path(sim, until=place_start))
    _run_path(core)
    return sim, core


def _component_in_tcp(sim) -> np.ndarray:
    """The component's position in the TCP frame (3,)."""
    from geometry import pose as P

    return P.relative(sim.tcp_pose(), np.asarray(sim.truth()["component_pose"]))[:3]


def _monitor_period(seconds: float = 3.0) -> dict:
    """Wall-clock period of the drop monitor with the bridge core paced in real time, monitor armed."""
    sim, core = _extracted("ram", 0)
    core.monitor.arm(sim.gripper_width())
    ticks, t0 = [], time.perf_counter()
    for i in range(int(seconds / core.config.dt)):
        core.step()
        if core.monitor_ticked:
            ticks.append(time.perf_counter())
        spare = t0 + (i + 1) * core.config.dt - time.perf_counter()
        if spare > 0:
            time.sleep(spare)
    sim.close()
    periods = np.diff(ticks) * 1e3
    return {"mean": _r(periods.mean()), "std": _r(periods.std()), "p99": _r(np.percentile(periods, 99)),
            "configured": _r(core.monitor_period_s * 1e3)}


def _r(x) -> float:
    return round(float(x), 2)
