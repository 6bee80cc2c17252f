"""Control changing hands stops what the previous controller set going: its path (a controlled stop,
not run on until the next controller's first command) and the drop monitor it armed. The previous
controller cannot do either itself: its stop and disarm carry the old epoch. They are moot, so
neither refused (no refusal in the episode's report) nor applied (they are not the new controller's to stop)."""

import pytest

from schemas.messages import (
    DropMonitorCommand,
    Mode,
    ModeAnnouncement,
    PathCommand,
    PathWaypoint,
    ServoChunk,
    StopCommand,
)
from services.robot_bridge.core import BridgeCore, CommandRefused, CoreConfig
from services.robot_bridge.motion import MotionLimits

from .test_core_gripper import DOWN, KinematicRobot


def _carrying():
    """The skill engine's 20 cm path under way at 0.1 m/s, the drop monitor armed, after 0.5 s."""
    robot = KinematicRobot(lambda t: 0.03)
    core = BridgeCore(CoreConfig(), robot, MotionLimits())
    core.update_mode(ModeAnnouncement(mode=Mode.SKILL, epoch=1, controller="skills", t=0.0))
    far = list(DOWN)
    far[0] += 0.20
    core.path(PathCommand(source="skills", epoch=1, path_id="place", waypoints=[
        PathWaypoint(pose=far, speed=0.1, accel=1.0, blend=0.0)]))
    core.drop_monitor(DropMonitorCommand(source="skills", epoch=1, armed=True))
    for _ in range(250):
        core.step()
    assert core.moving and core.monitor.armed
    return core, robot


def _run(core, seconds):
    progress = []
    for _ in range(int(seconds / 0.002)):
        progress += core.step().progress
    return progress


@pytest.mark.parametrize("mode,controller", [(Mode.CORRECTOR, "corrector"), (Mode.DONE, None)])
def test_a_new_controller_or_none_stops_the_previous_ones_path_and_disarms_its_monitor(mode, controller):
    core, robot = _carrying()
    x_at_handover = robot.tcp_pose()[0]
    core.update_mode(ModeAnnouncement(mode=mode, epoch=2, controller=controller, t=0.5))
    assert not core.monitor.armed
    progress = _run(core, 2.0)
    assert progress and progress[-1].state == "stopped"
    assert not core.moving
    # a controlled stop from 0.1 m/s: millimetres further, not the 15 cm left of the path
    assert robot.tcp_pose()[0] - x_at_handover < 0.02
    # the old controller's own stop and disarm, sent before it heard of the handover, are moot: neither
    # refused (they are no fault of anyone's) nor applied
    core.stop(StopCommand(source="skills", epoch=1, reason="cancelled"))
    core.drop_monitor(DropMonitorCommand(source="skills", epoch=1, armed=False))
    assert core.superseded_commands == 2 and not core.authority.rejections
    with pytest.raises(CommandRefused):  # but it may not arm the monitor again, nor command motion
        core.drop_monitor(DropMonitorCommand(source="skills", epoch=1, armed=True))


def test_the_replaced_controllers_late_stop_does_not_stop_the_new_controllers_motion():
    core, robot = _carrying()
    core.update_mode(ModeAnnouncement(mode=Mode.CORRECTOR, epoch=2, controller="corrector", t=0.5))
    _run(core, 1.0)
    core.servo(ServoChunk(source="corrector", epoch=2, obs_seq=1, dt=0.1,
                          steps=[[0.0, 0.0, 0.002, 0.0, 0.0, 0.0, 0.0]] * 4))
    _run(core, 0.1)
    assert core.moving
    core.stop(StopCommand(source="skills", epoch=1, reason="dropped"))
    assert core.moving and core.superseded_commands == 1
    with pytest.raises(CommandRefused):  # a stop from anyone else without authority is still refused
        core.stop(StopCommand(source="planner", epoch=2, reason="?"))


def test_the_same_controller_under_a_newer_epoch_keeps_its_motion():
    core, robot = _carrying()
    core.update_mode(ModeAnnouncement(mode=Mode.SKILL, epoch=2, controller="skills", t=0.5))
    assert core.moving and core.monitor.armed


def test_the_bridge_records_the_first_stop_of_a_moving_arm_and_why():
    core, _robot = _carrying()
    core.service_lost("skills")
    assert not core.last_stop.controlled and core.last_stop.cause == "skills lost its liveliness"
    first = core.last_stop
    core.stop(StopCommand(source="supervisor", epoch=1, controlled=False, reason="service missing: skills"))
    assert core.last_stop is first  # the arm was no longer moving: nothing more was stopped

    core, _robot = _carrying()
    core.stop(StopCommand(source="supervisor", epoch=1, reason="operator abort"))
    assert core.last_stop.controlled and core.last_stop.cause == "stop from supervisor: operator abort"
