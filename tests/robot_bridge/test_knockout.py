"""When the carry's failures happen: the fixed knock-out "in transport", and the drawn failures'
trigger, on the TCP's path while the drop monitor is armed."""

import numpy as np

from schemas.messages import CarryFailure
from services.robot_bridge.sim.knockout import DESCENT_BEGUN_M, LIFT_END_M, CarryFailureTrigger

FIXED = CarryFailure(kind="push", phase="transport", at_m=0.10)  # the bridge's fixed knock-out, 10 cm in


def test_fires_once_the_part_is_carried_the_distance_into_the_transport():
    knockout = CarryFailureTrigger()
    assert not knockout.due(True, np.zeros(3))  # not scheduled: never
    knockout.schedule(FIXED)
    assert not knockout.due(False, np.array([5.0, 0.0, 0.0]))  # monitor off: the lift has not begun
    assert not knockout.due(True, np.array([1.0, 0.0, 0.0]))  # armed here, at the grasp
    assert not knockout.due(True, np.array([1.0, 0.0, 0.15]))  # the lift goes straight up
    assert not knockout.due(True, np.array([1.0, 0.099, 0.15]))
    assert knockout.due(True, np.array([1.0, 0.101, 0.15]))  # 10 cm into the transport
    assert not knockout.pending and not knockout.due(True, np.array([2.0, 0.0, 0.0]))  # once


def test_a_disarmed_monitor_restarts_the_distance():
    knockout = CarryFailureTrigger()
    knockout.schedule(FIXED)
    assert not knockout.due(True, np.zeros(3))
    assert not knockout.due(False, np.array([0.2, 0.0, 0.0]))  # e.g. a pick re-armed later
    assert not knockout.due(True, np.array([0.2, 0.0, 0.0]))
    assert not knockout.due(True, np.array([0.25, 0.0, 0.0]))
    assert knockout.due(True, np.array([0.31, 0.0, 0.0]))


def _failure(phase, at_m):
    return CarryFailure(kind="push", phase=phase, at_m=at_m)


def _carry(trigger, path, armed=True):
    """The index along ``path`` (TCP positions) at which the trigger fires, or None."""
    for i, p in enumerate(path):
        if trigger.due(armed, np.asarray(p, dtype=float)) is not None:
            return i
    return None


# A carry like the skills': 7 cm straight up from the grasp, 25 cm across while rising 3 cm, 12 cm down.
LIFT = [(0.0, 0.0, 0.10 + 0.001 * k) for k in range(71)]
TRANSPORT = [(0.001 * k, 0.0, 0.17 + 0.03 * k / 250) for k in range(1, 251)]
DESCENT = [(0.25, 0.0, 0.20 - 0.001 * k) for k in range(1, 121)]
CARRY = LIFT + TRANSPORT + DESCENT


def test_a_lift_failure_happens_at_its_rise_or_where_the_lift_ends():
    trigger = CarryFailureTrigger()
    trigger.schedule(_failure("lift", 0.03))
    assert CARRY[_carry(trigger, CARRY)][2] == 0.13  # 3 cm above where the monitor armed
    assert not trigger.pending and _carry(trigger, CARRY) is None  # once
    trigger.schedule(_failure("lift", 0.09))  # higher than the lift goes: where the TCP leaves sideways
    i = _carry(trigger, CARRY)
    assert len(LIFT) <= i < len(LIFT) + 15 and abs(CARRY[i][0] - LIFT_END_M) < 0.0015


def test_a_transport_failure_happens_at_its_distance_or_where_the_descent_begins():
    trigger = CarryFailureTrigger()
    trigger.schedule(_failure("transport", 0.12))
    assert abs(CARRY[_carry(trigger, CARRY)][0] - 0.12) < 0.0015
    trigger.schedule(_failure("transport", 0.40))  # farther than the transport goes
    i = _carry(trigger, CARRY)
    assert len(LIFT) + len(TRANSPORT) <= i and CARRY[i][2] <= 0.20 - DESCENT_BEGUN_M + 1e-9


def test_a_descent_failure_happens_at_its_depth_below_the_carrys_top():
    trigger = CarryFailureTrigger()
    trigger.schedule(_failure("descent", 0.05))
    assert abs(CARRY[_carry(trigger, CARRY)][2] - 0.15) < 0.0015  # 5 cm below the top (0.20)
    trigger.schedule(_failure("descent", 0.03))
    assert _carry(trigger, LIFT[::-1]) is None  # going down before any transport is no descent
    trigger.schedule(_failure("descent", 0.5))  # deeper than the descent: never
    assert _carry(trigger, CARRY) is None and trigger.pending


def test_nothing_happens_while_the_monitor_is_off_and_a_new_arming_measures_again():
    trigger = CarryFailureTrigger()
    trigger.schedule(_failure("lift", 0.03))
    assert _carry(trigger, CARRY, armed=False) is None and trigger.pending
    assert trigger.due(True, np.array([0.0, 0.0, 0.30])) is None  # armed here, high up (a resumed carry)
    assert trigger.due(True, np.array([0.0, 0.0, 0.32])) is None
    assert trigger.due(True, np.array([0.0, 0.0, 0.331])) is not None
    trigger.schedule(_failure("lift", 0.03))
    trigger.schedule(None)  # a reset: no failure left over for the next episode
    assert _carry(trigger, CARRY) is None
