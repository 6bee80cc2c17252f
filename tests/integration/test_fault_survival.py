"""A service that dies stops the arm at once and the cell goes on: the planner's death while it drives
is acted on from its liveliness, before the servo watchdog would; a supervisor that dies during a skill
is restarted from its state file, reports the interrupted episode and runs the next one normally.

In-process, a service's death is its loop stopped and its session objects undeclared: the bus sees the
same liveliness DELETE a kill -9 produces (the router drops the dead session's token). The chaos run
(`python -m selfvla.chaos`) does it with SIGKILL on a cell of processes."""

import pytest

from schemas.messages import Mode
from selfvla.ctl import start_episode, wait_for_report
from services.robot_bridge.motion import MotionState
from services.supervisor.service import SupervisorService

from .conftest import start_all, wait_until
from .episodes import ALL, fast_cell, run_episode

OTHERS = tuple(cls for cls in ALL if cls is not SupervisorService)


class Started:
    """One service run on its own, so a test can kill it alone."""

    def __init__(self, cls, session, cell):
        self.service = cls(session, cell)
        self.thread, self.stop = self.service.start_thread()
        self.dead = False

    def kill(self, graceful: bool = False) -> None:
        """Stop the loop and undeclare everything; unless ``graceful`` (SIGTERM), as a crash: without the
        service's own shutdown."""
        if not self.dead:
            self.dead = True
            if not graceful:
                self.service.shutdown = lambda: None
            self.stop.set()
            self.thread.join(timeout=10)
            self.service.close()


@pytest.fixture
def started(session):
    running: list[Started] = []

    def start(cls, cell):
        running.append(Started(cls, session, cell))
        return running[-1].service

    yield start, running
    for s in running:
        s.kill()


def test_the_planner_dying_while_it_drives_stops_the_arm_before_the_watchdog(session, started):
    start, running = started
    # Realtime pacing, as a cell runs; chunks of 1 s, so the watchdog alone would let the arm run on
    # for up to 1.3 s after the last chunk arrived.
    cell = fast_cell(robot_bridge={"pacing": "realtime"},
                     planner={"scripted": {"chunk_steps": 10}, "runtime": {"execute_steps": 10}})
    from services.planner.service import PlannerService

    others = tuple(cls for cls in ALL if cls is not PlannerService)
    with start_all(session, cell, others) as services:
        bridge, supervisor = services[0], services[2]
        start(PlannerService, cell)
        reply = start_episode(session, cell, "cpu", "selfvla", 3, wait_ready_s=60.0)
        assert reply.ok, reply.message
        core = bridge.core
        assert wait_until(lambda: core.executor.state is MotionState.SERVO and core.watchdog.deadline is not None
                          and core.watchdog.deadline - core.robot.time > 0.8, timeout=60, period=0.001)
        watchdog_deadline, expiries, stop_before = core.watchdog.deadline, core.watchdog.expiries, core.last_stop
        running[0].kill()
        assert wait_until(lambda: core.last_stop is not stop_before and not core.moving, timeout=10)
        # Acted on the liveliness, not on the watchdog: the bridge's own view of it, or the supervisor's
        # quick stop on the same loss, whichever reached the arm first (both see the one DELETE).
        stop = core.last_stop
        assert stop.t < watchdog_deadline and not stop.controlled, stop
        if bridge.controller_losses:
            assert stop.cause == "planner lost its liveliness" and bridge.controller_lost_t == stop.t
        else:
            assert stop.cause == "stop from supervisor: service missing: planner", stop
        assert bridge.controller_losses <= 1  # (once the supervisor failed the episode, nobody held control)
        assert core.watchdog.expiries == expiries  # the watchdog never had to stop it
        report = wait_for_report(session, cell, reply.episode_id, 30.0)
        assert report.ended_because == "service missing: planner"
        assert supervisor.machine.mode is Mode.FAILED


def _supervised_episode_in_its_skill(session, cell, start, bridge):
    """A supervisor of its own started, a RAM episode run up to its skill with the arm moving."""
    supervisor = start(SupervisorService, cell)
    reply = start_episode(session, cell, "ram", "selfvla", 3, wait_ready_s=60.0)
    assert reply.ok, reply.message
    assert wait_until(lambda: supervisor.machine.mode is Mode.SKILL and bridge.core.moving, timeout=300)
    return reply


def test_a_supervisor_restarted_during_a_skill_reports_the_episode_and_runs_the_next(session, started, tmp_path):
    start, running = started
    cell = fast_cell(supervisor={"state_file": str(tmp_path / "supervisor-state.json")})
    with start_all(session, cell, OTHERS) as services:
        bridge = services[0]
        reply = _supervised_episode_in_its_skill(session, cell, start, bridge)
        epoch_at_death = bridge.core.authority.epoch
        running[0].kill()
        assert wait_until(lambda: bridge.core.authority.lost == "supervisor", timeout=10)
        assert wait_until(lambda: not bridge.core.moving, timeout=10)  # nobody could stop it any more: it stopped

        second = start(SupervisorService, cell)
        report = wait_for_report(session, cell, reply.episode_id, 60.0)
        assert not report.final_success
        assert report.ended_because == "supervisor restarted: the episode was interrupted in mode skill"
        assert [e.mode for e in report.timeline] == [Mode.PLANNER, Mode.SKILL, Mode.FAILED]
        assert wait_until(lambda: bridge.core.authority.epoch > epoch_at_death and bridge.core.authority.lost == "")
        assert second.machine.epoch > epoch_at_death

        nxt = run_episode(session, cell, "ram", seed=4)
        assert nxt.episode_id != reply.episode_id
        assert nxt.final_success, nxt
    journal = (tmp_path / "episodes.jsonl").read_text().splitlines()
    assert len(journal) == 2  # both reports, the interrupted one and the next



def test_a_supervisor_stopped_during_an_episode_reports_it_aborted(session, started, tmp_path):
    start, running = started
    cell = fast_cell(supervisor={"state_file": str(tmp_path / "supervisor-state.json")})
    with start_all(session, cell, OTHERS) as services:
        bridge = services[0]
        reply = _supervised_episode_in_its_skill(session, cell, start, bridge)
        running[0].kill(graceful=True)
        assert wait_until(lambda: not bridge.core.moving, timeout=10)
        start(SupervisorService, cell)  # the report went out as it stopped; the new one has it from the file
        report = wait_for_report(session, cell, reply.episode_id, 30.0)
        assert report.ended_because == "supervisor stopped during the episode"


def test_the_bridge_times_each_observation_to_the_chunk_that_answers_it(session):
    """`selfvla bench loop`'s observation -> chunk figure: the zero backend answers at once and holds still."""
    import numpy as np

    from schemas.messages import ControlReply, ControlRequest
    from selfvla.bus_client import query

    cell = fast_cell(planner={"backend": "zero"}, supervisor={"planner_backend": "zero"})
    with start_all(session, cell, ALL) as services:
        bridge = services[0]
        reply = start_episode(session, cell, "ram", "selfvla", 3, wait_ready_s=60.0)
        assert reply.ok, reply.message
        assert wait_until(lambda: len(bridge.obs_to_chunk_ms) >= 5, timeout=60)
        stats = bridge.status_extra()["obs_to_chunk_ms"]
        assert stats["n"] >= 5 and 0.0 < stats["p50"] <= stats["p99"] <= stats["max"]
        assert np.max(np.abs(bridge.core.state().joint_velocities)) < 0.01  # zero deltas: the arm holds
        assert query(session, cell.keys.supervisor_ctl, ControlRequest(command="abort"), ControlReply, 5.0).ok
