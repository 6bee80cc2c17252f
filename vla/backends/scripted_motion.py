"""Proportional, speed-limited stepping toward a target pose: the scripted operator's hand."""

from __future__ import annotations

import numpy as np

from geometry import pose as P


def step_toward(current: np.ndarray, target: np.ndarray, max_step_m: float, max_step_rad: float) -> np.ndarray:
    """One base-frame delta (6,) from ``current`` toward ``target``, each part capped."""
    delta = P.delta_between(current, target)
    lin, ang = np.linalg.norm(delta[:3]), np.linalg.norm(delta[3:])
    scale = min(1.0, max_step_m / lin if lin > 0 else 1.0, max_step_rad / ang if ang > 0 else 1.0)
    return delta * scale


def chunk_toward(current: np.ndarray, target: np.ndarray, steps: int, max_step_m: float, max_step_rad: float,
                 gripper: float, offsets: np.ndarray | None = None, brake_step_m: float = 0.0) -> np.ndarray:
    """A chunk (steps, 7) that walks toward ``target``; ``offsets`` (steps, 3) bend the walk (noise).
    ``brake_step_m`` (b = decel * dt^2, m) slows the walk down as a hand does near its goal: a step s
    from distance d must leave a distance it can still brake in, s <= sqrt(2 b (d - s)), so the arm's
    jerk-limited tracking is never asked to stop dead from speed (it would overshoot by centimetres)."""
    chunk = np.zeros((steps, 7))
    pose = np.asarray(current, dtype=float)
    for i in range(steps):
        aim = target if offsets is None else np.concatenate([target[:3] + offsets[i], target[3:]])
        cap = max_step_m
        if brake_step_m > 0.0:
            b, d = brake_step_m, float(np.linalg.norm(aim[:3] - pose[:3]))
            cap = min(cap, max(-b + np.sqrt(b * b + 2.0 * b * d), 1e-4))
        delta = step_toward(pose, aim, cap, max_step_rad)
        pose = P.apply_delta(pose, delta)
        chunk[i, :6], chunk[i, 6] = delta, gripper
    return chunk


def error(current: np.ndarray, target: np.ndarray) -> tuple[float, float]:
    """Position (m) and orientation (rad) error."""
    d = P.delta_between(current, target)
    return float(np.linalg.norm(d[:3])), float(np.linalg.norm(d[3:]))
