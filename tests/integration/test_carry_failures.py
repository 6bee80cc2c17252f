"""The carry's failures in the live services (issue 12): the supervisor draws the episode's failure from
its seed and reports it, the simulated cell applies it in its phase of the carry without looking at the
part, and the drop monitor sees a part it loses. Every service in one process, fast pacing, the
scripted planner and corrector."""

from schemas import codec
from schemas.messages import CarryFailure, EpisodeOptions, Mode, Perturbation, ServiceStatus, StatusQuery
from selfvla.bus_client import query
from selfvla.ctl import start_episode, wait_for_report
from services.common.carry_failure import draw_carry_failure

from .conftest import start_all
from .episodes import ALL, fast_cell, run_episode
from .test_drop_over_the_carry import Watch


def _carry_failures(session, cell) -> int:
    status = query(session, cell.keys.service_status("robot_bridge"), StatusQuery(), ServiceStatus, 5.0)
    return int(status.extra["carry_failures"])


def test_the_supervisor_draws_the_failure_from_the_seed_and_the_cell_applies_it_once(session):
    cell = fast_cell(supervisor={"max_corrector_attempts": 1})
    with start_all(session, cell, ALL):
        report = run_episode(session, cell, "ram", seed=3, options=EpisodeOptions(knock_out="transport"))
        applied = _carry_failures(session, cell)
        plain = run_episode(session, cell, "ram", seed=3)  # none asked for: none applied, none reported
        assert _carry_failures(session, cell) == applied
    assert report.carry_failure == draw_carry_failure(3, "transport")
    assert applied == 1 and plain.carry_failure is None and plain.final_success, plain


def test_a_grip_lost_in_the_lift_is_a_drop_and_the_corrector_takes_over(session):
    # A pad friction a thousandth of the grip's: nothing holds a 30 g module on that.
    slip = CarryFailure(kind="slip", phase="lift", at_m=0.02, friction_scale=1e-3)
    cell = fast_cell(supervisor={"max_corrector_attempts": 1})
    with start_all(session, cell, ALL) as services:
        watch = Watch(session, cell, services[0])
        try:
            reply = start_episode(session, cell, "ram", "selfvla", 3, None, wait_ready_s=60.0)
            assert reply.ok, reply.message
            # after the reset (done before the reply), as the world would: the cell holds it for the carry
            session.put(cell.keys.sim_perturb, codec.encode(Perturbation(kind="carry_failure", failure=slip)))
            report = wait_for_report(session, cell, reply.episode_id, 600)
        finally:
            watch.close()
        assert _carry_failures(session, cell) == 1
    assert watch.drops, "no drop event for the grip lost in the lift"
    at_drop = min(watch.samples, key=lambda s: abs(s[0] - watch.drops[0].t))
    assert at_drop[3] == "lift", at_drop  # seen in the lift, where the grip went
    modes = [e.mode for e in report.timeline]
    assert modes[:3] == [Mode.PLANNER, Mode.SKILL, Mode.CORRECTOR], report
