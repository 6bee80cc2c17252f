"""The Robotiq 2F-85 on its URCap socket: the pure protocol and calibration, then the client against the
fake URCap over a real loopback socket (a free port per test, so parallel workers never collide), and
one run on the simulated cell's gripper."""

from __future__ import annotations

import socket
import threading
import time
from collections.abc import Callable

import pytest
from hypothesis import given
from hypothesis import strategies as st
from pydantic import ValidationError

from services.robot_bridge.ur.robotiq import (
    GripperCalibration,
    ObjectStatus,
    RobotiqClient,
    RobotiqConnectionError,
    RobotiqGripper,
    RobotiqProtocolError,
    RobotiqTimeout,
    RobotiqUnavailable,
    RobotiqValueError,
    format_get,
    format_set,
    parse_get_reply,
)
from tests.fake_ur.robotiq import KinematicGripperModel, RobotiqServer, SimGripperModel

TIMEOUT_S = 0.5  # the client's socket timeout in these tests
POLL_HZ = 200.0


class ManualClock:
    def __init__(self) -> None:
        self.now = 0.0

    def __call__(self) -> float:
        return self.now

    def advance(self, dt: float) -> None:
        self.now += dt


def wait_until(predicate: Callable[[], bool], timeout_s: float = 10.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.002)
    return predicate()


# --- protocol --------------------------------------------------------------------------------------


def test_set_line_carries_several_variables_in_order():
    assert format_set({"POS": 128, "SPE": 255, "FOR": 150, "GTO": 1}) == b"SET POS 128 SPE 255 FOR 150 GTO 1\n"


def test_get_line():
    assert format_get("POS") == b"GET POS\n"
    with pytest.raises(RobotiqValueError):
        format_get("POS\nSET ACT 0")


@pytest.mark.parametrize("values", [{"POS": 256}, {"POS": -1}, {"POS": 1.5}, {"POS": True}, {"pos": 1}, {}])
def test_set_refuses_what_is_not_a_register_value(values):
    with pytest.raises(RobotiqValueError):
        format_set(values)


def test_get_reply_parses_the_value():
    assert parse_get_reply("POS", "POS 128") == 128
    assert parse_get_reply("FLT", "FLT 00") == 0
    assert parse_get_reply("FLT", "FLT 0E") == 0x0E


def test_question_mark_reply_is_unavailable_not_malformed():
    with pytest.raises(RobotiqUnavailable, match="GET POS"):
        parse_get_reply("POS", "POS ?")


@pytest.mark.parametrize("line", ["OBJ 3", "POS", "POS 12 13", "POS abc", "POS 300", "POS -3", "ack"])
def test_malformed_get_reply_is_a_protocol_error(line):
    with pytest.raises(RobotiqProtocolError, match="GET POS"):
        parse_get_reply("POS", line)


# --- calibration -----------------------------------------------------------------------------------

CAL = GripperCalibration(open_counts=3, closed_counts=229, open_width_m=0.085, closed_width_m=0.0)


def test_calibration_maps_the_stroke_ends():
    assert CAL.width_m(3) == pytest.approx(0.085)
    assert CAL.width_m(229) == pytest.approx(0.0)
    assert CAL.counts(0.085) == 3 and CAL.counts(0.0) == 229
    assert CAL.counts_from_command(0.0) == 3 and CAL.counts_from_command(1.0) == 229
    assert CAL.counts_from_command(0.5) == 116


def test_calibration_clips_outside_the_stroke():
    assert CAL.width_m(0) == pytest.approx(0.085) and CAL.width_m(255) == pytest.approx(0.0)
    assert CAL.counts_from_command(-0.5) == 3 and CAL.counts_from_command(1.5) == 229
    assert CAL.counts(0.2) == 3 and CAL.counts(-0.01) == 229


@given(st.integers(min_value=3, max_value=229))
def test_counts_of_the_width_of_counts_is_the_same_counts(counts):
    assert CAL.counts(CAL.width_m(counts)) == counts


@given(st.floats(min_value=0.0, max_value=1.0))
def test_command_round_trips_within_one_count(command):
    assert abs(CAL.command_from_counts(CAL.counts_from_command(command)) - command) <= 0.5 / (229 - 3) + 1e-12


@pytest.mark.parametrize("fields", [{"open_counts": 200, "closed_counts": 100}, {"open_width_m": 0.0},
                                    {"closed_counts": 256}])
def test_calibration_validates(fields):
    with pytest.raises(ValidationError):
        GripperCalibration(**fields)


def test_command_must_be_finite():
    with pytest.raises(RobotiqValueError):
        CAL.counts_from_command(float("nan"))


# --- client against the fake URCap -----------------------------------------------------------------


@pytest.fixture
def clock():
    return ManualClock()


@pytest.fixture
def model(clock):
    return KinematicGripperModel(clock=clock)


@pytest.fixture
def serve(request):
    """Start a fake URCap on a free port in front of a model; stopped at the test's end."""

    def start(model) -> RobotiqServer:
        server = RobotiqServer(model, port=0).start()
        request.addfinalizer(server.close)
        return server

    return start


@pytest.fixture
def connect(request):
    def open_client(port: int, timeout_s: float = TIMEOUT_S) -> RobotiqClient:
        client = RobotiqClient("127.0.0.1", port, timeout_s=timeout_s, poll_hz=POLL_HZ)
        request.addfinalizer(client.close)
        return client

    return open_client


@pytest.fixture
def client(serve, connect, model):
    return connect(serve(model).port)


def test_activation_waits_for_gsta_3_then_sets_gto(serve, connect):
    model = KinematicGripperModel(activation_s=0.1)
    client = connect(serve(model).port)
    assert client.get("STA") == 0
    start = time.monotonic()
    client.activate(timeout_s=2.0)
    assert time.monotonic() - start >= 0.1
    assert client.get_many(("ACT", "STA", "GTO", "FLT")) == {"ACT": 1, "STA": 3, "GTO": 1, "FLT": 0}
    assert wait_until(lambda: client.latest().activation_status == 3)


def test_activation_that_never_completes_times_out(serve, connect):
    client = connect(serve(KinematicGripperModel(activation_s=60.0)).port)
    with pytest.raises(RobotiqTimeout, match="activation"):
        client.activate(timeout_s=0.2)


def test_move_before_activation_is_a_fault(client):
    client.move(100, 255, 100)
    assert client.get("FLT") == 0x07
    assert wait_until(lambda: client.latest().fault_code == 0x07)


def test_move_and_position_echo(client, clock):
    client.activate()
    client.move(128, 255, 150)
    assert client.get_many(("PRE", "SPE", "FOR", "OBJ")) == {"PRE": 128, "SPE": 255, "FOR": 150, "OBJ": 0}
    clock.advance(1.0)
    assert wait_until(lambda: client.latest().position_counts == 128)
    assert client.latest().object_status == ObjectStatus.AT_POSITION


def test_sample_is_recent_and_timestamped(client):
    first = client.latest()
    assert first.healthy
    assert wait_until(lambda: client.latest().t > first.t)
    assert time.monotonic() - client.latest().t < 0.1


def test_closing_on_an_object_latches_gobj_2_and_a_slip_goes_0_then_3(client, model, clock):
    client.activate()
    gripper = RobotiqGripper(client, GripperCalibration(), speed=255, force=100)
    model.set_obstacle(150)
    gripper.set_command(1.0)
    assert wait_until(lambda: client.get("PRE") == 255)  # sent by the poller thread, within a poll period
    clock.advance(1.0)
    assert wait_until(lambda: client.latest().object_status == ObjectStatus.STOPPED_CLOSING)
    assert client.latest().position_counts == 150 and gripper.object_detected()
    assert gripper.width_m() == pytest.approx(0.085 * (1 - 150 / 255))

    # The latch: nothing changes, time passes, the fingers stay stopped on the object.
    for _ in range(5):
        clock.advance(0.5)
        polled = client.latest().t
        assert wait_until(lambda polled=polled: client.latest().t > polled)
        assert client.latest().object_status == ObjectStatus.STOPPED_CLOSING

    # The slip: the object goes, the fingers move on toward the request (0) and reach it (3).
    model.set_obstacle(None)
    assert wait_until(lambda: client.latest().object_status == ObjectStatus.MOVING)
    assert not gripper.object_detected()
    clock.advance(1.0)
    assert wait_until(lambda: client.latest().object_status == ObjectStatus.AT_POSITION)
    assert client.latest().position_counts == 255 and not gripper.object_detected()
    assert gripper.fault() == ""


def test_adapter_maps_commands_through_the_calibration_and_sends_a_request_once(client, clock):
    client.activate()
    gripper = RobotiqGripper(client, GripperCalibration(open_counts=10, closed_counts=210), speed=200, force=50)
    gripper.set_command(1.5)
    assert gripper.command() == 1.0  # at once; the request goes out from the poller thread
    assert wait_until(lambda: client.get_many(("PRE", "SPE", "FOR")) == {"PRE": 210, "SPE": 200, "FOR": 50})
    gripper.set_command(0.5)
    assert wait_until(lambda: client.get("PRE") == 110)
    clock.advance(2.0)
    assert wait_until(lambda: client.latest().object_status == ObjectStatus.AT_POSITION)
    gripper.set_command(0.5)  # the same request again is not a new motion: gOBJ stays 3
    assert client.get("OBJ") == ObjectStatus.AT_POSITION


def test_auto_calibration_reads_the_stroke_ends(serve, connect):
    model = KinematicGripperModel(min_speed_counts_s=3000.0, max_speed_counts_s=5000.0, open_stop_counts=3,
                                  closed_stop_counts=229)
    client = connect(serve(model).port)
    client.activate()
    calibration = client.auto_calibrate(timeout_s=2.0)
    assert (calibration.open_counts, calibration.closed_counts) == (3, 229)


def test_several_clients_share_the_gripper(serve, connect, model):
    server = serve(model)
    first, second = connect(server.port), connect(server.port)
    first.activate()
    first.move(77, 255, 100)
    assert second.get("PRE") == 77


def test_unknown_variable_is_unavailable_and_the_connection_stays(client):
    with pytest.raises(RobotiqUnavailable, match="XYZ"):
        client.get("XYZ")
    assert client.get("STA") == 0 and client.connected


def test_a_server_that_dies_leaves_a_disconnected_sample_within_the_timeout(serve, connect, model):
    server = serve(model)
    client = connect(server.port)
    client.activate()
    gripper = RobotiqGripper(client, GripperCalibration())
    server.close()
    assert wait_until(lambda: not client.latest().connected, TIMEOUT_S)
    assert "gripper socket lost" in gripper.fault()
    with pytest.raises(RobotiqConnectionError):
        client.get("POS")


def test_a_server_that_hangs_leaves_a_disconnected_sample_within_the_timeout(serve, connect, model):
    server = serve(model)
    client = connect(server.port)
    server.freeze()
    start = time.monotonic()
    assert wait_until(lambda: not client.latest().connected, TIMEOUT_S + 0.5)
    assert time.monotonic() - start <= TIMEOUT_S + 2.0 / POLL_HZ + 0.1
    assert "timeout" in client.latest().error


def test_a_stale_sample_is_a_fault(client):
    client.activate()
    assert wait_until(lambda: client.latest().activation_status == 3)
    now = [time.monotonic()]
    gripper = RobotiqGripper(client, GripperCalibration(), max_sample_age_s=0.1, clock=lambda: now[0])
    assert gripper.fault() == ""
    now[0] += 10.0
    assert "old" in gripper.fault()


# --- malformed replies -----------------------------------------------------------------------------


@pytest.fixture
def scripted_server(request):
    """A raw socket server answering every line with ``answer(line)``, for replies the fake never gives."""

    def start(answer: Callable[[str], bytes]) -> int:
        listener = socket.create_server(("127.0.0.1", 0))
        stop = threading.Event()

        def serve() -> None:
            listener.settimeout(0.1)
            while not stop.is_set():
                try:
                    conn, _ = listener.accept()
                except TimeoutError:
                    continue
                except OSError:
                    return
                with conn:
                    conn.settimeout(0.1)
                    buffer = b""
                    while not stop.is_set():
                        try:
                            data = conn.recv(4096)
                        except TimeoutError:
                            continue
                        except OSError:
                            break
                        if not data:
                            break
                        buffer += data
                        *lines, buffer = buffer.split(b"\n")
                        try:
                            for line in lines:
                                conn.sendall(answer(line.decode()))
                        except OSError:
                            break

        thread = threading.Thread(target=serve, daemon=True)
        thread.start()

        def stop_server() -> None:
            stop.set()
            thread.join(2.0)
            listener.close()

        request.addfinalizer(stop_server)
        return listener.getsockname()[1]

    return start


def good_get(line: str) -> bytes:
    name = line.split()[1]
    return f"{name} 3\n".encode()


def test_garbage_get_reply_fails_the_connect_clearly(scripted_server):
    port = scripted_server(lambda line: b"POS twelve\n")
    with pytest.raises(RobotiqProtocolError, match="not an integer"):
        RobotiqClient("127.0.0.1", port, timeout_s=TIMEOUT_S)


def test_reply_for_another_variable_is_a_protocol_error(scripted_server):
    port = scripted_server(lambda line: b"OBJ 3\n")
    with pytest.raises(RobotiqProtocolError, match="expected 'POS"):
        RobotiqClient("127.0.0.1", port, timeout_s=TIMEOUT_S)


def test_a_set_without_ack_is_a_protocol_error_and_drops_the_connection(scripted_server, connect):
    port = scripted_server(lambda line: good_get(line) if line.startswith("GET") else b"nak")
    client = connect(port)
    with pytest.raises(RobotiqProtocolError, match="expected 'ack'"):
        client.move(10, 255, 100)
    assert not client.latest().connected and "ack" in client.latest().error


def test_a_reply_without_line_end_times_out(scripted_server):
    port = scripted_server(lambda line: b"POS 1")
    with pytest.raises(RobotiqConnectionError, match="timeout"):
        RobotiqClient("127.0.0.1", port, timeout_s=0.2)


def test_nothing_listening_is_a_connection_error():
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]  # bound, never listening: connections are refused
        with pytest.raises(RobotiqConnectionError):
            RobotiqClient("127.0.0.1", port, timeout_s=TIMEOUT_S)


# --- the simulated cell's gripper --------------------------------------------------------------------


def test_sim_gripper_closing_on_nothing_ends_at_position_near_closed(serve, connect):
    from services.robot_bridge.sim.setup import make_sim

    sim = make_sim({}, "cpu", "test", 0)
    lock = threading.Lock()
    try:
        client = connect(serve(SimGripperModel(sim, lock)).port)
        client.activate()
        client.move(255, 255, 100)
        moved_at = time.monotonic()
        seen = set()
        deadline = sim.time + 2.0
        while sim.time < deadline:
            with lock:
                sim.step(5)
            time.sleep(0.001)  # let the poller read between steps
            sample = client.latest()
            if sample.t > moved_at:  # read after the move request
                seen.add(sample.object_status)
                if sample.object_status == ObjectStatus.AT_POSITION:
                    break
        assert sample.object_status == ObjectStatus.AT_POSITION, f"gOBJ {sample.object_status} after 2 s sim"
        # A poll reads POS before OBJ, one request each (as the URCap is read), and the sim steps between
        # the two: the echo is judged on the next poll, read wholly after the flag.
        flagged_at, wait_until = sample.t, time.monotonic() + 10.0
        while (sample := client.latest()).t <= flagged_at and time.monotonic() < wait_until:
            time.sleep(0.005)
        assert sample.t > flagged_at, "no poll after the flag within 10 s"
        assert sample.position_counts >= 250
        assert ObjectStatus.STOPPED_CLOSING not in seen and ObjectStatus.MOVING in seen
        assert sim.gripper_width() < 0.003
    finally:
        sim.close()
