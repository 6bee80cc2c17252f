"""False drops over the carry: ``python -m tests.sim.measure_false_drops --task ram --carries 30``.

The task's reference skill through the bridge core (no services) from stops drawn around the pre-grasp
pose (+-1.5 mm, +-1.5 deg, like a learned planner's), with the drop monitor fed as the bridge feeds it
(the 2F-85's reported width every control period, a tick every 10th) from the pick-up to the release.
Prints, per carry and in total, drop events while ground truth says the part is held (false drops) and
whether the part reached the release in the fingers.
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from services.robot_bridge.drop_monitor import DropMonitor
from services.robot_bridge.sim import placements
from services.robot_bridge.sim.cell import SimCell

from .episodes import approach, offset_pose, resolved_waypoints
from .executor import Executor

MONITOR_EVERY = 10  # control periods per monitor tick (50 Hz at 2 ms)


def carry(cell: SimCell, task: str, seed: int, rng: np.random.Generator) -> dict:
    placement = placements.sample("test", 1000 + seed)
    cell.reset(task, placement)
    ex = Executor(cell)
    start = offset_pose(cell.pregrasp_pose(), *rng.uniform(-1.5e-3, 1.5e-3, 2), rng.uniform(-1.5, 1.5))
    approach(ex, start)
    wps, pick, place = resolved_waypoints(cell, placement, start)
    release = next(i for i in range(place, len(wps)) if wps[i].get("gripper") == 0.0)
    ex.run(wps[: pick + 1])
    ex.hold(0.2)  # the skill's grasp check waits this long
    monitor = DropMonitor()
    monitor.update(cell.time, cell.gripper_width(), cell.object_detected())
    monitor.arm()
    steps, events = [0], []

    def on_step(_out) -> None:
        steps[0] += 1
        if steps[0] % MONITOR_EVERY:
            monitor.observe(cell.gripper_width())
            return
        event = monitor.update(cell.time, cell.gripper_width(), cell.object_detected())
        if event is not None:
            events.append({"t": round(cell.time, 3), "reason": event.reason.value,
                           "held": bool(cell.truth()["component_held"]), "tcp_z": round(float(cell.tcp_pose()[2]), 3)})

    ex.run(wps[pick + 1: place], on_step=on_step)  # the lift
    ex.run(wps[place: release], on_step=on_step)  # the transport and the descent
    return {"seed": seed, "events": events, "held_at_release": bool(cell.truth()["component_held"])}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m tests.sim.measure_false_drops")
    parser.add_argument("--task", choices=["cpu", "ram"], default="ram")
    parser.add_argument("--carries", type=int, default=30)
    args = parser.parse_args(argv)
    cell, rng = SimCell(), np.random.default_rng(0)
    rows = [carry(cell, args.task, seed, rng) for seed in range(args.carries)]
    for row in rows:
        print(json.dumps(row))
    print(json.dumps({"task": args.task, "carries": len(rows),
                      "false_drops": sum(any(e["held"] for e in r["events"]) for r in rows),
                      "true_drops": sum(any(not e["held"] for e in r["events"]) for r in rows),
                      "held_at_release": sum(r["held_at_release"] for r in rows)}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
