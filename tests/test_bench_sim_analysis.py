"""``selfvla bench sim``'s drop-latency analysis on made-up truth and state streams (one sample per 4 ms
control period): the failure is the first step flagged ``component_perturbed``; the part is out of the
fingers from the first step of the last stretch no pad touches it before the event, not at the first
step a pad lets go while it still rattles between them; the echo shows the drop at the first state on
which the drop monitor's own rule holds."""

import pytest

from schemas.examples import robot_state
from schemas.messages import DropEvent, GroundTruth
from selfvla.bench_sim import drop_times, echo_shows_drop
from services.robot_bridge.core import CoreConfig

DT = 0.004
POSE = [0.4, -0.3, 0.15, 3.14159, 0.0, 0.0]


def _truths(failed_at: float | None, touching: list[tuple[float, float]], until: float, first_t: float = 0.0):
    """``touching``: the intervals in which a pad touches the part."""
    out = []
    for i in range(int((until - first_t) / DT)):
        t = first_t + i * DT
        touched = any(a <= t < b for a, b in touching)
        out.append(GroundTruth(t=t, seq=i + 1, task="ram",
                               flags={"component_touched": touched,
                                      "component_perturbed": failed_at is not None and t >= failed_at},
                               component_pose=POSE, pregrasp_pose=POSE, pregrasp_tolerance_m=0.002,
                               grasp_pose=POSE))
    return out


def _drop(t: float) -> DropEvent:
    return DropEvent(t=t, seq=1, reason="object_lost", width_at_arm=0.0033, width=0.0)


def test_the_part_is_out_after_its_last_contact_not_its_first_lost_one():
    # held until 0.5 s, then rattling between the pads (contact flickers) until 0.548, gone after
    touching = [(0.0, 0.508), (0.516, 0.524), (0.532, 0.548)]
    failed_at, part_out = drop_times(_truths(0.5, touching, 0.7), _drop(0.56))
    assert failed_at == pytest.approx(0.5, abs=1e-9)
    assert part_out == pytest.approx(0.548, abs=1e-9)


def test_contact_after_the_event_does_not_count():
    # the part bounces back onto a pad after the event: the stretch up to the event is what counts
    failed_at, part_out = drop_times(_truths(0.5, [(0.0, 0.52), (0.6, 0.62)], 0.7), _drop(0.56))
    assert (failed_at, part_out) == (pytest.approx(0.5), pytest.approx(0.52))


def test_an_event_while_a_pad_still_touches_the_part_has_no_part_out_time():
    failed_at, part_out = drop_times(_truths(0.5, [(0.0, 0.6)], 0.7), _drop(0.56))
    assert failed_at == pytest.approx(0.5) and part_out is None


def test_no_failure_flag_gives_no_times_and_a_previous_clock_is_ignored():
    earlier = _truths(0.1, [(0.0, 0.12)], 0.3)  # the episode before: its failure, before a reset
    now = [m.model_copy(update={"seq": m.seq + len(earlier)}) for m in _truths(None, [(0.0, 0.7)], 0.7)]
    assert drop_times(earlier + now, _drop(0.56)) == (None, None)


def _states(held: float, wedged_open: float, out_at: float, closing_m_s: float, until: float):
    """The echo of fingers holding ``held`` wide, pushed ``wedged_open`` wider from 0.5 s, then closing
    at ``closing_m_s`` once the part is out at ``out_at``; the object flag lost as they move."""
    out = []
    for i in range(int(until / DT)):
        t = i * DT
        width = held if t < 0.5 else held + wedged_open if t < out_at else \
            max(0.0, held + wedged_open - closing_m_s * (t - out_at))
        out.append(robot_state(i + 1).model_copy(update={"t": t, "gripper_width": width,
                                                         "object_detected": t < 0.5}))
    return out


@pytest.mark.parametrize("wedged_open", [0.0, 0.001])
def test_the_echo_shows_the_drop_where_the_monitors_rule_first_holds(wedged_open):
    monitor = CoreConfig().drop_monitor()
    held, out_at, speed = 0.0033, 0.548, 0.15
    states = _states(held, wedged_open, out_at, speed, 0.7)
    shown = echo_shows_drop(states, _drop(0.6), 0.5, monitor)
    # closed past the held width by the flag rule's closure: a wedged-open pair first closes back
    expected = min(s.t for s in states if s.t >= out_at and s.gripper_width <= held - monitor.object_lost_closure)
    assert shown == pytest.approx(expected)
    assert expected - out_at >= (wedged_open + monitor.object_lost_closure) / speed - DT
    assert echo_shows_drop(states, _drop(expected - DT), 0.5, monitor) is None  # not before the event
