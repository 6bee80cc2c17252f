"""Drive the robot bridge over the bus the way the skill engine and the supervisor do: reset the
simulated cell, take control, send paths computed from ground truth, watch progress, truth and drops."""

import time
from contextlib import contextmanager

import numpy as np
import zenoh

from geometry import pose as P
from schemas import codec
from schemas.messages import (
    ControlReply,
    DropEvent,
    DropMonitorCommand,
    GroundTruth,
    Mode,
    ModeAnnouncement,
    MotionProgress,
    Perturbation,
    SimReset,
)
from selfvla.bus_client import query
from services.common.session import in_process_config
from services.robot_bridge.service import BridgeService
from services.robot_bridge.sim import placements
from services.robot_bridge.sim.tasks.cpu import CpuTask
from services.robot_bridge.sim.tasks.ram import RamTask
from tests.sim.episodes import skill_waypoints
from tests.sim.executor import path_command

from .conftest import start_all
from .episodes import fast_cell

TASKS = {"cpu": CpuTask(), "ram": RamTask()}
HELD_OUT = 20
APPROACH = dict(speed=0.25, accel=1.0, blend=0.0)


class BridgeDriver:
    """Plays the skill engine and the supervisor against a bridge, over the bus."""

    def __init__(self, session, cell):
        self.session, self.keys, self.epoch = session, cell.keys, 0
        self.progress = session.declare_subscriber(self.keys.motion_progress, zenoh.handlers.FifoChannel(256))
        self.truth_sub = session.declare_subscriber(self.keys.sim_truth, zenoh.handlers.RingChannel(4))
        self.drops = session.declare_subscriber(self.keys.event_drop, zenoh.handlers.FifoChannel(16))
        self._paths = 0

    def take_control(self):
        self.epoch += 1
        self.session.put(self.keys.supervisor_mode, codec.encode(ModeAnnouncement(
            mode=Mode.SKILL, epoch=self.epoch, controller="skills", t=0.0)))

    def reset(self, task, split, seed):
        reply = query(self.session, self.keys.sim_reset, SimReset(task=task, split=split, seed=seed), ControlReply, 30)
        assert reply.ok, reply.message
        self.truth()  # drop samples from before the reset
        self.take_control()

    def truth(self, timeout=30.0) -> GroundTruth:
        deadline, last = time.monotonic() + timeout, None
        while last is None and time.monotonic() < deadline:
            while (sample := self.truth_sub.try_recv()) is not None:
                last = sample
            time.sleep(0.01)
        assert last is not None, "no ground truth from the bridge"
        return codec.decode(last.payload.to_bytes(), GroundTruth)

    def fresh_truth(self) -> GroundTruth:
        first = self.truth()
        while (t := self.truth()).seq == first.seq:
            pass
        return t

    def run_path(self, waypoints: list[dict], timeout=300.0) -> MotionProgress:
        self._paths += 1
        path_id = f"p{self._paths}"
        self.session.put(self.keys.cmd_path, codec.encode(path_command(waypoints, self.epoch, path_id)))
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            sample = self.progress.try_recv()
            if sample is None:
                time.sleep(0.005)
                continue
            progress = codec.decode(sample.payload.to_bytes(), MotionProgress)
            if progress.path_id == path_id and progress.state != "running":
                return progress
        raise AssertionError(f"path {path_id} did not finish within {timeout} s")

    def arm_drop_monitor(self):
        self.session.put(self.keys.cmd_drop_monitor, codec.encode(
            DropMonitorCommand(source="skills", epoch=self.epoch, armed=True)))

    def knock_out(self):
        self.session.put(self.keys.sim_perturb, codec.encode(Perturbation(kind="knock_out")))

    def drop_event(self, timeout=20.0) -> DropEvent | None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            sample = self.drops.try_recv()
            if sample is not None:
                return codec.decode(sample.payload.to_bytes(), DropEvent)
            time.sleep(0.005)
        return None


def reference_waypoints(task: str, placement, start: np.ndarray) -> tuple[list[dict], int]:
    """The scripted sequence from ground truth: extraction relative to where the TCP stands, placement absolute."""
    wps, _, place_start = skill_waypoints(TASKS[task], placement, start)
    return wps, place_start


def offset(pose: np.ndarray, dx=0.0, dy=0.0) -> np.ndarray:
    return P.compose(pose, np.array([dx, dy, 0.0, 0.0, 0.0, 0.0]))


def approach_waypoints(start: np.ndarray) -> list[dict]:
    above = start.copy()
    above[2] += 0.06
    return [dict(pose=above, gripper=None, **{**APPROACH, "blend": 0.01}), dict(pose=start, gripper=None, **APPROACH)]


def run_task(driver: BridgeDriver, task: str, split: str, seed: int, dx=0.0, dy=0.0) -> GroundTruth:
    driver.reset(task, split, seed)
    placement = placements.paper8()[seed % 8] if split == "paper8" else placements.sample(split, seed)
    start = offset(np.asarray(driver.truth().pregrasp_pose), dx, dy)
    assert driver.run_path(approach_waypoints(start)).state == "done"
    wps, _ = reference_waypoints(task, placement, start)
    driver.run_path(wps)
    return driver.fresh_truth()


@contextmanager
def bridge_driver(**bridge):
    """A fast-paced bridge alone on an in-process bus (``bridge``: its config overrides)."""
    session = zenoh.open(in_process_config())
    cell = fast_cell(robot_bridge=bridge)
    try:
        with start_all(session, cell, (BridgeService,)):
            yield BridgeDriver(session, cell)
    finally:
        session.close()


def knock_out_is_reported(driver: BridgeDriver, task: str) -> None:
    driver.reset(task, "paper8", 1)
    placement = placements.paper8()[1]
    start = np.asarray(driver.truth().pregrasp_pose)
    driver.run_path(approach_waypoints(start))
    wps, place_start = reference_waypoints(task, placement, start)
    assert driver.run_path(wps[:place_start]).state == "done"  # extracted and lifted
    assert driver.fresh_truth().flags["component_held"]
    driver.arm_drop_monitor()
    driver.knock_out()
    event = driver.drop_event()
    assert event is not None, "the drop monitor did not report the knocked-out component"
    assert not driver.fresh_truth().flags["component_held"]


def release_is_not_a_drop(driver: BridgeDriver, task: str) -> None:
    """The placement path opens the gripper while the monitor is still armed (as when the skill's
    disarm is late on the bus): the release disarms the monitor, no drop is reported."""
    driver.reset(task, "paper8", 2)
    placement = placements.paper8()[2]
    start = np.asarray(driver.truth().pregrasp_pose)
    driver.run_path(approach_waypoints(start))
    wps, place_start = reference_waypoints(task, placement, start)
    assert driver.run_path(wps[:place_start]).state == "done"
    driver.arm_drop_monitor()
    assert driver.run_path(wps[place_start:]).state == "done"
    assert driver.fresh_truth().flags["component_placed"]
    assert driver.drop_event(timeout=1.0) is None, "the intended release was reported as a drop"
