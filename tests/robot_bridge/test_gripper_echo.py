"""The simulated 2F-85: its drive (reference at the speed setting, bounded lead), its status (gPO counts,
latched gOBJ) and the drop monitor reading it."""

import numpy as np
import pytest

from services.robot_bridge.drop_monitor import DropMonitor, DropMonitorConfig, DropReason
from services.robot_bridge.sim.gripper_echo import DriveConfig, EchoConfig, FingerDrive, GripperEcho
from services.robot_bridge.ur.robotiq import GripperCalibration, ObjectStatus

CAL = GripperCalibration(open_width_m=0.085, closed_width_m=0.0)
COUNT_M = 0.085 / 255
CLOSED_FREE_GAP = 0.0  # command 1 in free air: the pads meet
DT = 0.002  # s per sample (the bridge's control period)


def closed_on(echo: GripperEcho, width: float, samples: int = 10) -> None:
    echo.request(1.0, CLOSED_FREE_GAP)
    for _ in range(samples):
        echo.update(width, 0.0)


def test_counts_are_the_quantised_gap_and_a_held_part_latches_gobj_2():
    echo = GripperEcho(CAL)
    echo.request(1.0, CLOSED_FREE_GAP)
    assert echo.object_status == ObjectStatus.MOVING
    echo.update(0.05, 2.0)  # closing fast
    assert echo.object_status == ObjectStatus.MOVING and echo.position_counts == round((0.085 - 0.05) / COUNT_M)
    closed_on(echo, 0.0301)
    assert echo.object_detected and echo.position_counts == 165
    assert abs(echo.width_m - 0.0301) <= COUNT_M / 2  # the bridge reads the gap to a count
    for wobble in (0.0004, -0.0006, 0.0005):  # shaken in transport, pressed on the tray floor: 1-2 counts
        echo.update(0.0301 + wobble, 0.3)
        assert echo.object_detected
    echo.update(0.0301 - 4 * COUNT_M, 0.5)  # the fingers moved on: slipping out
    assert echo.object_status == ObjectStatus.MOVING
    for _ in range(5):
        echo.update(0.0001, 0.0)
    assert echo.object_status == ObjectStatus.AT_POSITION and not echo.object_detected


def test_a_narrower_hold_after_a_slip_is_held_again_and_a_new_request_restarts():
    echo = GripperEcho(CAL)
    closed_on(echo, 0.030)
    closed_on(echo, 0.030)  # the same request again is no new motion
    assert echo.object_detected
    echo.update(0.027, 0.5)
    assert not echo.object_detected
    for _ in range(3):
        echo.update(0.020, 0.0)  # caught on an edge
    assert echo.object_detected
    echo.request(0.0, 0.085)  # the release
    assert echo.object_status == ObjectStatus.MOVING
    for _ in range(3):
        echo.update(0.085, 0.0)
    assert echo.object_status == ObjectStatus.AT_POSITION


def test_stopped_while_opening_is_gobj_1_never_a_held_part():
    echo = GripperEcho(CAL)
    closed_on(echo, 0.0)
    echo.request(0.0, 0.085)
    for _ in range(4):
        echo.update(0.04, 0.0)  # blocked half open
    assert echo.object_status == ObjectStatus.STOPPED_OPENING and not echo.object_detected


def test_closed_on_nothing_is_at_position():
    echo = GripperEcho(CAL, EchoConfig(empty_gap_m=0.0015))
    echo.request(1.0, 0.0026)
    for _ in range(5):
        echo.update(0.0005, 0.0)  # the pads met short of the free-air table's last point
    assert echo.object_status == ObjectStatus.AT_POSITION


@pytest.mark.parametrize("seed", range(5))
def test_a_slip_read_through_the_echo_is_reported_within_one_period_and_one_sample(seed):
    """The bridge's loop: one sample per control period, the monitor ticked every 10th (50 Hz). The part
    slips out at a drawn moment and the fingers close on at the 2F-85's speed (150 mm/s)."""
    rng = np.random.default_rng(seed)
    period = DropMonitorConfig().period
    for _ in range(20):
        echo, monitor = GripperEcho(CAL), DropMonitor()
        closed_on(echo, 0.0301)
        monitor.update(0.0, echo.width_m, echo.object_detected)
        monitor.arm()
        slip_at = rng.uniform(0.05, 0.25)
        gap, shown, event = 0.0301, None, None
        for step in range(1, 400):
            t = step * DT
            moving = t >= slip_at and gap > 0.0
            if moving:
                gap = max(0.0, gap - 0.150 * DT)
            echo.update(gap, 3.0 if moving else 0.0)
            if shown is None and not echo.object_detected:
                shown = t  # the first sample in which the gripper reports the loss
            if step % 10 == 0:
                event = monitor.update(t, echo.width_m, echo.object_detected)
                if event is not None:
                    break
            else:
                monitor.observe(echo.width_m)
        assert event is not None and event.reason in (DropReason.OBJECT_LOST, DropReason.WIDTH)
        assert shown is not None and shown - slip_at < 0.01  # the echo shows it within a few counts
        assert event.t - shown <= period + DT + 1e-9


DRIVE = DriveConfig(speed_ctrl_s=450.0, lead_ctrl=8.0)


def test_the_drive_moves_its_reference_at_the_speed_setting_to_the_request():
    drive = FingerDrive(DRIVE, DT)
    drive.request(255.0)
    refs = [drive.step(fingers_ctrl=drive.reference) for _ in range(400)]  # fingers that keep up
    assert refs[0] == pytest.approx(450.0 * DT) and refs[99] == pytest.approx(100 * 450.0 * DT)
    assert refs[-1] == 255.0  # and stops there
    drive.request(0.0)
    assert drive.step(fingers_ctrl=255.0) == pytest.approx(255.0 - 450.0 * DT)


def test_blocked_fingers_hold_the_reference_a_lead_ahead_and_freed_ones_move_on_at_once():
    drive = FingerDrive(DRIVE, DT)
    drive.request(255.0)
    for _ in range(400):
        drive.step(fingers_ctrl=240.0)  # stopped on a part at 240
    assert drive.reference == pytest.approx(248.0)  # no wind-up to the request: the lead, then no further
    # the part slips out: the reference is already the lead ahead (the full force on the fingers at once),
    # stays at most that ahead while they move, and runs on at the speed setting once they keep up
    assert drive.step(fingers_ctrl=240.5) == pytest.approx(248.5)
    assert drive.step(fingers_ctrl=248.0) == pytest.approx(248.5 + 450.0 * DT)
    # opening is bounded the same way: fingers held closed do not let the reference run off
    drive.request(0.0)
    for _ in range(400):
        drive.step(fingers_ctrl=100.0)
    assert drive.reference == pytest.approx(92.0)
