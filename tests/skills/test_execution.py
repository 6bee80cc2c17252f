import numpy as np
import pytest

from schemas.messages import DropEvent, MotionProgress, RobotState
from services.skills.execution import ExecutionError, PublishStatus, SendPath, SetDropMonitor, SkillExecution, StopArm

from .factory import make_skill

TCP = np.array([0.4, 0.0, 0.2, np.pi, 0.0, 0.0])


def progress(path_id, state="running", index=0, total=4, t=1.0, reason=""):
    return MotionProgress(t=t, seq=0, path_id=path_id, waypoint_index=index, total=total, state=state,
                          reason=reason)


def robot(t, width, command=1.0):
    return RobotState(t=t, seq=0, joints=[0.0] * 6, joint_velocities=[0.0] * 6, tcp_pose=list(TCP),
                      gripper_width=width, gripper_command=command, object_detected=width > 0.002)


def drop(t=5.0):
    return DropEvent(t=t, seq=0, width_at_arm=0.004, width=0.0, reason="width closed")


def sent(actions):
    return [a for a in actions if isinstance(a, SendPath)]


def statuses(actions):
    return [(a.state, a.waypoint_index) for a in actions if isinstance(a, PublishStatus)]


def finish_segment(run, t=1.0):
    n = len(run.current.waypoints)
    return run.on_progress(progress(run.path_id, "done", n - 1, n, t))


def through_pick_and_lift(run):
    run.start()
    finish_segment(run, t=1.0)
    run.on_state(robot(1.3, 0.0032))  # holding a 4 mm module
    finish_segment(run, t=2.0)
    return run.on_state(robot(2.3, 0.0032))


def test_full_run_sends_pick_lift_place_and_reports_done():
    run = SkillExecution(make_skill(), "full", TCP)
    first = run.start()
    assert sent(first)[0].path_id == "ram_removal.full.pick" and len(sent(first)[0].waypoints) == 2
    assert statuses(first) == [("running", -1)]
    assert finish_segment(run) == []  # waits for the gripper to settle
    assert run.on_state(robot(1.1, 0.0032)) == []  # too early
    after_pick = run.on_state(robot(1.3, 0.0032))
    assert statuses(after_pick) == [("grasp_ok", 1), ("running", 1)]
    assert sent(after_pick)[0].path_id == "ram_removal.full.lift"
    assert after_pick[1] == SetDropMonitor(True)  # the carry begins with the lift
    finish_segment(run, t=2.0)
    place = run.on_state(robot(2.3, 0.0032))
    assert SetDropMonitor(True) not in place and sent(place)[0].path_id == "ram_removal.full.place"
    end = finish_segment(run, t=3.0)
    assert statuses(end) == [("done", 7)] and run.state == "done"


def test_an_empty_gripper_after_the_pickup_is_a_grasp_failure():
    run = SkillExecution(make_skill(), "full", TCP)
    run.start()
    finish_segment(run)
    actions = run.on_state(robot(1.3, 0.0004))  # closed to ~0: nothing between the fingers
    assert statuses(actions) == [("failed", 1)] and run.reason == "grasp_failed"
    assert sent(actions) == [] and not run.active


def test_a_grasp_lost_during_the_lift_is_a_grasp_failure():
    run = SkillExecution(make_skill(), "full", TCP)
    run.start()
    finish_segment(run)
    run.on_state(robot(1.3, 0.0032))
    finish_segment(run, t=2.0)
    assert statuses(run.on_state(robot(2.3, 0.0001))) == [("failed", 3)]


def test_grasp_check_uses_the_commanded_gap_of_a_partial_close():
    run = SkillExecution(make_skill(), "full", TCP)
    run.start()
    finish_segment(run)
    # command 0.5 -> commanded gap 42.5 mm; the fingers stopped there: nothing held
    assert run.on_state(robot(1.3, 0.0425, command=0.5))[-1].state == "failed"


def test_a_drop_during_placement_stops_the_arm():
    run = SkillExecution(make_skill(), "full", TCP)
    through_pick_and_lift(run)
    actions = run.on_drop(drop())
    assert actions[0] == StopArm("dropped") and actions[1] == SetDropMonitor(False)
    assert statuses(actions) == [("failed", 3)] and run.reason == "dropped"


def test_the_monitor_is_disarmed_before_the_release():
    run = SkillExecution(make_skill(), "full", TCP)
    through_pick_and_lift(run)
    assert SetDropMonitor(False) not in run.on_progress(progress(run.path_id, index=0))
    disarm = run.on_progress(progress(run.path_id, index=1))  # reached "lower": next comes the release
    assert disarm[0] == SetDropMonitor(False)
    assert run.on_drop(drop()) == []  # opening the gripper is not a drop
    assert statuses(finish_segment(run)) == [("done", 7)]


def test_a_drop_in_the_lift_is_a_drop():
    run = SkillExecution(make_skill(), "full", TCP)
    run.start()
    finish_segment(run)
    run.on_state(robot(1.3, 0.0032))  # the grasp check passed: lifting
    actions = run.on_drop(drop())
    assert actions[0] == StopArm("dropped") and run.reason == "dropped"


def test_drops_before_the_grasp_check_are_ignored():
    run = SkillExecution(make_skill(), "full", TCP)
    run.start()
    assert run.on_drop(drop()) == []


@pytest.mark.parametrize("state", ["stopped", "rejected"])
def test_a_stopped_or_rejected_path_fails_with_the_reason(state):
    run = SkillExecution(make_skill(), "full", TCP)
    run.start()
    actions = run.on_progress(progress(run.path_id, state, 0, reason="IK failed"))
    assert run.state == "failed" and run.reason == f"motion_{state}: IK failed"
    assert actions[-1].reason == run.reason


def test_progress_of_another_path_is_ignored():
    run = SkillExecution(make_skill(), "full", TCP)
    run.start()
    assert run.on_progress(progress("other.path", "done", 1, 2)) == []
    assert run.current.phase == "pick"


def test_running_progress_reports_each_new_waypoint_once():
    run = SkillExecution(make_skill(), "full", TCP)
    run.start()
    assert statuses(run.on_progress(progress(run.path_id, index=0))) == [("running", 0)]
    assert run.on_progress(progress(run.path_id, index=0)) == []


def test_resume_checks_the_regrasp_then_runs_only_the_placement():
    run = SkillExecution(make_skill(), "resume")
    assert statuses(run.start()) == [("running", -1)]  # nothing moves before the grasp check
    first = run.on_state(robot(t=2.0, width=0.004))  # the gap stays open on the part: held
    assert first[0] == SetDropMonitor(True)
    assert sent(first)[0].path_id == "ram_removal.resume.place" and len(sent(first)[0].waypoints) == 4
    assert statuses(first) == [("running", 3)]
    run.on_progress(progress(run.path_id, index=1))
    assert statuses(finish_segment(run)) == [("done", 7)]


def test_resume_after_a_regrasp_that_holds_nothing_fails_without_moving():
    run = SkillExecution(make_skill(), "resume")
    run.start()
    actions = run.on_state(robot(t=2.0, width=0.0))
    assert sent(actions) == [] and statuses(actions) == [("failed", -1)]
    assert run.reason == "grasp_failed"


def test_cancel_stops_and_disarms():
    run = SkillExecution(make_skill(), "resume")
    run.start()
    run.on_state(robot(t=2.0, width=0.004))
    actions = run.cancel("abort")
    assert actions[:2] == [StopArm("abort"), SetDropMonitor(False)]
    assert run.cancel("abort") == [] and run.start() == []


def test_a_full_run_needs_the_start_pose_and_valid_path_ids():
    with pytest.raises(ExecutionError):
        SkillExecution(make_skill(), "full")
    with pytest.raises(ExecutionError):
        SkillExecution(make_skill(), "resume", path_id_prefix="bad id/")
