import pytest

from services.robot_bridge.watchdog import CommandWatchdog, WatchdogConfig, WatchdogError


def test_expires_once_after_the_period_without_kicks():
    w = CommandWatchdog(WatchdogConfig(period=0.3))
    w.set_required(True, 0.0)
    assert not w.check(0.29)
    assert w.check(0.30)
    assert not w.check(0.5) and w.expiries == 1


def test_kicks_keep_it_alive_and_rearm_it():
    w = CommandWatchdog(WatchdogConfig(period=0.3))
    w.set_required(True, 0.0)
    for t in [0.1, 0.3, 0.5]:
        w.kick(t)
        assert not w.check(t + 0.2)
    assert w.check(0.8)
    w.kick(1.0)
    assert w.check(1.3) and w.expiries == 2


def test_paths_and_idle_need_no_kicks():
    w = CommandWatchdog()
    assert not w.check(100.0)
    w.set_required(True, 0.0)
    w.set_required(False, 0.1)
    assert not w.required and not w.check(10.0)


def test_invalid_period():
    with pytest.raises(WatchdogError):
        WatchdogConfig(period=-1.0)
