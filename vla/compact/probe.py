"""``selfvla bench policy``: a planner checkpoint's inference latency and where it stops, in process.

Approaches on held-out placements drive the simulated cell's bridge core directly (no bus: this
measures the policy, not the wiring), with observations rendered and JPEG-encoded as the bridge
publishes them. Ground truth is read only to score the stop pose, never handed to the policy."""

from __future__ import annotations

import time

import numpy as np
from tqdm import tqdm

from schemas.messages import Mode, ModeAnnouncement, Observation, ServoChunk
from services.robot_bridge.core import CommandRefused
from services.robot_bridge.service import BridgeConfig, camera_images
from services.robot_bridge.sim import placements
from services.supervisor.report import in_pregrasp_region
from vla.backends.scripted_motion import error
from vla.backends.torch_policy import TorchBackend
from vla.checkpoints import resolve_checkpoint
from vla.data.recorder import INSTRUCTIONS, EpisodeRecorder, RecordConfig
from vla.runtime import ChunkRunner, RuntimeConfig


def _percentiles(x) -> dict:
    x = np.asarray(x, dtype=float)
    if len(x) == 0:
        return {}
    return {"p50": round(float(np.percentile(x, 50)), 3), "p90": round(float(np.percentile(x, 90)), 3),
            "max": round(float(x.max()), 3)}


def approach_probe(checkpoint: str, task: str, trials: int, seed: int, split: str = "test", max_time_s: float = 25.0,
                   progress: bool = True, stop_probability: float = 0.5, execute_steps: int | None = None) -> dict:
    backend = TorchBackend(resolve_checkpoint(checkpoint), "planner", None, stop_probability=stop_probability)
    runner = ChunkRunner(backend, RuntimeConfig(rate_hz=backend.policy.checkpoint.hz,
                                                execute_steps=execute_steps or backend.chunk_steps))
    cams = BridgeConfig().cameras
    rec = EpisodeRecorder(RecordConfig(fps=backend.policy.checkpoint.hz))
    cell, core = rec.cell, rec.core
    rng = np.random.default_rng(seed)
    rows, latencies, refused = [], [], 0
    try:
        for s in tqdm(rng.choice(2**31 - 1, size=trials, replace=False), desc=f"approach {task}", unit="ep",
                      disable=not progress):
            cell.reset(task, placements.sample(split, int(s)))
            core.reset_robot()
            epoch = core.authority.epoch + 1
            core.update_mode(ModeAnnouncement(mode=Mode.PLANNER, epoch=epoch, controller="planner", t=cell.time))
            runner.start(task, INSTRUCTIONS[task], cell.time)
            t0, seq, stopped, next_t = cell.time, 0, False, cell.time
            while cell.time - t0 < max_time_s:
                core.step()
                if cell.time + 1e-6 < next_t and core.moving:
                    continue
                seq += 1
                obs = Observation(t=cell.time, seq=seq, state=core.state(), images=camera_images(cell, cams))
                start = time.perf_counter()
                decision = runner.act(obs)
                latencies.append((time.perf_counter() - start) * 1000.0)
                if decision.stop:
                    stopped = True
                    break
                if decision.steps is not None:
                    next_t = cell.time + len(decision.steps) * runner.step_dt
                    try:
                        core.servo(ServoChunk(source="planner", epoch=epoch, obs_seq=seq, dt=runner.step_dt,
                                              steps=decision.steps.tolist()))
                    except CommandRefused:
                        refused += 1
            tcp, target = cell.tcp_pose(), np.asarray(cell.pregrasp_pose())
            pos, rot = error(tcp, target)
            tol = cell.task.tolerance
            # the episode report's region (horizontal distance, height, angle): what `selfvla eval` counts
            region = in_pregrasp_region(tcp, target, tol.position_mm / 1000.0, np.deg2rad(tol.yaw_deg))
            rows.append({"seed": int(s), "stopped": stopped, "error_mm": round(pos * 1000, 2),
                         "horizontal_mm": round(float(np.linalg.norm(tcp[:2] - target[:2])) * 1000, 2),
                         "error_deg": round(float(np.rad2deg(rot)), 2), "time_s": round(cell.time - t0, 2),
                         "in_region": bool(stopped and region)})
    finally:
        rec.close()
    stops = [r for r in rows if r["stopped"]]
    return {"checkpoint": checkpoint, "task": task, "split": split, "stop_probability": stop_probability,
            "execute_steps": runner.config.execute_steps, "trials": trials, "stopped": len(stops),
            "in_region": sum(r["in_region"] for r in rows),
            "tolerance": {"mm": cell.task.tolerance.position_mm, "deg": cell.task.tolerance.yaw_deg},
            "error_mm": _percentiles([r["error_mm"] for r in stops]),
            "error_deg": _percentiles([r["error_deg"] for r in stops]),
            "inference_ms": _percentiles(latencies), "refused_chunks": refused, "clamped_steps": runner.clamped_steps,
            "episodes": rows}

