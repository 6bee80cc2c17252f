"""One SELF-VLA episode with every service in one process on one in-process Zenoh session, the
simulated cell in fast pacing, the scripted planner and corrector."""

import pytest

from schemas.messages import ControlReply, ControlRequest, Mode
from selfvla.bus_client import query
from selfvla.ctl import start_episode
from services.supervisor.service import SupervisorConfig

from .conftest import start_all, wait_until
from .episodes import ALL, fast_cell, run_episode


@pytest.mark.parametrize("task", ["ram", "cpu"])
def test_selfvla_episode_succeeds(session, task):
    cell = fast_cell()
    with start_all(session, cell, ALL):
        report = run_episode(session, cell, task, seed=3)
    assert report.final_success, report
    assert report.approaching and report.disassembly
    assert [e.mode for e in report.timeline][:3] == [Mode.PLANNER, Mode.SKILL, Mode.DONE]


def test_stop_offset_fails_in_the_disassembly_stage(session):
    # The tolerance study isolates the skill: no corrector (with one, the privileged scripted
    # corrector may regrasp the CPU the skill failed to take, and rescue the episode).
    cell = fast_cell(planner={"scripted": {"stop_offset_mm": 10.0}}, supervisor={"max_corrector_attempts": 0})
    with start_all(session, cell, ALL):
        report = run_episode(session, cell, "cpu", seed=3)
    assert not report.approaching  # stopped outside the valid pre-grasp region
    assert not report.disassembly and not report.final_success
    assert Mode.SKILL in [e.mode for e in report.timeline]  # the skill ran and failed physically
    # where it failed: the part left the fingers in the lift (waypoint 16, the pick-up), which the drop
    # monitor, armed for the whole carry, reports before the lift's grasp re-check would
    assert "skill failed: dropped at waypoint 16" in report.ended_because, report.ended_because


def test_knock_out_during_placement_is_recovered_by_the_corrector(session):
    cell = fast_cell()
    with start_all(session, cell, ALL):
        report = run_episode(session, cell, "cpu", seed=4, options={"knock_out": "placement"})
    modes = [e.mode for e in report.timeline]
    assert Mode.CORRECTOR in modes, report
    assert modes[modes.index(Mode.CORRECTOR) + 1] is Mode.SKILL  # the skill resumed
    assert report.timeline[modes.index(Mode.CORRECTOR) + 1].note == "resume"
    assert report.final_success, report
    # The knock-out comes 10 cm into the transport: the CPU falls onto the open board (flat, or on an
    # edge). A second corrector call stays within the supervisor's retry limit.
    assert 1 <= report.corrector_attempts <= cell.section("supervisor", SupervisorConfig).max_corrector_attempts


def test_a_policy_below_the_workspace_floor_is_held_at_it_and_reaches_its_time_limit(session):
    # The workspace ends above the pre-grasp pose. The policy runtime cuts every step of the descent at
    # the floor (3 mm inside it) instead of sending chunks the bridge would refuse: the arm waits there,
    # the robot clock runs on, and the planner's phase limit ends the episode.
    floor = 0.3
    cell = fast_cell(robot_bridge={"core": {"workspace": {"min_xyz": [-0.8, -0.8, floor]}}},
                     supervisor={"planner_time_limit_s": 6.0})
    with start_all(session, cell, ALL) as services:
        report = run_episode(session, cell, "ram", seed=3)
        planner = next(s for s in services if s.name == "planner")
        clipped = planner.runner.workspace_clipped_steps
    assert report.ended_because.startswith("planner time limit") and report.duration_s >= 6.0
    assert clipped >= 10 and report.refused_by_reason.get("workspace", 0) == 0, report.refused_by_reason
    assert report.category == "no_stop" and not report.approaching


def test_unrecoverable_failure_ends_failed_within_the_retry_limit(session):
    # Every grasp, the first and each regrasp, is made to fail: the corrector cannot recover.
    cell = fast_cell(supervisor={"max_corrector_attempts": 1})
    with start_all(session, cell, ALL) as services:
        report = run_episode(session, cell, "ram", seed=5, options={"grasp_failure": "every"})
        bridge = services[0]
        assert wait_until(lambda: not bridge.core.moving)
    assert not report.final_success
    assert report.timeline[-1].mode is Mode.FAILED
    assert report.corrector_attempts == 1 and "attempts exhausted" in report.ended_because
    assert Mode.CORRECTOR in [e.mode for e in report.timeline]


def test_estop_during_a_skill_stops_the_arm_and_refuses_motion_until_reset(session):
    from schemas import codec
    from schemas.messages import PathCommand, PathWaypoint
    from services.robot_bridge.motion import MotionState

    cell = fast_cell()
    with start_all(session, cell, ALL) as services:
        bridge, supervisor = services[0], services[2]
        ctl = cell.keys.supervisor_ctl
        # services started a moment ago may not have declared their liveliness yet: asked again until then
        assert start_episode(session, cell, "ram", "selfvla", 2, wait_ready_s=60.0).ok
        assert wait_until(lambda: supervisor.machine.mode is Mode.SKILL and bridge.core.moving, timeout=300)
        reply = query(session, ctl, ControlRequest(command="estop"), ControlReply, 5.0)
        assert reply.ok and reply.mode is Mode.ESTOP
        assert wait_until(lambda: bridge.core.authority.estop_latched, timeout=5)
        stopped_at = bridge.core.robot.time
        assert bridge.core.executor.state is MotionState.IDLE  # held at the next control period
        # At rest within 1 s of robot time: the servo rings after a stop from speed (measured from
        # 0.25 m/s: up to 0.06 rad/s after 0.3 s, under 0.012 rad/s after 1 s).
        assert wait_until(lambda: bridge.core.robot.time > stopped_at + 1.0, timeout=60)
        assert float(abs(bridge.core.robot.joint_velocities()).max()) < 0.02
        # a motion command, even from the last controller with the current epoch, is refused
        pose = list(map(float, bridge.core.robot.tcp_pose()))
        before = bridge.counters.rejected_by_reason.get("no_authority", 0)
        session.put(cell.keys.cmd_path, codec.encode(PathCommand(
            source="skills", epoch=bridge.core.authority.epoch, path_id="after-estop",
            waypoints=[PathWaypoint(pose=pose, speed=0.1, accel=0.5, blend=0.0)])))
        assert wait_until(lambda: bridge.counters.rejected_by_reason.get("no_authority", 0) == before + 1)
        assert not bridge.core.moving
        run = query(session, ctl, ControlRequest(command="run", task="ram", seed=2), ControlReply, 10.0)
        assert not run.ok and "reset" in run.message
        assert query(session, ctl, ControlRequest(command="reset"), ControlReply, 5.0).mode is Mode.IDLE


def test_the_next_episode_is_not_dated_by_the_clock_before_its_reset(session):
    """Robot states and truths published before a simulation reset (the bridge's clock runs on between
    episodes) wait in the supervisor's inbox while it asks for the reset; taken after it, they dated the new
    episode's start by the old clock: a planner limit long past the moment the episode began."""
    cell = fast_cell(supervisor={"planner_time_limit_s": 8.0})
    with start_all(session, cell, ALL):
        first = run_episode(session, cell, "ram", seed=3)
        assert first.final_success and first.duration_s > 8.0, first  # the clock is past the planner's limit
        second = run_episode(session, cell, "ram", seed=4)
    assert second.final_success, second
    planner = second.timeline[0]
    assert planner.mode is Mode.PLANNER and planner.t_start < 1.0 and planner.t_end - planner.t_start < 8.0, second
