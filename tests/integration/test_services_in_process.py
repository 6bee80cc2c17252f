import contextlib
import threading
import time

import msgpack
import numpy as np

from schemas import codec
from schemas.examples import robot_state, servo_chunk
from schemas.keys import SERVICES
from schemas.messages import ControlReply, ControlRequest, Mode, ServiceStatus, ServoChunk, StatusQuery
from selfvla.bus_client import alive_services, query
from services.corrector.service import CorrectorService
from services.planner.service import PlannerService
from services.robot_bridge.service import BridgeService
from services.skills.service import SkillsService
from services.supervisor.service import SupervisorService

from .conftest import wait_until

ALL = (BridgeService, SkillsService, SupervisorService, PlannerService, CorrectorService)


def _status(session, cell, name) -> ServiceStatus:
    return query(session, cell.keys.service_status(name), StatusQuery(), ServiceStatus, 2.0)


def test_all_services_alive_and_report(session, cell, run_services):
    run_services(*ALL)
    assert wait_until(lambda: alive_services(session, cell) == set(SERVICES))
    for name in SERVICES:
        st = _status(session, cell, name)
        assert st.service == name and st.uptime_s >= 0 and st.rejected == 0


def test_bridge_rejects_garbage_and_nan_and_stays_alive(session, cell, run_services):
    (bridge,) = run_services(BridgeService)
    key = cell.keys.cmd_servo
    rng = np.random.default_rng(1)
    session.put(key, rng.integers(0, 256, 300, dtype=np.uint8).tobytes())
    body = servo_chunk(2).model_dump()
    body["steps"][0][0] = float("nan")
    session.put(key, msgpack.packb(["robot.cmd.servo", ServoChunk.VERSION, body], use_bin_type=True))
    session.put(key, msgpack.packb(["robot.cmd.servo", 9, body], use_bin_type=True))
    session.put(key, codec.encode(StatusQuery()))
    assert wait_until(lambda: bridge.counters.rejected >= 4)
    st = _status(session, cell, "robot_bridge")
    assert st.rejected == 4
    assert st.rejected_by_reason == {"malformed": 1, "invalid": 1, "wrong_version": 1, "unexpected_schema": 1}
    assert "robot/cmd/servo" in st.last_error
    assert bridge.accepted == 0


def test_motion_without_authority_is_refused(session, cell, run_services):
    bridge, supervisor = run_services(BridgeService, SupervisorService)
    assert wait_until(lambda: bridge.core.authority.epoch >= 0)
    session.put(cell.keys.cmd_servo, codec.encode(servo_chunk(4)))  # planner has no authority in idle
    assert wait_until(lambda: bridge.counters.rejected_by_reason.get("no_authority") == 1)
    assert bridge.accepted == 0


def test_estop_and_reset_bump_the_epoch(session, cell, run_services):
    (supervisor,) = run_services(SupervisorService)
    ctl = cell.keys.supervisor_ctl
    r1 = query(session, ctl, ControlRequest(command="estop"), ControlReply, 2.0)
    assert r1.ok and r1.mode is Mode.ESTOP
    r2 = query(session, ctl, ControlRequest(command="reset"), ControlReply, 2.0)
    assert r2.ok and r2.mode is Mode.IDLE and r2.epoch > r1.epoch


def test_status_query_with_garbage_is_rejected_not_fatal(session, cell, run_services):
    (skills,) = run_services(SkillsService)
    replies = list(session.get(cell.keys.service_status("skills"), payload=b"\x00\x01junk", timeout=2.0))
    assert replies and replies[0].err is not None
    assert wait_until(lambda: skills.counters.rejected == 1)
    assert _status(session, cell, "skills").rejected == 1


def test_the_supervisor_judges_the_region_on_the_robot_state_stream(session, cell):
    from schemas.messages import GroundTruth

    supervisor = SupervisorService(session, cell)  # its handlers, fed by hand: no loop, no bus
    try:
        for name in SERVICES:
            supervisor.machine.service_alive(name)
        assert supervisor.machine.run(0.0, "ram", mode="e2e").ok
        pregrasp = [0.5, 0.1, 0.2, np.pi, 0.0, 0.0]
        truth = GroundTruth(t=1.0, seq=1, task="ram", flags={}, component_pose=[0.5, 0.1, 0.1, 0, 0, 0],
                            pregrasp_pose=pregrasp, pregrasp_tolerance_m=0.004, grasp_pose=pregrasp)
        supervisor._on_truth("truth", truth)
        state = robot_state(100)  # t = 1.0
        supervisor._on_state("state", state.model_copy(update={"tcp_pose": [0.5, 0.1, 0.23, np.pi, 0, 0]}))
        assert not supervisor.truth_log.region_reached
        stale = robot_state(200).model_copy(update={"tcp_pose": pregrasp})  # 1 s after the truth sample
        supervisor._on_state("state", stale)
        assert not supervisor.truth_log.region_reached  # the part may have moved since
        supervisor._on_state("state", robot_state(110).model_copy(update={"tcp_pose": pregrasp}))
        assert supervisor.truth_log.region_reached
    finally:
        supervisor.close()


@contextlib.contextmanager
def _state_stream(session, cell, tcp_pose=None):
    """Robot states at 100 Hz on the bus, as a bridge publishes them, for the block's duration."""
    stop = threading.Event()
    state = robot_state() if tcp_pose is None else robot_state().model_copy(update={"tcp_pose": tcp_pose})

    def publish() -> None:
        seq = 0
        while not stop.wait(0.01):
            seq += 1
            session.put(cell.keys.robot_state, codec.encode(state.model_copy(update={"seq": seq})))

    thread = threading.Thread(target=publish, daemon=True)
    thread.start()
    try:
        yield
    finally:
        stop.set()
        thread.join()


def _announce(session, cell, epoch: int, controller: str = "skills", mode: Mode = Mode.SKILL) -> None:
    from schemas.messages import ModeAnnouncement

    session.put(cell.keys.supervisor_mode, codec.encode(ModeAnnouncement(
        mode=mode, epoch=epoch, controller=controller, episode_id="ep0001", t=0.0)))


def _invoke(session, cell, epoch: int):
    from schemas.messages import SkillInvoke, SkillInvokeReply

    request = SkillInvoke(skill="ram_removal", episode_id="ep0001", epoch=epoch)
    return query(session, cell.keys.skills_invoke, request, SkillInvokeReply, 5.0)


def test_an_invocation_that_overtook_its_announcement_waits_for_it(session, cell, run_services):
    from concurrent.futures import ThreadPoolExecutor

    (skills,) = run_services(SkillsService)
    with _state_stream(session, cell), ThreadPoolExecutor(1) as pool:
        early = pool.submit(_invoke, session, cell, 3)  # its announcement is not there yet
        assert wait_until(lambda: skills.counters.received >= 1, timeout=5.0)  # the query
        _announce(session, cell, 3)
        assert early.result().accepted
        late = pool.submit(_invoke, session, cell, 7)  # and none comes: refused once the wait is over
        reply = late.result()
    assert not reply.accepted and "no authority" in reply.reason


def test_the_skills_follow_the_robot_state_only_while_they_hold_the_arm(session, cell, run_services):
    """Not subscribed while another controller holds the arm (a state costs every subscriber); a full run
    starts from a pose received while in control, not from one seen before."""
    from services.skills.generation import full_path

    (skills,) = run_services(SkillsService)
    with _state_stream(session, cell):
        _announce(session, cell, 1, controller="planner", mode=Mode.PLANNER)
        assert wait_until(lambda: skills.mode is not None and skills.mode.epoch == 1)
        time.sleep(0.2)
        assert skills.state is None and not skills.subscribed(cell.keys.robot_state)
    moved = [0.45, 0.05, 0.25, np.pi, 0.0, 0.0]
    with _state_stream(session, cell, tcp_pose=moved):
        _announce(session, cell, 2)
        assert _invoke(session, cell, 2).accepted
        assert skills.state.tcp_pose == moved
        assert skills.execution.segments == full_path(skills.library["ram_removal"], np.asarray(moved))
        _announce(session, cell, 3, controller="planner", mode=Mode.PLANNER)
        assert wait_until(lambda: not skills.subscribed(cell.keys.robot_state))
