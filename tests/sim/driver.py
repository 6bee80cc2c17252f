"""Test-only waypoint driver: a trapezoidal velocity profile along straight TCP segments, a target
sent to the cell every physics step. (The real jerk-limited executor lives in robot_bridge/motion.py.)"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from geometry import pose as P
from services.robot_bridge.sim.cell import SimCell

GRIPPER_SETTLE_S = 0.8  # s to wait after a gripper command
ARRIVAL_SETTLE_S = 0.05  # s to wait after each segment


@dataclass
class DriveLog:
    unreachable: int = 0
    reached: list[int] = field(default_factory=list)


def move_linear(
    cell: SimCell, target: np.ndarray, speed: float, accel: float, log: DriveLog | None = None, on_step: Callable[[], None] | None = None
) -> None:
    start = cell.commanded_tcp_pose()  # from the commanded pose, not the measured one
    target = np.asarray(target, dtype=float)
    length = float(np.linalg.norm(target[:3] - start[:3]))
    angle = float(np.linalg.norm(P.orientation_error(start, target)))
    length = max(length, angle * 0.1)  # rotate at 0.1 m per rad of path
    t_total = _trapezoid_duration(length, speed, accel)
    dt = cell.config.timestep
    t = 0.0
    while t < t_total:
        t += dt
        s = _trapezoid_progress(min(t, t_total), length, speed, accel)
        ok = cell.set_tcp_target(P.interpolate(start, target, s))
        if not ok and log is not None:
            log.unreachable += 1
        cell.step()
        if on_step is not None:
            on_step()
    cell.step(int(ARRIVAL_SETTLE_S / dt))


def run_skill(cell: SimCell, waypoints: list[dict], start: int = 0, stop: int | None = None) -> DriveLog:
    log = DriveLog()
    for i, wp in enumerate(waypoints[start:stop], start=start):
        move_linear(cell, wp["pose"], wp["speed"], wp["accel"], log)
        if wp["gripper"] is not None:
            cell.set_gripper(wp["gripper"])
            cell.step(int(GRIPPER_SETTLE_S / cell.config.timestep))
        log.reached.append(i)
    return log


def _trapezoid_duration(length: float, vmax: float, amax: float) -> float:
    if length <= 0.0:
        return 0.0
    t_acc = vmax / amax
    if amax * t_acc**2 >= length:  # triangle
        return 2.0 * np.sqrt(length / amax)
    return 2.0 * t_acc + (length - amax * t_acc**2) / vmax


def _trapezoid_progress(t: float, length: float, vmax: float, amax: float) -> float:
    if length <= 0.0:
        return 1.0
    total = _trapezoid_duration(length, vmax, amax)
    v = min(vmax, np.sqrt(length * amax))
    t_acc = v / amax
    if t < t_acc:
        d = 0.5 * amax * t**2
    elif t < total - t_acc:
        d = 0.5 * amax * t_acc**2 + v * (t - t_acc)
    else:
        d = length - 0.5 * amax * (total - t) ** 2
    return float(np.clip(d / length, 0.0, 1.0))
