"""``selfvla bench sim``'s drop-latency analysis on a made-up truth stream (one sample per 2 ms physics
step): it finds the knock-out as the first step of the last stretch of hard accelerations while the part
is held, the pads' last contact after it, and the held part's highest acceleration before it."""

import pytest

from schemas.messages import DropEvent, GroundTruth
from selfvla.bench_sim import knock_out_times

DT = 0.002
POSE = [0.4, -0.3, 0.15, 3.14159, 0.0, 0.0]


def _truths(kick_at: float, lost_at: float, until: float, accel: float = 120.0):
    """A part carried at 0.25 m/s in x; from ``kick_at`` pushed at ``accel`` m/s^2 in z for 20 ms; the
    pads lose it at ``lost_at``. A second, smaller bump 0.2 s before the kick (a held part's jolt)."""
    out, z, vz = [], 0.15, 0.0
    for i in range(int(until / DT)):
        t = i * DT
        a = accel if kick_at <= t < kick_at + 0.02 else (5.0 if kick_at - 0.2 <= t < kick_at - 0.19 else 0.0)
        vz += a * DT
        z += vz * DT
        out.append(GroundTruth(t=t, seq=i + 1, task="ram", flags={"component_held": t < lost_at},
                               component_pose=[0.4 + 0.25 * t, -0.3, z, *POSE[3:]], pregrasp_pose=POSE,
                               pregrasp_tolerance_m=0.002, grasp_pose=POSE))
    return out


def test_the_knock_out_the_lost_contact_and_the_margin_are_found():
    truths = _truths(kick_at=0.5, lost_at=0.53, until=0.6)
    drop = DropEvent(t=0.58, seq=1, reason="object_lost", width_at_arm=0.004, width=0.0)
    knock_out, contact_lost, held_accel = knock_out_times(truths, drop)
    assert knock_out == pytest.approx(0.5, abs=DT + 1e-9)  # within one physics step
    assert contact_lost == pytest.approx(0.53, abs=DT + 1e-9)
    assert 4.0 < held_accel < 6.0  # the jolt before: well under the knock-out threshold


def test_no_hard_step_while_held_is_no_knock_out():
    truths = _truths(kick_at=0.5, lost_at=0.4, until=0.6)  # the part already out of the pads at the kick
    drop = DropEvent(t=0.58, seq=1, reason="object_lost", width_at_arm=0.004, width=0.0)
    knock_out, contact_lost, _ = knock_out_times(truths, drop)
    assert knock_out is None and contact_lost is None
