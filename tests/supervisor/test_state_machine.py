from dataclasses import dataclass

import numpy as np
import pytest

from schemas.messages import Mode, SkillFailure
from services.supervisor.state_machine import (
    Announce,
    FinishEpisode,
    InvokeSkill,
    LoopConfig,
    RecordTimeline,
    StopArm,
    SupervisorStateMachine,
)

SERVICES = ("robot_bridge", "planner", "skills", "corrector")


@dataclass(frozen=True)
class Choice:
    skill: str | None
    task: str | None
    refused: bool = False
    reason: str = ""


class FakeChooser:
    """Picks by keyword, refuses anything else; records the instructions it saw."""

    def __init__(self):
        self.seen = []

    def select(self, instruction):
        self.seen.append(instruction)
        if "cpu" in instruction.lower():
            return Choice("cpu_extraction", "cpu")
        if "ram" in instruction.lower():
            return Choice("ram_removal", "ram")
        return Choice(None, None, True, "no skill matches")


def machine(config=LoopConfig(max_corrector_attempts=2, episode_time_limit_s=100.0)):
    sm = SupervisorStateMachine(FakeChooser(), config)
    for s in SERVICES:
        sm.service_alive(s)
    return sm


def of(kind, transition):
    return [a for a in transition.actions if isinstance(a, kind)]


def in_skill(sm, t=10.0):
    sm.run(0.0, "cpu")
    return sm.planner_stop(t, sm.epoch)


def in_corrector(sm):
    in_skill(sm)
    return sm.skill_failed(20.0, "full", "grasp_failed", 17)


# --- run ---------------------------------------------------------------------------------------------


def test_run_selects_the_skill_and_hands_control_to_the_planner():
    sm = machine()
    tr = sm.run(1.0, "cpu", seed=3)
    assert tr.ok and sm.mode is Mode.PLANNER and sm.epoch == 1
    assert of(Announce, tr) == [Announce(Mode.PLANNER, 1, "planner", "ep0001")]
    assert of(RecordTimeline, tr)[0].entry.mode is Mode.PLANNER
    assert sm.episode.skill == "cpu_extraction" and sm.episode.seed == 3
    assert sm.chooser.seen == ["extract the CPU from the socket"]  # the task's default instruction


def test_run_refusals():
    sm = machine()
    assert not sm.run(0.0, "cpu", instruction="make coffee").ok
    assert "selection refused" in sm.run(0.0, "cpu", instruction="make coffee").message
    assert "not cpu" in sm.run(0.0, "cpu", instruction="remove the RAM").message
    assert "unknown task" in sm.run(0.0, "gpu").message
    assert sm.mode is Mode.IDLE and sm.epoch == 0
    sm.run(0.0, "cpu")
    tr = sm.run(1.0, "ram")
    assert not tr.ok and "cannot run in mode planner" in tr.message and tr.actions == ()


def test_run_needs_the_services_alive():
    sm = machine()
    sm.service_missing(0.0, "corrector")
    assert "corrector" in sm.run(0.0, "cpu").message
    assert sm.run(0.0, "cpu", mode="e2e").ok  # the baseline needs no corrector


def test_run_again_after_done_or_failed():
    sm = machine()
    in_skill(sm)
    sm.skill_done(30.0, "full")
    assert sm.run(40.0, "ram").ok and sm.episode.episode_id == "ep0002"


# --- planner -> skill -> done ------------------------------------------------------------------------


def test_planner_stop_invokes_the_full_skill_with_the_new_epoch():
    sm = machine()
    sm.run(0.0, "cpu")
    tr = sm.planner_stop(10.0, epoch=1)
    assert sm.mode is Mode.SKILL and sm.epoch == 2 and sm.controller == "skills"
    assert of(InvokeSkill, tr) == [InvokeSkill("cpu_extraction", "full", "ep0001", 2)]
    assert sm.episode.planner_stop_t == 10.0


def test_stale_or_misplaced_stop_tokens_are_ignored():
    sm = machine()
    assert not sm.planner_stop(0.0, 0).ok  # idle
    sm.run(0.0, "cpu")
    assert "epoch 0" in sm.planner_stop(1.0, 0).message
    assert not sm.corrector_stop(1.0, 1).ok  # not in corrector mode
    sm.planner_stop(2.0, 1)
    assert not sm.planner_stop(3.0, 1).ok  # second token of the same planner epoch
    assert sm.mode is Mode.SKILL and sm.epoch == 2


def test_skill_done_finishes_the_episode():
    sm = machine()
    in_skill(sm)
    tr = sm.skill_done(30.0, "full")
    assert sm.mode is Mode.DONE and sm.controller is None
    assert of(FinishEpisode, tr) == [FinishEpisode("ep0001", Mode.DONE, "skill done: placement path finished")]
    assert [e.mode for e in sm.episode.timeline] == [Mode.PLANNER, Mode.SKILL, Mode.DONE]
    assert [e.t_end for e in sm.episode.timeline] == [10.0, 30.0, 30.0]


def test_skill_events_outside_skill_mode_or_of_another_run_are_ignored():
    sm = machine()
    assert not sm.skill_done(0.0, "full").ok
    in_skill(sm)
    assert not sm.skill_done(11.0, "resume").ok
    assert not sm.skill_failed(11.0, "resume", "dropped").ok
    assert sm.mode is Mode.SKILL


# --- failures and the corrector ---------------------------------------------------------------------


@pytest.mark.parametrize("reason", ["grasp_failed", "dropped"])
def test_correctable_skill_failures_hand_over_to_the_corrector(reason):
    sm = machine()
    in_skill(sm)
    tr = sm.skill_failed(20.0, "full", reason, 17)
    assert sm.mode is Mode.CORRECTOR and sm.controller == "corrector" and sm.epoch == 3
    assert of(StopArm, tr) == [] and sm.episode.corrector_attempts == 1
    assert sm.episode.last_failure == f"skill failed: {reason} at waypoint 17"


def test_corrector_stop_resumes_the_skill():
    sm = machine()
    in_corrector(sm)
    tr = sm.corrector_stop(25.0, sm.epoch)
    assert of(InvokeSkill, tr) == [InvokeSkill("cpu_extraction", "resume", "ep0001", 4)]
    assert not sm.skill_done(30.0, "full").ok
    assert sm.skill_done(30.0, "resume").ok and sm.mode is Mode.DONE


def test_other_skill_failures_fail_the_episode_with_a_stop():
    sm = machine()
    in_skill(sm)
    tr = sm.skill_failed(20.0, "full", SkillFailure.MOTION_REJECTED, 3, reason="IK failed")
    assert sm.mode is Mode.FAILED
    assert of(StopArm, tr) == [StopArm(True, "skill failed: motion_rejected: IK failed at waypoint 3")]


def test_corrector_attempts_are_limited():
    sm = machine(LoopConfig(max_corrector_attempts=1))
    in_corrector(sm)
    sm.corrector_stop(25.0, sm.epoch)
    tr = sm.skill_failed(26.0, "resume", "dropped", 21)
    assert sm.mode is Mode.FAILED and of(StopArm, tr)[0].controlled
    assert "corrector attempts exhausted (1)" in sm.episode.ended_because
    assert "dropped at waypoint 21" in sm.episode.ended_because


# --- limits, operator, liveliness ---------------------------------------------------------------------


def test_episode_time_limit():
    sm = machine(LoopConfig(episode_time_limit_s=60.0))
    sm.run(0.0, "cpu")
    assert sm.tick(59.0).actions == ()
    tr = sm.tick(61.0)
    assert sm.mode is Mode.FAILED and of(StopArm, tr)[0].controlled
    assert sm.episode.ended_because.startswith("time limit")
    assert machine().tick(1e6).actions == ()  # idle: no limit


def test_a_policy_without_its_stop_token_fails_at_its_phase_limit():
    sm = machine(LoopConfig(episode_time_limit_s=300.0, planner_time_limit_s=30.0, corrector_time_limit_s=40.0))
    sm.run(0.0, "cpu")
    assert sm.tick(29.0).actions == ()
    tr = sm.tick(31.0)
    assert sm.mode is Mode.FAILED and of(StopArm, tr)[0].controlled
    assert sm.episode.ended_because.startswith("planner time limit")
    sm = machine(LoopConfig(episode_time_limit_s=300.0, planner_time_limit_s=30.0, corrector_time_limit_s=40.0))
    sm.run(0.0, "cpu")
    sm.planner_stop(20.0, sm.epoch)
    sm.skill_failed(45.0, "full", "grasp_failed", 9)
    assert sm.mode is Mode.CORRECTOR
    assert sm.tick(84.0).actions == ()  # 39 s in the corrector (and 84 s over the planner's limit)
    sm.tick(86.0)
    assert sm.mode is Mode.FAILED and sm.episode.ended_because.startswith("corrector time limit")


def test_a_policy_whose_commands_are_refused_without_a_break_fails_and_stops_the_arm():
    config = LoopConfig(policy_refused_limit_s=5.0, refused_gap_s=1.0)
    sm = machine(config)
    sm.run(0.0, "cpu")
    sm.planner_stop(20.0, sm.epoch)
    sm.skill_failed(30.0, "full", "dropped", 2)
    assert sm.mode is Mode.CORRECTOR
    # refusals of others, and a run with a break longer than the gap, do not add up
    assert sm.command_refused(31.0, "planner", "joint_limits").actions == ()
    for t in (31.0, 32.0, 33.0):
        assert sm.command_refused(t, "corrector", "joint_limits").actions == ()
    for t in np.arange(34.5, 39.4, 0.8):  # 34.5 is 1.5 s after 33.0: a new run starts there
        assert sm.command_refused(float(t), "corrector", "joint_limits").actions == ()
    tr = sm.command_refused(39.6, "corrector", "joint_limits")  # 5.1 s of refusals, 0.8 s apart
    assert sm.mode is Mode.FAILED and of(StopArm, tr)[0].controlled
    assert sm.episode.ended_because.startswith("corrector stuck: its motion commands refused for 5.1 s (joint_limits)")
    # a new phase starts its own count: refusals from the corrector's phase do not carry into the next
    sm = machine(config)
    sm.run(0.0, "cpu")
    for t in (1.0, 2.0, 3.0, 4.0):
        sm.command_refused(t, "planner", "workspace")
    sm.planner_stop(4.5, sm.epoch)
    assert sm.mode is Mode.SKILL
    sm.skill_failed(5.0, "full", "dropped", 2)
    assert sm.command_refused(5.5, "corrector", "workspace").actions == ()
    assert sm.command_refused(6.4, "corrector", "workspace").actions == () and sm.mode is Mode.CORRECTOR


def test_abort_is_a_controlled_stop():
    sm = machine()
    assert not sm.abort(0.0).ok
    in_skill(sm)
    tr = sm.abort(12.0)
    assert sm.mode is Mode.FAILED and of(StopArm, tr) == [StopArm(True, "operator abort")]
    assert of(FinishEpisode, tr)[0].mode is Mode.FAILED


def test_a_needed_service_dying_fails_the_episode():
    sm = machine()
    sm.run(0.0, "ram", mode="e2e")
    assert sm.service_missing(1.0, "corrector").actions == ()  # not needed by e2e
    tr = sm.service_missing(2.0, "robot_bridge")
    assert sm.mode is Mode.FAILED and sm.episode.ended_because == "service missing: robot_bridge"
    assert of(StopArm, tr) == [StopArm(True, "service missing: robot_bridge")]  # the policy still drives


def test_the_controller_dying_stops_the_arm_at_once():
    """Nobody commands the arm any more: the quick stop the bridge makes on the same liveliness loss, so
    the stop does not depend on which of the two reaches the arm first."""
    sm = machine()
    sm.run(0.0, "ram", mode="e2e")
    tr = sm.service_missing(2.0, "planner")  # the end-to-end policy runs in the planner service
    assert of(StopArm, tr) == [StopArm(False, "service missing: planner")]


def test_estop_is_immediate_and_latched():
    sm = machine()
    in_skill(sm)
    tr = sm.estop(12.0)
    assert sm.mode is Mode.ESTOP and sm.controller is None
    assert tr.actions[0] == StopArm(False, "estop")
    assert of(FinishEpisode, tr)[0].reason == "estop"
    epoch = sm.epoch
    assert not sm.run(13.0, "cpu").ok and "reset first" in sm.run(13.0, "cpu").message
    assert not sm.abort(13.0).ok
    assert not sm.skill_done(13.0, "full").ok and not sm.planner_stop(13.0, epoch).ok
    assert sm.tick(1e6).actions == () and sm.service_missing(14.0, "skills").actions == ()
    again = sm.estop(15.0)
    assert again.actions == (StopArm(False, "estop"),) and sm.epoch == epoch
    assert sm.reset(16.0).ok and sm.mode is Mode.IDLE and sm.epoch == epoch + 1


def test_estop_from_idle_and_reset_rules():
    sm = machine()
    assert sm.reset(0.0).actions == ()  # already idle
    sm.estop(1.0)
    assert sm.mode is Mode.ESTOP and sm.epoch == 1
    sm.reset(2.0)
    sm.run(3.0, "cpu")
    assert not sm.reset(4.0).ok  # running: abort first


def test_e2e_runs_one_policy_until_its_own_stop_token():
    sm = machine()
    tr = sm.run(0.0, "cpu", mode="e2e")
    assert of(Announce, tr) == [Announce(Mode.E2E, 1, "planner", "ep0001")]
    assert sm.episode.skill is None and sm.chooser.seen == []
    assert not sm.planner_stop(5.0, sm.epoch - 1).ok and sm.mode is Mode.E2E  # a stale epoch's token
    tr = sm.planner_stop(9.0, sm.epoch)
    assert tr.ok and sm.mode is Mode.DONE and of(InvokeSkill, tr) == []  # judged afterwards, no skill
    assert sm.episode.ended_because == "e2e: stop token" and sm.episode.t_end == 9.0


def test_an_e2e_episode_without_a_stop_token_runs_to_the_episode_limit():
    sm = machine()
    sm.run(0.0, "ram", mode="e2e")
    assert sm.tick(90.0).actions == ()  # no phase limit: the planner's 60 s is not the baseline's
    sm.tick(101.0)
    assert sm.mode is Mode.FAILED and sm.episode.ended_because.startswith("time limit")


def test_every_mode_change_increments_the_epoch_once():
    sm = machine()
    epochs = [sm.epoch]
    for step in (lambda: sm.run(0.0, "cpu"), lambda: sm.planner_stop(1.0, sm.epoch),
                 lambda: sm.skill_failed(2.0, "full", "dropped"), lambda: sm.corrector_stop(3.0, sm.epoch),
                 lambda: sm.skill_done(4.0, "resume"), lambda: sm.reset(5.0)):
        tr = step()
        epochs.append(sm.epoch)
        assert of(Announce, tr)[0].epoch == sm.epoch
    assert epochs == [0, 1, 2, 3, 4, 5, 6]
