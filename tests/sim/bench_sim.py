"""Benchmark of the simulated cell (not collected by pytest). Run:

    MUJOCO_GL=egl .venv/bin/python -m tests.sim.bench_sim [--quick]

Prints physics steps/s with and without contacts, render ms/frame per camera, size and mode, the
reference skills' success on 20 held-out placements, and the pre-grasp tolerance found by scanning
start offsets.
"""

from __future__ import annotations

import argparse
import json
import time

import mujoco

from services.robot_bridge.sim import placements as PL
from services.robot_bridge.sim.cell import SimCell
from services.robot_bridge.sim.config import SimConfig

from .episodes import run_episode

MM = 1e-3
N_STEPS = 4000
N_FRAMES = 30
HELD_OUT = 20
SCAN = {
    "cpu": {"dx_mm": (2, 4, 6, 8), "dy_mm": (2, 4, 6, 8), "dyaw_deg": (3, 6, 10)},
    "ram": {"dx_mm": (3, 6, 8), "dy_mm": (2, 4, 6, 8), "dyaw_deg": (3, 6, 10)},
}


def steps_per_second(cell: SimCell, contacts: bool) -> float:
    cell.reset("cpu", PL.paper8()[0])
    if not contacts:
        cell.model.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_CONTACT
    t = time.perf_counter()
    cell.step(N_STEPS)
    rate = N_STEPS / (time.perf_counter() - t)
    cell.model.opt.disableflags &= ~int(mujoco.mjtDisableBit.mjDSBL_CONTACT)
    return rate


def render_ms(mode: str) -> dict:
    cell = SimCell(SimConfig(render_mode=mode))
    cell.reset("cpu", PL.paper8()[0])
    out = {}
    for camera in ("wrist", "side"):
        for size in (128, 256):
            cell.render(camera, size, size)  # warm up the renderer of this size
            t = time.perf_counter()
            for _ in range(N_FRAMES):
                cell.render(camera, size, size)
            out[f"{camera}_{size}"] = round(1000 * (time.perf_counter() - t) / N_FRAMES, 2)
    cell.close()
    return out


def success(truth: dict) -> bool:
    return bool(truth["component_placed"] and truth["component_out_of_seat"] and not truth["component_held"])


def held_out(cell: SimCell, task: str, n: int) -> int:
    return sum(success(run_episode(cell, task, PL.sample("test", seed))) for seed in range(n))


def tolerance_scan(cell: SimCell, task: str) -> dict:
    placement = PL.paper8()[4]
    result = {}
    for axis, values in SCAN[task].items():
        for v in values:
            for sign in (1, -1):
                kw = {"dx": 0.0, "dy": 0.0, "dyaw_deg": 0.0}
                key = {"dx_mm": "dx", "dy_mm": "dy", "dyaw_deg": "dyaw_deg"}[axis]
                kw[key] = sign * v * (MM if axis != "dyaw_deg" else 1.0)
                result[f"{axis}={sign * v}"] = success(run_episode(cell, task, placement, **kw))
    return result


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--quick", action="store_true", help="physics and rendering only")
    args = parser.parse_args()
    cell = SimCell()
    report = {
        "steps_per_s_with_contacts": round(steps_per_second(cell, True)),
        "steps_per_s_without_contacts": round(steps_per_second(cell, False)),
        "render_ms_collision": render_ms("collision"),
        "render_ms_visual": render_ms("visual"),
    }
    noslip = SimCell(SimConfig(noslip_iterations=3))
    report["steps_per_s_with_contacts_noslip3"] = round(steps_per_second(noslip, True))
    noslip.close()
    if not args.quick:
        for task in ("ram", "cpu"):
            report[f"{task}_held_out_success"] = f"{held_out(cell, task, HELD_OUT)}/{HELD_OUT}"
            report[f"{task}_tolerance_scan"] = tolerance_scan(cell, task)
    print(json.dumps(report, indent=1))


if __name__ == "__main__":
    main()
