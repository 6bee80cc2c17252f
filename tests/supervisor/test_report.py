import numpy as np
import pytest

from geometry import pose as P
from schemas.messages import EpisodeReport, Mode
from services.supervisor.report import ReportConfig, TruthLog, build_report
from services.supervisor.state_machine import LoopConfig, SupervisorStateMachine

from .test_state_machine import SERVICES, FakeChooser

PREGRASP = [0.5, 0.1, 0.2, np.pi, 0.0, 0.0]
TOL = 0.004
CPU_FLAGS = dict(lever_unlocked=False, bracket_open=False, component_out_of_seat=False, component_held=False,
                 component_placed=False)


def machine():
    sm = SupervisorStateMachine(FakeChooser(), LoopConfig(max_corrector_attempts=2))
    for s in SERVICES:
        sm.service_alive(s)
    return sm


def flags(**set_true):
    return {**CPU_FLAGS, **{k: True for k in set_true}}


def successful_cpu_truth():
    truth = TruthLog()
    truth.observe(flags(), PREGRASP, PREGRASP, TOL)
    truth.planner_stopped([0.502, 0.1, 0.2, np.pi, 0.0, 0.0], PREGRASP, TOL)
    truth.observe(flags(lever_unlocked=True))
    truth.observe(flags(lever_unlocked=True, bracket_open=True))
    truth.observe(flags(lever_unlocked=True, bracket_open=True, component_out_of_seat=True, component_held=True))
    truth.observe(flags(lever_unlocked=True, bracket_open=True, component_out_of_seat=True, component_placed=True))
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
    truth.observe(flags(), PREGRASP, PREGRASP, TOL)  # passes through the region: approaching
    running = build_report(sm.episode, truth, "torch", "torch", now=12.0)
    assert running.ended_because == "running" and running.duration_s == 12.0
    sm.tick(400.0)
    report = build_report(sm.episode, truth, "torch", "torch")
    assert report.approaching and not report.disassembly and not report.final_success
    assert report.ended_because.startswith("time limit") and report.corrector == ""


def test_the_region_takes_the_tasks_own_angle_tolerance():
    truth = TruthLog()
    yawed = P.apply_delta(np.asarray(PREGRASP, dtype=float), np.array([0, 0, 0, 0, 0, np.deg2rad(4.0)]))
    assert truth.in_region(yawed, PREGRASP, TOL)  # 4 deg: inside the default 5 deg
    assert not truth.in_region(yawed, PREGRASP, TOL, np.deg2rad(3.0))  # the CPU socket's 3 deg
    assert truth.in_region(yawed, PREGRASP, TOL, np.deg2rad(10.0))
