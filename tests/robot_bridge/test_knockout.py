"""The knock-out "in transport" trigger the bridge and the recorder share."""

import numpy as np

from services.robot_bridge.sim.knockout import TransportKnockOut


def test_fires_once_the_part_is_carried_the_distance_into_the_transport():
    knockout = TransportKnockOut(0.10)
    assert not knockout.due(True, np.zeros(3))  # not scheduled: never
    knockout.schedule()
    assert not knockout.due(False, np.array([5.0, 0.0, 0.0]))  # monitor off: the lift has not begun
    assert not knockout.due(True, np.array([1.0, 0.0, 0.0]))  # armed here, at the grasp
    assert not knockout.due(True, np.array([1.0, 0.0, 0.15]))  # the lift goes straight up
    assert not knockout.due(True, np.array([1.0, 0.099, 0.15]))
    assert knockout.due(True, np.array([1.0, 0.101, 0.15]))  # 10 cm into the transport
    assert not knockout.pending and not knockout.due(True, np.array([2.0, 0.0, 0.0]))  # once


def test_a_disarmed_monitor_restarts_the_distance():
    knockout = TransportKnockOut(0.10)
    knockout.schedule()
    assert not knockout.due(True, np.zeros(3))
    assert not knockout.due(False, np.array([0.2, 0.0, 0.0]))  # e.g. a pick re-armed later
    assert not knockout.due(True, np.array([0.2, 0.0, 0.0]))
    assert not knockout.due(True, np.array([0.25, 0.0, 0.0]))
    assert knockout.due(True, np.array([0.31, 0.0, 0.0]))
