"""The bridge refuses and reports commands that would leave its limits, stops on a stale servo stream,
and never runs ahead of the wall clock in real-time pacing."""

import threading
import time

import pytest
import zenoh

from geometry import pose as P
from schemas import codec
from schemas.messages import CommandRejected, Mode, ModeAnnouncement, Observation, PathCommand, PathWaypoint, ServoChunk
from services.common.config import load_config
from services.common.session import in_process_config
from services.robot_bridge.motion import MotionState
from services.robot_bridge.service import BridgeService

from .conftest import start_all, wait_until
from .episodes import fast_cell


@pytest.fixture
def bridge_on_bus():
    yield from _bridge_with_the_planner_in_control(fast_cell())


@pytest.fixture
def realtime_bridge_on_bus():
    """For chunks sent unasked: in fast pacing the bridge applies only a policy's answers to the
    observations it asked (tests/integration/test_fast_pacing.py)."""
    yield from _bridge_with_the_planner_in_control(load_config(None))


def _bridge_with_the_planner_in_control(cell):
    session = zenoh.open(in_process_config())
    with start_all(session, cell, (BridgeService,)) as (bridge,):
        rejected = session.declare_subscriber(cell.keys.event_rejected, zenoh.handlers.FifoChannel(16))
        session.put(cell.keys.supervisor_mode, codec.encode(
            ModeAnnouncement(mode=Mode.PLANNER, epoch=1, controller="planner", t=0.0)))
        assert wait_until(lambda: bridge.core.authority.epoch == 1)
        yield session, cell, bridge, rejected
    session.close()


def _rejection(sub, timeout=20.0) -> CommandRejected:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if (s := sub.try_recv()) is not None:
            return codec.decode(s.payload.to_bytes(), CommandRejected)
        time.sleep(0.01)
    raise AssertionError("no rejection event")


def test_servo_chunk_leaving_the_workspace_is_refused(realtime_bridge_on_bus):
    session, cell, bridge, rejected = realtime_bridge_on_bus
    down = [[0.0, 0.0, -0.02, 0.0, 0.0, 0.0, 0.0]] * 40  # 80 cm down: through the table
    session.put(cell.keys.cmd_servo, codec.encode(ServoChunk(source="planner", epoch=1, obs_seq=0, dt=0.1, steps=down)))
    event = _rejection(rejected)
    assert "workspace" in event.reason
    assert bridge.counters.rejected_by_reason["workspace"] == 1 and not bridge.core.moving


def test_too_fast_servo_chunk_is_refused(realtime_bridge_on_bus):
    session, cell, bridge, rejected = realtime_bridge_on_bus
    fast = [[0.02, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]] * 3  # 2 m/s at dt 0.01
    session.put(cell.keys.cmd_servo,
                codec.encode(ServoChunk(source="planner", epoch=1, obs_seq=0, dt=0.01, steps=fast)))
    assert "m/s" in _rejection(rejected).reason
    assert bridge.counters.rejected_by_reason["limits"] == 1


def test_path_beyond_speed_limit_is_refused(bridge_on_bus):
    session, cell, bridge, rejected = bridge_on_bus
    session.put(cell.keys.supervisor_mode, codec.encode(
        ModeAnnouncement(mode=Mode.SKILL, epoch=2, controller="skills", t=0.0)))
    assert wait_until(lambda: bridge.core.authority.epoch == 2)
    pose = list(map(float, bridge.core.robot.tcp_pose()))
    session.put(cell.keys.cmd_path, codec.encode(PathCommand(source="skills", epoch=2, path_id="fast", waypoints=[
        PathWaypoint(pose=pose, speed=2.5, accel=1.0, blend=0.0)])))
    assert "beyond" in _rejection(rejected).reason


def test_servo_stream_that_goes_quiet_is_stopped_by_the_watchdog(realtime_bridge_on_bus):
    session, cell, bridge, _ = realtime_bridge_on_bus
    step = [[0.002, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]]
    session.put(cell.keys.cmd_servo, codec.encode(ServoChunk(source="planner", epoch=1, obs_seq=0, dt=0.5, steps=step)))
    assert wait_until(lambda: bridge.core.executor.state is MotionState.SERVO)
    assert wait_until(lambda: bridge.core.watchdog.expiries == 1, timeout=60)
    assert wait_until(lambda: not bridge.core.moving)


def test_realtime_pacing_never_runs_ahead_of_the_wall_clock():
    session = zenoh.open(in_process_config())
    cell = load_config(None)
    with start_all(session, cell, (BridgeService,)) as (bridge,):
        assert wait_until(lambda: bridge.core.robot.time > 0.35)
        sim0, wall0 = bridge.core.robot.time, time.monotonic()
        time.sleep(1.0)
        advanced, elapsed = bridge.core.robot.time - sim0, time.monotonic() - wall0
    session.close()
    assert 0.0 < advanced <= elapsed + 0.05


THROUGH_THE_TABLE = [[0.0, 0.0, -0.02, 0.0, 0.0, 0.0, 0.0]] * 40  # 80 cm down: refused on arrival
# 8 cm out per chunk along +x from home (x 0.1 m): past x ~0.7 m beyond the UR5e's reach, inside the workspace
OUT_OF_REACH = [[0.02, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]] * 4


@pytest.mark.parametrize("down, kind", [(THROUGH_THE_TABLE, "workspace"), (OUT_OF_REACH, "joint_limits")])
def test_fast_pacing_runs_on_while_the_policy_answers_with_refused_chunks(bridge_on_bus, down, kind):
    """A learned policy that keeps asking for a chunk the arm cannot follow: through the table (refused on
    arrival), or out of reach (accepted, then a setpoint the arm cannot reach stops it, at the edge of
    its reach, where it stays: no other IK branch, no joint faster than the arm's). Each is announced,
    and the robot clock still runs on, an observation period per answer (it stood still before, so the
    supervisor's phase limits never fired)."""
    session, cell, bridge, rejected = bridge_on_bus
    home = bridge.core.robot.tcp_pose().copy()
    announced = []

    observations = session.declare_subscriber(cell.keys.robot_obs, zenoh.handlers.FifoChannel(64))
    stop = threading.Event()

    def policy():
        while not stop.is_set():
            while (event := rejected.try_recv()) is not None:  # drained: a full bounded channel would hold
                announced.append(codec.decode(event.payload.to_bytes(), CommandRejected))  # up the publisher
            if (sample := observations.try_recv()) is None:
                time.sleep(0.005)
                continue
            obs = codec.decode(sample.payload.to_bytes(), Observation)
            session.put(cell.keys.cmd_servo, codec.encode(
                ServoChunk(source="planner", epoch=1, obs_seq=obs.seq, dt=0.1, steps=down)))

    answering = threading.Thread(target=policy, daemon=True)
    answering.start()
    try:
        start = bridge.core.robot.time
        assert wait_until(lambda: bridge.counters.rejected_by_reason[kind] >= 10, timeout=120)
        assert wait_until(lambda: bridge.core.robot.time > start + 1.0, timeout=60), bridge.core.robot.time
    finally:
        stop.set()
        answering.join()
        observations.undeclare()
    refused = bridge.counters.rejected_by_reason[kind]
    period = 1.0 / bridge.config.core.obs_hz
    assert bridge.core.robot.time - start >= 0.9 * period * (refused - 1), (refused, bridge.core.robot.time - start)
    tcp = bridge.core.robot.tcp_pose()
    if kind == "joint_limits":  # held at the edge of the reach, pointing down as at home
        assert 0.6 < tcp[0] < 0.75 and abs(tcp[1] - home[1]) < 0.01 and abs(tcp[2] - home[2]) < 0.01, tcp
    assert P.rotation_angle(P.orientation_error(home, tcp)) < 0.05, tcp
    mine = [e for e in announced if e.kind == kind]
    assert mine and {e.source for e in mine} == {"planner"}
    assert [e.seq for e in mine] == sorted({e.seq for e in mine})  # numbered, so a counter sees what it missed


def test_fast_pacing_runs_on_when_the_policy_does_not_answer(bridge_on_bus):
    """A policy that listens but never answers: after each wait the robot clock runs on as long as the
    wall clock did, so the supervisor's limits, timed on it, still end the phase."""
    session, cell, bridge, _ = bridge_on_bus
    # a ring: a full FIFO nobody drains would hold up the bridge's publisher in this in-process session
    listener = session.declare_subscriber(cell.keys.robot_obs, zenoh.handlers.RingChannel(4))
    try:
        start = bridge.core.robot.time
        wait = bridge.config.fast_wait_s
        assert wait_until(lambda: bridge.core.robot.time > start + 2 * wait, timeout=60), bridge.core.robot.time
        assert bridge.counters.last_error == "fast pacing: no policy answer in time"
    finally:
        listener.undeclare()
