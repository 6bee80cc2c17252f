"""``selfvla bench policy``: a planner checkpoint on held-out placements, as an evaluation that stops
after the approach: the live services on an in-process cell (the checkpoint in the planner service,
fast pacing), each episode ended at the planner's stop token (episode option ``stop_after``). Where it
stopped comes from the supervisor's report (judged against ground truth by the evaluation, never
shown to the policy); the inference time per chunk from the planner service's status.

``selfvla bench policy --infer-only`` (:func:`infer_only`): the backend's ``infer()`` alone, on observations
rendered and encoded the way the bridge publishes them, timed per chunk with each inference engine
(``torch``: the module as trained; ``onnxruntime``: the folded graph), one inference thread, no cell
around it. Run it under ``taskset -c 1`` for a one-core figure."""

from __future__ import annotations

import contextlib
import os
import time

import numpy as np
from tqdm import tqdm

from schemas.messages import EpisodeOptions
from selfvla.bus_client import cell_status
from selfvla.evaluate import run_episode, run_on_cells, trial_row, trial_seeds
from selfvla.local_cell import local_cell
from services.common.config import load_config
from services.common.service import percentiles


def _stats(values) -> dict:
    return percentiles(values) or {}


def probe_cell(checkpoint: str, stop_probability: float = 0.5, execute_steps: int | None = None,
               planner: dict | None = None, bridge: dict | None = None):
    """The in-process cell of the probe: the learned planner, fast pacing. ``planner``: settings of the
    planner section over the torch backend's (e.g. ``{"backend": "openpi", "openpi": {...}}`` for the
    same checkpoint behind `selfvla serve-policy`); ``bridge``: of the bridge's."""
    from vla.checkpoints import resolve_checkpoint
    from vla.compact.checkpoint import Checkpoint

    hz = Checkpoint.load(resolve_checkpoint(checkpoint)).hz
    runtime = {"rate_hz": float(hz), **({"execute_steps": execute_steps} if execute_steps else {})}
    section = {"backend": "torch", "checkpoint": checkpoint, "runtime": runtime,
               "stop_probability": stop_probability, **(planner or {})}
    return load_config(None).with_overrides({"services": {
        "robot_bridge": {"pacing": "fast", **(bridge or {})}, "planner": section,
        "supervisor": {"planner_backend": section["backend"]}}})


def probe_episodes(cell, task: str, options: EpisodeOptions, seeds: list[int], cells: int, make_row,
                   desc: str, progress: bool = True, row_status: bool = False) -> tuple[list[dict], list[dict], float]:
    """SELF-VLA episodes of ``task`` on ``cells`` in-process cells of ``cell``, one per placement seed:
    their rows (``make_row(seed, report, refusal)``, in seed order; ``row_status``: with ``status=`` the
    cell's status right after the episode), each cell's status when it is done, and the wall time."""
    statuses: list[dict] = []

    def run(session, running_cell, placement_seed):
        outcome = run_episode(session, running_cell, task, "selfvla", placement_seed, options, 900.0)
        if row_status:
            return make_row(placement_seed, *outcome, status=cell_status(session, running_cell))
        return make_row(placement_seed, *outcome)

    @contextlib.contextmanager
    def open_cell(_index: int):
        with local_cell(cell) as running:
            yield running.session, running.cell

    with tqdm(total=len(seeds), desc=desc, unit="ep", disable=not progress) as bar:
        by_seed, wall = run_on_cells(cells, open_cell, seeds, run, bar,
                                     after_cell=lambda session, c: statuses.append(cell_status(session, c)))
    return [by_seed[s] for s in seeds], statuses, wall


def approach_probe(checkpoint: str, task: str, trials: int, seed: int, split: str = "test", progress: bool = True,
                   stop_probability: float = 0.5, execute_steps: int | None = None, cells: int = 1,
                   planner: dict | None = None, bridge: dict | None = None) -> dict:
    cell = probe_cell(checkpoint, stop_probability, execute_steps, planner, bridge)
    options = EpisodeOptions(split=split, stop_after="approach")
    rows, statuses, wall = probe_episodes(cell, task, options, trial_seeds(seed, trials), cells, trial_row,
                                          f"approach {task}", progress)
    stops = [r for r in rows if "stop_error" in r]
    planner = [s["services"]["planner"].get("extra", {}) for s in statuses]
    bridge = [s["services"]["robot_bridge"] for s in statuses]
    return {"checkpoint": checkpoint, "task": task, "split": split, "stop_probability": stop_probability,
            "trials": trials, "stopped": len(stops), "in_region": sum(bool(r["approaching"]) for r in rows),
            "error_mm": _stats([r["stop_error"]["distance_mm"] for r in stops]),
            "horizontal_mm": _stats([r["stop_error"]["horizontal_mm"] for r in stops]),
            "error_deg": _stats([r["stop_error"]["angle_deg"] for r in stops]),
            "inference_ms": [p.get("inference_ms") for p in planner],
            "clamped_steps": sum(p.get("clamped_steps", 0) for p in planner),
            "refused_commands": sum(b.get("rejected") or 0 for b in bridge), "wall_s": round(wall, 1),
            "chunks_accepted": sum(b.get("extra", {}).get("accepted", 0) for b in bridge),
            "policy_waits_timed_out": sum(b.get("extra", {}).get("policy_waits_timed_out", 0) for b in bridge),
            "episodes": rows}


def _observations(task: str, placements_n: int, seed: int, split: str):
    """Observations as the bridge publishes them (both cameras at their published size, JPEG at its
    quality), of ``placements_n`` placements with the TCP at home, on the way and at the pre-grasp pose."""
    from schemas.examples import robot_state
    from schemas.messages import Observation
    from services.robot_bridge.sim import placements
    from services.robot_bridge.sim.cell import SimCell
    from services.robot_bridge.sim.observation import CameraConfig, camera_images

    cameras = CameraConfig()
    cell = SimCell()
    out = []
    try:
        for i in range(placements_n):
            cell.reset(task, placements.sample(split, seed * 1000 + i))
            home, goal = cell.tcp_pose(), cell.pregrasp_pose()
            for share in (0.0, 0.6, 1.0):
                target = home.copy()
                target[:3] = home[:3] + share * (goal[:3] - home[:3])
                if share == 1.0:
                    target[3:] = goal[3:]
                cell.set_tcp_target(target, jump=True)
                cell.step(1500)
                state = robot_state().model_copy(update={"tcp_pose": cell.tcp_pose().tolist(),
                                                         "gripper_width": cell.gripper_width()})
                out.append(Observation(t=cell.time, seq=len(out), state=state, images=camera_images(cell, cameras)))
    finally:
        cell.close()
    return out


def _ms(values) -> dict:
    x = np.asarray(values, dtype=float)
    return {"p50": round(float(np.percentile(x, 50)), 3), "p99": round(float(np.percentile(x, 99)), 3),
            "max": round(float(x.max()), 3)}


def infer_only(checkpoint: str, task: str = "ram", iterations: int = 500, seed: int = 0, split: str = "test",
               engines: tuple[str, ...] = ("torch", "onnxruntime"), threads: int = 1) -> dict:
    """Per-chunk time of ``TorchBackend.infer()`` (JPEG decode of both cameras, crop and resize, network,
    decoding of the chunk), and of its two parts, for each engine; the largest difference between the
    engines' chunks on the same observations."""
    from schemas.messages import INSTRUCTIONS
    from vla.backends.torch_policy import TorchBackend
    from vla.checkpoints import resolve_checkpoint

    path = resolve_checkpoint(checkpoint)
    observations = _observations(task, 4, seed, split)
    result: dict = {"checkpoint": checkpoint, "task": task, "observations": len(observations),
                    "iterations": iterations, "threads": threads, "cpus": len(os.sched_getaffinity(0)),
                    "load_before": [round(x, 2) for x in os.getloadavg()]}
    chunks: dict[str, list[np.ndarray]] = {}
    for engine in engines:
        backend = TorchBackend(path, "planner", None, threads=threads, engine=engine)
        backend.reset(task, INSTRUCTIONS[task])
        policy = backend.policy
        chunks[engine] = [backend.infer(o) for o in observations]
        times: dict[str, list[float]] = {"infer": [], "views": [], "network": []}
        for k in range(iterations):
            obs = observations[k % len(observations)]
            t0 = time.perf_counter()
            backend.infer(obs)
            t1 = time.perf_counter()
            views = backend.images(obs)
            t2 = time.perf_counter()
            policy.act(views, np.asarray(obs.state.tcp_pose), obs.state.gripper_width)
            t3 = time.perf_counter()
            times["infer"].append((t1 - t0) * 1e3)
            times["views"].append((t2 - t1) * 1e3)
            times["network"].append((t3 - t2) * 1e3)
        result[engine] = {f"{name}_ms": _ms(v) for name, v in times.items()}
    if len(chunks) > 1:
        first, *others = chunks.values()
        result["max_chunk_difference"] = max(
            float(np.max(np.abs(a - b))) if a.shape == b.shape else float("inf")
            for other in others for a, b in zip(first, other, strict=True))
    result["load_after"] = [round(x, 2) for x in os.getloadavg()]
    return result
