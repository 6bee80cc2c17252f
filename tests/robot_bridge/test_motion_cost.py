"""Per-tick cost of the executor (it runs at 500 Hz in Python). Loose bounds: CI machines vary."""

import time

import numpy as np

from services.robot_bridge.motion import MotionExecutor, PathWaypoint

START = np.array([0.4, 0.0, 0.3, np.pi, 0.0, 0.0])
BUDGET_S = 150e-6  # per tick, three times the 50 us target, so a busy CI machine does not flake


def median_tick(ex: MotionExecutor, ticks: int) -> float:
    costs = []
    for _ in range(ticks):
        t0 = time.perf_counter()
        ex.tick()
        costs.append(time.perf_counter() - t0)
    return float(np.median(costs))


def test_path_tick_cost():
    ex = MotionExecutor()
    ex.reset(START)
    corners = [[0.1, 0, 0], [0.1, 0.1, 0], [0, 0.1, -0.05], [0, 0, 0]]
    ex.start_path([PathWaypoint(START + [*c, 0, 0, 0.2 * k], 0.2, 1.0, 0.01) for k, c in enumerate(corners)], START)
    cost = median_tick(ex, 1000)
    print(f"path tick median {cost * 1e6:.1f} us")
    assert cost < BUDGET_S


def test_servo_tick_cost():
    ex = MotionExecutor()
    ex.reset(START)
    ex.start_servo(np.tile([0.004, -0.002, 0.001, 0.0, 0.0, 0.02], (10, 1)), np.zeros(10), 0.1, START)
    cost = median_tick(ex, 400)
    print(f"servo tick median {cost * 1e6:.1f} us")
    assert cost < BUDGET_S
