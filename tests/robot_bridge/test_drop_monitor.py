import pytest

from services.robot_bridge.drop_monitor import DropMonitor, DropMonitorConfig, DropMonitorError, DropReason

PERIOD = 0.02


def feed(monitor, widths, flags=None, t0=0.0):
    flags = flags or [True] * len(widths)
    return [monitor.update(t0 + i * PERIOD, w, f) for i, (w, f) in enumerate(zip(widths, flags, strict=True))]


def test_width_drop_reported_once_on_the_first_bad_sample():
    m = DropMonitor()
    m.arm(0.040)
    events = feed(m, [0.040, 0.0395, 0.030, 0.020, 0.0])
    fired = [e for e in events if e is not None]
    assert len(fired) == 1 and events[2] is fired[0]
    assert fired[0].reason is DropReason.WIDTH and fired[0].held_width == 0.040 and fired[0].width == 0.030
    assert fired[0].t == pytest.approx(2 * PERIOD)


def test_empty_width_and_object_flag():
    m = DropMonitor()
    m.arm(0.0035)
    assert feed(m, [0.0005])[0].reason is DropReason.EMPTY
    m.arm(0.040)
    # the latched flag lost and the fingers closed 1.2 mm (a slip, before the 3 mm width threshold)
    events = feed(m, [0.040, 0.040, 0.0388], [True, True, False])
    assert events[:2] == [None, None] and events[2].reason is DropReason.OBJECT_LOST


def test_flag_lost_while_the_part_stays_between_the_pads_is_no_drop():
    # A part held on its edge pressed on the tray floor before the release slides up between the pads:
    # the fingers shift by a fraction of a millimetre either way and the flag is lost for a moment.
    m = DropMonitor()
    m.arm(0.0054)
    events = feed(m, [0.0054, 0.0050, 0.0057, 0.0057], [True, False, False, True])
    assert events == [None] * 4
    m.observe(0.0043)  # ...until the fingers close on after it, between two ticks
    assert m.update(4 * PERIOD, 0.0047, False).reason is DropReason.OBJECT_LOST


def test_arm_captures_last_width_and_rearm_fires_again():
    m = DropMonitor()
    feed(m, [0.025])
    m.arm()
    assert feed(m, [0.025, 0.010])[1].width == 0.010
    assert all(e is None for e in feed(m, [0.0, 0.0]))  # once per arming
    m.arm(0.025)
    assert feed(m, [0.0])[0] is not None


def test_disarmed_never_fires_and_debounce_delays():
    m = DropMonitor(DropMonitorConfig(debounce=3))
    assert all(e is None for e in feed(m, [0.0] * 5))
    m.arm(0.040)
    events = feed(m, [0.0, 0.0, 0.040, 0.0, 0.0, 0.0])
    assert [e is not None for e in events] == [False, False, False, False, False, True]
    m.disarm()
    assert not m.armed


def test_jitter_statistics():
    m = DropMonitor()
    for t in [0.0, 0.02, 0.041, 0.060, 0.080]:
        m.update(t, 0.04, True)
    stats = m.jitter()
    assert stats.samples == 4 and stats.mean == pytest.approx(0.02)
    assert stats.max_abs_error == pytest.approx(0.001)


def test_invalid_config_and_arming():
    with pytest.raises(DropMonitorError):
        DropMonitorConfig(period=0.0)
    with pytest.raises(DropMonitorError):
        DropMonitorConfig(debounce=0)
    with pytest.raises(ValueError):
        DropMonitor().arm()  # no width measured yet


def test_the_latched_object_flag_lost_fires_at_the_next_tick():
    monitor = DropMonitor(DropMonitorConfig())
    monitor.arm(0.04)
    assert monitor.update(0.00, 0.04, True) is None
    event = monitor.update(0.02, 0.0388, False)  # gOBJ left 2: the fingers moved on, closing
    assert event is not None and event.reason is DropReason.OBJECT_LOST
    assert monitor.update(0.04, 0.0388, False) is None  # once per arming
    flagless = DropMonitor(DropMonitorConfig(use_object_flag=False))
    flagless.arm(0.04)
    assert flagless.update(0.0, 0.04, False) is None
    assert flagless.update(0.02, 0.02, False).reason is DropReason.WIDTH


def test_a_width_excursion_between_ticks_is_judged_at_the_next_tick():
    monitor = DropMonitor(DropMonitorConfig())
    monitor.arm(0.04)
    monitor.observe(0.035)  # closed past the threshold, then bounced back before the tick
    event = monitor.update(0.02, 0.0395, True)
    assert event is not None and event.reason is DropReason.WIDTH
    monitor.arm(0.04)
    monitor.observe(0.030)
    monitor.arm(0.04)  # arming forgets what was observed before it
    assert monitor.update(0.04, 0.04, True) is None
    assert monitor.update(0.06, float("nan"), True) is None  # a NaN width is no drop by itself
