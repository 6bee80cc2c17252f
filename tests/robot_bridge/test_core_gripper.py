"""The bridge core's gripper waits on a path: a gripper that settles lets the path go on; one whose
fingers never come to rest (rubbing on a part) stops the path with the reason, instead of holding the
skill for ever. The robot here is a kinematic stand-in at the RobotBackend protocol: the TCP goes where
it is told, the width is scripted."""

import math
import re

import numpy as np

from schemas.messages import Mode, ModeAnnouncement, PathCommand, PathWaypoint
from services.robot_bridge.core import BridgeCore, CoreConfig
from services.robot_bridge.motion import MotionLimits

DOWN = [0.3, -0.4, 0.2, math.pi, 0.0, 0.0]


class KinematicRobot:
    def __init__(self, width_at):
        self.time, self._pose, self._command = 0.0, np.array(DOWN, dtype=float), 0.0
        self._width_at = width_at  # (seconds since the gripper command) -> width (m)
        self._commanded_at = 0.0

    def tcp_pose(self):
        return self._pose.copy()

    def joint_positions(self):
        return np.zeros(6)

    def joint_velocities(self):
        return np.zeros(6)

    def set_tcp_target(self, pose, velocity=None):
        self._pose = np.asarray(pose, dtype=float).copy()
        return True

    def set_gripper(self, command):
        self._command, self._commanded_at = command, self.time

    def gripper_command(self):
        return self._command

    def gripper_width(self):
        return self._width_at(self.time - self._commanded_at)

    def object_detected(self):
        return False

    def step(self, n=1):
        self.time += 0.002 * n


def _run(width_at, seconds):
    robot = KinematicRobot(width_at)
    core = BridgeCore(CoreConfig(), robot, MotionLimits())
    core.update_mode(ModeAnnouncement(mode=Mode.SKILL, epoch=1, controller="skills", t=0.0))
    above = list(DOWN)
    above[2] += 0.05
    core.path(PathCommand(source="skills", epoch=1, path_id="release", waypoints=[
        PathWaypoint(pose=DOWN, speed=0.1, accel=1.0, blend=0.0, gripper=0.0),
        PathWaypoint(pose=above, speed=0.1, accel=1.0, blend=0.0)]))
    progress = []
    for _ in range(int(seconds / 0.002)):
        progress += core.step().progress
    return core, robot, progress


def test_a_settling_gripper_lets_the_path_finish():
    core, robot, progress = _run(lambda t: 0.085 * min(1.0, t / 0.5), 3.0)
    assert progress[-1].state == "done"
    assert robot.tcp_pose()[2] > DOWN[2] + 0.049
    assert core.gripper_timeouts == 0


def test_a_gripper_that_never_settles_stops_the_path_with_the_reason():
    core, robot, progress = _run(lambda t: 0.011 + 0.004 * math.sin(2 * math.pi * 3.0 * t), 6.0)
    final = progress[-1]
    assert final.state == "stopped" and "gripper still moving" in final.reason, final
    low, high = (float(v) for v in re.search(r"width ([\d.]+)-([\d.]+) mm", final.reason).groups())
    assert 7.0 <= low < high <= 15.0  # the swing of the last settle window
    assert core.gripper_timeouts == 1
    assert not core.moving
    assert abs(robot.tcp_pose()[2] - DOWN[2]) < 1e-6  # never went on to the next waypoint
