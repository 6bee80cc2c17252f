"""Benchmark of the simulated cell (not collected by pytest). Run:

    MUJOCO_GL=egl .venv/bin/python -m tests.sim.bench_sim [--quick]

Prints physics steps/s with and without contacts, render ms/frame per camera, size and mode, the
reference skills' success on 20 held-out placements, and the pre-grasp tolerance found by scanning
start offsets. The skills run through the bridge's motion executor (``tests/sim/executor.py``); the
live cell's real-time factor and drop-monitor latency are ``selfvla bench sim``.

The start-offset grid (the measurement behind ``Task.tolerance``) on its own:

    MUJOCO_GL=egl .venv/bin/python -m tests.sim.bench_sim --grid cpu [--radius 3] [--yaw 3] [--workers 2]

runs the reference skill from the pre-grasp pose offset by every (dx, dy, dyaw) in {-r, 0, r}^2 x
{-a, 0, a} (dx, dy in the pre-grasp TCP frame, yaw about the tool axis; the corners lie r*sqrt(2) off),
plus the pure offsets at 1.5 r along each axis, on paper8 placements and held-out ones, and prints one
table row per offset: which stages succeeded on each placement (L lever unlocked, B bracket open,
O component out of its seat, P placed in the tray; '.' where not).
"""

from __future__ import annotations

import argparse
import itertools
import json
import time
from concurrent.futures import ProcessPoolExecutor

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


GRID_PLACEMENTS = (("paper8", 0), ("paper8", 3), ("paper8", 4), ("paper8", 7),
                   ("test", 1000), ("test", 1003), ("test", 1007), ("test", 1012))
STAGE_FLAGS = {"cpu": (("L", "lever_unlocked"), ("B", "bracket_open"), ("O", "component_out_of_seat"),
                       ("P", "component_placed")),
               "ram": (("O", "component_out_of_seat"), ("P", "component_placed"))}
_GRID_CELL: SimCell | None = None


def grid_offsets(radius_mm: float, yaw_deg: float) -> list[tuple[float, float, float]]:
    """(dx mm, dy mm, dyaw deg): the 3 x 3 x 3 grid, then the pure offsets 1.5x further along each axis."""
    grid = list(itertools.product((-radius_mm, 0.0, radius_mm), (-radius_mm, 0.0, radius_mm),
                                  (-yaw_deg, 0.0, yaw_deg)))
    far = 1.5 * radius_mm, 1.5 * yaw_deg
    axes = [(s * far[0], 0.0, 0.0) for s in (-1, 1)] + [(0.0, s * far[0], 0.0) for s in (-1, 1)] \
        + [(0.0, 0.0, s * far[1]) for s in (-1, 1)]
    return grid + axes


def _grid_episode(job: tuple[str, str, int, tuple[float, float, float]]) -> str:
    global _GRID_CELL
    task, split, seed, (dx, dy, dyaw) = job
    if _GRID_CELL is None:
        _GRID_CELL = SimCell()
    truth = run_episode(_GRID_CELL, task, PL.sample(split, seed), dx=dx * MM, dy=dy * MM, dyaw_deg=dyaw)
    code = "".join(c if truth[k] else "." for c, k in STAGE_FLAGS[task])
    return code if success(truth) == truth["component_placed"] else code + "!"


def tolerance_grid(task: str, radius_mm: float, yaw_deg: float, placements=GRID_PLACEMENTS, workers: int = 1,
                   on_row=None) -> dict:
    """Success codes per (offset, placement) of the reference skill started off the pre-grasp pose;
    ``on_row(offset, codes)`` is called as each offset's row completes."""
    offsets = grid_offsets(radius_mm, yaw_deg)
    jobs = [(task, split, seed, off) for off in offsets for split, seed in placements]
    n, table, row = len(placements), {}, []
    pool = ProcessPoolExecutor(workers) if workers > 1 else None
    try:
        results = pool.map(_grid_episode, jobs) if pool else map(_grid_episode, jobs)
        for i, code in enumerate(results):
            row.append(code)
            if len(row) == n:
                off = offsets[i // n]
                table[off], row = row, []
                if on_row is not None:
                    on_row(off, table[off])
    finally:
        if pool:
            pool.shutdown()
    return table


def print_grid(task: str, radius_mm: float, yaw_deg: float, placements=GRID_PLACEMENTS, workers: int = 1) -> dict:
    full = "".join(c for c, _ in STAGE_FLAGS[task])
    heads = [f"{split[:5]}{seed}" for split, seed in placements]
    width = max(len(full), *(len(h) for h in heads))
    print(f"{'dx mm':>6} {'dy mm':>6} {'yaw':>5}  " + " ".join(h.rjust(width) for h in heads) + "  ok", flush=True)

    def row(off, codes):
        dx, dy, dyaw = off
        ok = sum(c == full for c in codes)
        cells = " ".join(c.rjust(width) for c in codes)
        print(f"{dx:6.1f} {dy:6.1f} {dyaw:5.1f}  {cells}  {ok}/{len(codes)}", flush=True)

    table = tolerance_grid(task, radius_mm, yaw_deg, placements, workers, on_row=row)
    total = sum(c == full for codes in table.values() for c in codes)
    print(f"succeeded: {total}/{sum(len(c) for c in table.values())}", flush=True)
    return table


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--quick", action="store_true", help="physics and rendering only")
    parser.add_argument("--grid", choices=("cpu", "ram"), help="only the start-offset grid of this task")
    parser.add_argument("--radius", type=float, default=3.0, help="grid offset, mm")
    parser.add_argument("--yaw", type=float, default=3.0, help="grid yaw offset, deg")
    parser.add_argument("--workers", type=int, default=1)
    args = parser.parse_args()
    if args.grid:
        print_grid(args.grid, args.radius, args.yaw, workers=args.workers)
        return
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
