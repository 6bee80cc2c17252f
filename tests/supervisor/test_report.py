import numpy as np
import pytest

from geometry import pose as P
from schemas.messages import CommandRejected, EpisodeReport, Mode
from services.supervisor.report import RefusalCount, ReportConfig, TruthLog, build_report
from services.supervisor.state_machine import LoopConfig, SupervisorStateMachine

from .test_state_machine import SERVICES, FakeChooser

PREGRASP = [0.5, 0.1, 0.2, np.pi, 0.0, 0.0]
TOL = 0.004
CPU_FLAGS = dict(lever_unlocked=False, lever_moved=False, bracket_open=False, component_out_of_seat=False,
                 component_grasped=False, component_held=False, component_placed=False, component_at_rest=True)
UNLOCKED = dict(lever_moved=True, lever_unlocked=True, bracket_open=True)


def machine():
    sm = SupervisorStateMachine(FakeChooser(), LoopConfig(max_corrector_attempts=2))
    for s in SERVICES:
        sm.service_alive(s)
    return sm


def flags(**values):
    return {**CPU_FLAGS, **{k: bool(v) for k, v in values.items()}}


def successful_cpu_truth(stop=True):
    truth = TruthLog()
    truth.observe(flags(), PREGRASP, PREGRASP, TOL, t=9.0, component_pose=[0.5, 0.1, 0.05, 0, 0, 0])
    if stop:
        truth.planner_stopped([0.502, 0.1, 0.2, np.pi, 0.0, 0.0], PREGRASP, TOL)
    truth.observe(flags(lever_moved=True, lever_unlocked=True), t=12.0)
    truth.observe(flags(**UNLOCKED), t=15.0)
    truth.observe(flags(**UNLOCKED, component_out_of_seat=True, component_grasped=True, component_held=True), t=20.0)
    truth.observe(flags(**UNLOCKED, component_out_of_seat=True, component_placed=True), t=35.0)
    return truth


def test_a_successful_selfvla_episode():
    sm = machine()
    sm.run(0.0, "cpu", seed=7)
    sm.planner_stop(10.0, sm.epoch)
    sm.skill_done(40.0, "full")
    report = build_report(sm.episode, successful_cpu_truth(), planner="scripted", corrector="scripted")
    assert isinstance(report, EpisodeReport)
    assert (report.approaching, report.disassembly, report.final_success) == (True, True, True)
    assert report.duration_s == 40.0 and report.seed == 7 and report.corrector_attempts == 0
    assert [e.mode for e in report.timeline] == [Mode.PLANNER, Mode.SKILL, Mode.DONE]
    assert report.ended_because == "skill done: placement path finished"
    assert report.category is None and report.time_to_release_s == 35.0  # timed to the release
    assert report.placement_pose == [0.5, 0.1, 0.05, 0, 0, 0]
    assert EpisodeReport.model_validate_json(report.model_dump_json()) == report


def test_a_recovered_grasp_failure_is_reported_with_its_waypoint():
    sm = machine()
    sm.run(0.0, "cpu")
    sm.planner_stop(10.0, sm.epoch)
    sm.skill_failed(20.0, "full", "grasp_failed", 17)
    sm.corrector_stop(30.0, sm.epoch)
    sm.skill_done(45.0, "resume")
    report = build_report(sm.episode, successful_cpu_truth(), "torch", "torch")
    assert report.corrector_attempts == 1 and report.final_success
    assert "after skill failed: grasp_failed at waypoint 17" in report.ended_because
    assert [e.mode for e in report.timeline] == [Mode.PLANNER, Mode.SKILL, Mode.CORRECTOR, Mode.SKILL, Mode.DONE]


def test_stopping_outside_the_pregrasp_region_is_no_approach():
    truth = TruthLog()
    truth.planner_stopped([0.51, 0.1, 0.2, np.pi, 0.0, 0.0], PREGRASP, TOL)  # 10 mm off
    truth.planner_stopped(PREGRASP, PREGRASP, TOL)  # only the first stop counts
    assert truth.stop_in_region is False


@pytest.mark.parametrize("tcp, inside", [
    ([0.5, 0.1, 0.2, np.pi, 0.0, 0.0], True),
    ([0.503, 0.1, 0.2, np.pi, 0.0, 0.0], True),
    ([0.5, 0.1, 0.21, np.pi, 0.0, 0.0], False),  # 10 mm high
    ([0.5, 0.1, 0.2, *(np.pi * np.array([np.cos(0.1), np.sin(0.1), 0.0]))], False),  # yawed ~11 degrees
])
def test_pregrasp_region(tcp, inside):
    assert TruthLog(ReportConfig()).in_region(tcp, PREGRASP, TOL) is inside


def test_disassembly_needs_the_cpu_unlocked_and_extraction_held_together():
    truth = TruthLog()
    truth.observe(flags(component_out_of_seat=True))  # knocked out, never held
    truth.observe(flags(component_held=False))
    assert not truth.disassembled("ram")
    truth.observe(flags(component_out_of_seat=True, component_held=True))
    assert truth.disassembled("ram") and not truth.disassembled("cpu")  # lever and bracket never opened


def test_a_failed_e2e_episode():
    sm = machine()
    sm.run(0.0, "ram", mode="e2e")
    truth = TruthLog()
    truth.observe(flags(), [0.6, 0.1, 0.2, np.pi, 0, 0], PREGRASP, TOL)
    truth.observe(flags(), PREGRASP, PREGRASP, TOL)
    truth.observe(flags(component_grasped=True))  # in the region, then closed on the part: approaching
    running = build_report(sm.episode, truth, "torch", "torch", now=12.0)
    assert running.ended_because == "running" and running.duration_s == 12.0
    sm.tick(400.0)
    report = build_report(sm.episode, truth, "torch", "torch")
    assert report.approaching and not report.disassembly and not report.final_success
    assert report.ended_because.startswith("time limit") and report.corrector == ""
    assert report.category == "no_stop"


def test_an_e2e_pass_through_the_region_without_beginning_the_work_is_no_approach():
    truth = TruthLog()
    truth.observe(flags(component_grasped=True))  # touched before it was ever in the region
    truth.observe(flags(), PREGRASP, PREGRASP, TOL)
    truth.observe(flags(), [0.6, 0.1, 0.2, np.pi, 0, 0], PREGRASP, TOL)
    sm = machine()
    sm.run(0.0, "ram", mode="e2e")
    sm.tick(400.0)
    assert not build_report(sm.episode, truth, "torch", "").approaching


def test_an_e2e_pass_seen_only_between_truth_samples_is_judged_on_the_tcp_stream():
    truth = TruthLog()
    above, below = [0.5, 0.1, 0.21, np.pi, 0, 0], [0.5, 0.1, 0.19, np.pi, 0, 0]  # 10 mm either side
    truth.observe(flags(), above, PREGRASP, TOL, t=1.0)
    truth.observe(flags(), below, PREGRASP, TOL, t=1.1)  # the 10 Hz samples straddle the region
    assert not truth.region_reached
    for z in np.linspace(0.21, 0.19, 11):  # the 100 Hz state between them passes through it
        truth.observe_tcp([0.5, 0.1, z, np.pi, 0, 0], PREGRASP, TOL)
    assert truth.region_reached
    truth.observe(flags(component_grasped=True), t=1.5)
    sm = machine()
    sm.run(0.0, "ram", mode="e2e")
    sm.tick(400.0)
    assert build_report(sm.episode, truth, "torch", "").approaching


def test_a_selfvla_planner_passing_through_the_region_without_stopping_is_no_approach():
    sm = machine()
    sm.run(0.0, "cpu")
    sm.tick(61.0)  # the planner's limit: no stop token
    truth = TruthLog()
    for tcp in ([0.6, 0.1, 0.2, np.pi, 0, 0], PREGRASP, [0.5, 0.13, 0.2, np.pi, 0, 0]):  # through the region
        truth.observe(flags(), tcp, PREGRASP, TOL)
    assert truth.region_reached
    report = build_report(sm.episode, truth, "torch", "torch")
    assert sm.episode.timeline[0].mode is Mode.PLANNER and not report.approaching
    assert report.category == "no_stop"


def test_an_e2e_episode_that_placed_the_part_then_knocked_it_out_is_no_final_success():
    sm = machine()
    sm.run(0.0, "cpu", mode="e2e")
    truth = successful_cpu_truth(stop=False)
    truth.observe(flags(**UNLOCKED, component_out_of_seat=True, component_placed=False), t=50.0)  # swept out
    sm.planner_stop(60.0, sm.epoch)
    report = build_report(sm.episode, truth, "torch", "")
    assert report.approaching and report.disassembly and not report.final_success
    assert report.category == "not_placed" and report.time_to_release_s is None


def test_a_part_still_moving_in_the_tray_at_the_end_is_no_final_success():
    sm = machine()
    sm.run(0.0, "ram", mode="e2e")
    truth = successful_cpu_truth(stop=False)
    truth.observe(flags(**UNLOCKED, component_out_of_seat=True, component_placed=True, component_at_rest=False))
    sm.planner_stop(40.0, sm.epoch)
    assert not build_report(sm.episode, truth, "torch", "").final_success


@pytest.mark.parametrize("events, category", [
    (lambda sm: sm.estop(5.0), "estop_abort"),
    (lambda sm: sm.abort(5.0), "estop_abort"),
    (lambda sm: sm.service_missing(5.0, "corrector"), "service_lost"),
    (lambda sm: (sm.planner_stop(5.0, sm.epoch), sm.skill_failed(9.0, "full", "motion_rejected", 4)), "skill_failed"),
    (lambda sm: (sm.planner_stop(5.0, sm.epoch), sm.skill_done(30.0, "full")), "skill_failed"),  # not in the tray
    (lambda sm: (sm.planner_stop(5.0, sm.epoch), sm.skill_failed(9.0, "full", "dropped"), sm.tick(100.0)),
     "corrector_gave_up"),
    (lambda sm: (sm.planner_stop(5.0, sm.epoch), sm.skill_failed(9.0, "full", "dropped"),
                 sm.corrector_stop(20.0, sm.epoch), sm.skill_failed(25.0, "resume", "dropped"),
                 sm.corrector_stop(30.0, sm.epoch), sm.skill_failed(35.0, "resume", "dropped")),
     "dropped_not_recovered"),
    (lambda sm: (sm.planner_stop(5.0, sm.epoch), sm.skill_failed(9.0, "full", "grasp_failed"),
                 sm.corrector_stop(20.0, sm.epoch), sm.skill_failed(25.0, "resume", "grasp_failed"),
                 sm.corrector_stop(30.0, sm.epoch), sm.skill_failed(35.0, "resume", "grasp_failed")),
     "grasp_check_failed"),
    (lambda sm: (sm.planner_stop(5.0, sm.epoch), sm.tick(241.0)), "time_limit"),
])
def test_failure_categories(events, category):
    sm = machine()
    sm.run(0.0, "ram")
    events(sm)
    truth = TruthLog()
    truth.planner_stopped(PREGRASP, PREGRASP, TOL)
    report = build_report(sm.episode, truth, "torch", "torch")
    assert not report.final_success and report.category == category, report.ended_because


def test_stopping_outside_the_region_is_its_own_category():
    sm = machine()
    sm.run(0.0, "ram")
    sm.planner_stop(5.0, sm.epoch)
    sm.skill_failed(9.0, "full", "motion_rejected")
    truth = TruthLog()
    truth.planner_stopped([0.52, 0.1, 0.2, np.pi, 0, 0], PREGRASP, TOL)
    assert build_report(sm.episode, truth, "torch", "torch").category == "stopped_outside_region"


def test_an_episode_out_of_time_while_its_commands_were_refused():
    sm = machine()
    sm.run(0.0, "ram", mode="e2e")
    sm.tick(241.0)
    refusals = RefusalCount()
    for seq in (4, 5, 9, 30):  # 27 refusals, 4 received: a full queue dropped the others
        refusals.add(CommandRejected(t=1.0, seq=seq, key="k", source="planner",
                                     reason="setpoint unreachable: arm stopped", kind="joint_limits"))
    report = build_report(sm.episode, TruthLog(), "torch", "", refused_by_reason=refusals.by_reason())
    assert report.refused_commands == 27 and report.category == "refused_commands"
    assert report.refused_by_reason == {"joint_limits": 4, "unseen": 23}


def test_the_region_takes_the_tasks_own_angle_tolerance():
    truth = TruthLog()
    yawed = P.apply_delta(np.asarray(PREGRASP, dtype=float), np.array([0, 0, 0, 0, 0, np.deg2rad(4.0)]))
    assert truth.in_region(yawed, PREGRASP, TOL)  # 4 deg: inside the default 5 deg
    assert not truth.in_region(yawed, PREGRASP, TOL, np.deg2rad(3.0))  # the CPU socket's 3 deg
    assert truth.in_region(yawed, PREGRASP, TOL, np.deg2rad(10.0))
