"""The bridge's motion executor for the simulation tests: a :class:`BridgeCore` (authority, jerk-limited
blended paths, IK, gripper settling) around the test's :class:`SimCell`, stepped in this thread, without
Zenoh. Paths go in as the skill engine sends them: a ``PathCommand`` under a skill-mode announcement.
(``tests/integration/bridge_driver.py`` sends the same commands to a running bridge over the bus.)"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

from schemas.messages import Mode, ModeAnnouncement, MotionProgress, PathCommand, PathWaypoint
from services.robot_bridge.core import BridgeCore, CoreConfig, StepOutput
from services.robot_bridge.motion import MotionLimits
from services.robot_bridge.sim.cell import SimCell

PATH_TIMEOUT_S = 180.0  # s of sim time a path may take before the test fails (the CPU skill takes ~30 s)


def path_command(waypoints: Sequence[dict], epoch: int, path_id: str, source: str = "skills") -> PathCommand:
    """Waypoint dicts (pose, speed, accel, blend, gripper; as ``ReferenceSkill.as_dicts``) as a path command."""
    return PathCommand(source=source, epoch=epoch, path_id=path_id, waypoints=[
        PathWaypoint(pose=[float(v) for v in w["pose"]], speed=float(w["speed"]), accel=float(w["accel"]),
                     blend=float(w.get("blend", 0.0)), gripper=w.get("gripper")) for w in waypoints])


class Executor:
    """Drives ``cell`` through the bridge core. Build it after ``cell.reset()``: it holds where the arm is."""

    def __init__(self, cell: SimCell, limits: MotionLimits | None = None):
        self.cell = cell
        self.core = BridgeCore(CoreConfig(), cell, limits or MotionLimits())  # the bridge's control period
        cell.set_control_period(self.core.config.dt)
        self.core.reset_robot()
        self.core.update_mode(ModeAnnouncement(mode=Mode.SKILL, epoch=1, controller="skills", t=cell.time))
        self._paths = 0

    @property
    def dt(self) -> float:
        return self.core.config.dt

    def run(self, waypoints: Sequence[dict], on_step: Callable[[StepOutput], None] | None = None,
            timeout_s: float = PATH_TIMEOUT_S) -> MotionProgress:
        """Send one path and step until the bridge reports it finished: done, stopped or rejected."""
        self._paths += 1
        cmd = path_command(waypoints, self.core.authority.epoch, f"p{self._paths}")
        self.core.path(cmd)  # CommandRefused (limits, workspace, authority) propagates: a test error
        for _ in range(int(timeout_s / self.dt)):
            out = self.core.step()
            if on_step is not None:
                on_step(out)
            for progress in out.progress:
                if progress.path_id == cmd.path_id and progress.state != "running":
                    return progress
        raise AssertionError(f"path {cmd.path_id} did not finish within {timeout_s} s of sim time")

    def move(self, pose: np.ndarray, speed: float, accel: float, **kw) -> MotionProgress:
        """A straight move to ``pose``, at rest at both ends."""
        return self.run([dict(pose=pose, speed=speed, accel=accel, blend=0.0, gripper=None)], **kw)

    def gripper(self, position: float) -> MotionProgress:
        """Move the gripper where the arm stands, and wait until it has settled (a one-point path)."""
        return self.run([dict(pose=self.commanded_pose(), speed=0.01, accel=0.1, blend=0.0, gripper=position)])

    def hold(self, seconds: float) -> None:
        """Let the sim run with the arm holding its setpoint."""
        for _ in range(int(round(seconds / self.dt))):
            self.core.step()

    def commanded_pose(self) -> np.ndarray:
        """The executor's setpoint (6,): where the next path starts."""
        pose = self.core.executor.commanded_pose()
        assert pose is not None
        return pose
