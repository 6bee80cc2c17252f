"""The robot bridge's Zenoh edge: motion commands in (checked against the control authority), state,
observations, drop events and motion progress out. The motion executor, drop monitor and watchdog
run in :class:`~services.robot_bridge.core.BridgeCore`, next to the robot.

Pacing (docs/architecture.md, "Pacing"): ``realtime`` keeps the robot clock on the wall clock; ``fast`` runs the
simulation as fast as the machine allows but, while a policy holds authority, waits at each
observation for that policy's answer, so evaluation runs faster than real time through the same
processes.
"""

from __future__ import annotations

import dataclasses
import logging
import sys
import threading
import time
from collections import deque
from concurrent.futures import Future, ThreadPoolExecutor
from typing import Any, Literal

from pydantic import Field, ValidationError

from schemas import codec
from schemas.errors import ConfigError
from schemas.messages import (
    POLICY_ROLES,
    CarryFailure,
    CommandRejected,
    ControlReply,
    DropMonitorCommand,
    GripperCommand,
    ModeAnnouncement,
    Observation,
    PathCommand,
    Perturbation,
    ServoChunk,
    SimReset,
    StopCommand,
    Task,
)
from services.common.config import CellConfig, Frozen
from services.common.logs import log_event
from services.common.service import Service, percentiles
from services.robot_bridge.cameras import (
    CamerasConfig,
    CameraSource,
    StaleFrame,
    close_cameras,
    latest_images,
    open_cameras,
)
from services.robot_bridge.core import BridgeCore, CommandRefused, CoreConfig, StepOutput
from services.robot_bridge.motion import MotionLimits
from services.robot_bridge.sim.knockout import CarryFailureTrigger
from services.robot_bridge.sim.observation import CameraConfig, camera_image, truth_message
from services.robot_bridge.ur.arm import UrConfig


class BridgeConfig(Frozen):
    # Which robot: the MuJoCo cell or a UR5e over RTDE.
    backend: Literal["sim", "ur"] = "sim"
    # realtime: robot clock follows the wall clock; fast: as fast as possible, waiting for policies.
    pacing: Literal["realtime", "fast"] = "realtime"
    # In fast pacing, longest wall time to wait for the controlling policy's answer to an observation (s),
    # and, after a simulation reset or a drop, for the supervisor's next mode.
    fast_wait_s: float = 2.0
    # In fast pacing, the awaited observation goes out again after this long without an answer, then at
    # twice the interval (s): a policy that subscribed after it was first sent still gets it.
    fast_resend_s: float = Field(0.05, gt=0.0)
    # In fast pacing, render each observation a policy is asked and, between those, one of the stream
    # only once none went out for this many periods (an evaluation that films at 5 Hz needs no 30 Hz
    # stream, nor a frame beside each asked one; a recording does: 1).
    fast_obs_every: int = Field(1, ge=1)
    # A command stamped with an epoch newer than the last announcement seen waits this long for it (s).
    future_epoch_hold_s: float = 0.2
    # Most control periods one loop turn runs (100 ms of robot time): to catch up with the wall clock in
    # realtime pacing; in fast pacing, between two looks at the bus.
    max_catchup_steps: int = 25
    # Ground-truth publication rate (Hz; simulation only, on its own key).
    truth_hz: float = 10.0
    # A knock-out "at placement" fires once the TCP has carried the part this far (m, horizontally) from
    # where the drop monitor was armed: a drop in the transport, over the open board, not back onto the socket's
    # lever and bracket (where a fall lands the part leaning in ways no scripted regrasp always clears).
    knock_out_transport_m: float = Field(0.10, ge=0.0, le=1.0)
    # The episode the cell starts in (a sim/reset message changes it).
    task: Task = "cpu"
    split: Literal["paper8", "train", "test"] = "test"
    seed: int = 0
    core: CoreConfig = CoreConfig()
    cameras: CameraConfig = CameraConfig()
    # Motion executor limits (fields of MotionLimits).
    limits: dict[str, float] = Field(default_factory=dict)
    # Simulated cell settings (fields of SimConfig).
    sim: dict[str, Any] = Field(default_factory=dict)
    # The real cell (backend "ur"): the controller, the gripper, and the cameras that make the observations.
    ur: UrConfig | None = None
    real_cameras: CamerasConfig | None = None


class BridgeService(Service):
    name = "robot_bridge"

    def __init__(self, session, cell: CellConfig):
        super().__init__(session, cell)
        self.config = cell.section(self.name, BridgeConfig)
        self.sim = self.ur = None
        self.cameras: dict[str, CameraSource] = {}
        self._encoder = ThreadPoolExecutor(max_workers=1, thread_name_prefix="camera-encoder")
        self._encoding: Future | None = None
        self.obs_skipped = 0  # real cameras: observations skipped while the encoder was still busy
        if self.config.backend == "sim":
            from services.robot_bridge.sim.setup import make_sim
            self.sim = make_sim(self.config.sim, self.config.task, self.config.split, self.config.seed)
            self.sim.set_control_period(self.config.core.dt)
            self.sim.warm_render(self.config.cameras.width, self.config.cameras.height)
            robot = self.sim
        else:
            robot = self.ur = self._connect_ur()
        self.core = BridgeCore(self.config.core, robot, MotionLimits(**self.config.limits))
        self.accepted = 0
        self._obs_seq = 0
        self._awaiting_obs: int | None = None
        self._awaiting_since = 0.0
        # Fast pacing: the awaited observation as sent, and when it goes out again if still unanswered
        self._awaited_payload: bytes | None = None
        self._resend_at, self._resend_interval = 0.0, 0.0
        self.awaited_obs_resent = 0
        # Fast pacing: after a simulation reset or a drop, the clock stands until the supervisor announces
        # its next mode: (wall time since, the epoch before), None once it has or fast_wait_s ran out
        self._mode_hold: tuple[float, int] | None = None
        self.mode_holds_timed_out = 0
        # Fast pacing: the robot clock before which the controlling policy is not asked again (after an
        # answer that moved nothing, or none at all), so the clock, and every limit timed on it, runs on.
        self._policy_rest_until = 0.0
        # Fast pacing: the robot clock at which the executed steps of the policy's last chunk, accepted or
        # refused, have run out (its observation's time plus its steps): the runtime asks its backend again.
        self._policy_chunk_end = 0.0
        self.policy_waits_timed_out = 0  # fast pacing: waits for a policy's answer that ran out (fast_wait_s)
        self.unasked_chunks_skipped = 0  # fast pacing: a policy's chunks that answered no asked observation
        self.motion_refusals = 0  # the sequence of the refusals announced on robot/events/rejected
        self._obs_slot = 0  # observation periods someone listened in (fast_obs_every counts them)
        self._sent_slot = -(1 << 30)  # the period of the last observation rendered and sent
        self._wall0 = time.monotonic()
        self._sim0 = robot.time
        self._next_truth_t = 0.0
        self._truth_seq = 0
        # the fixed knock-out (sim.knock_out: out past the fingertips) where the transport's distance says
        self._fixed_knock_out = CarryFailure(kind="push", phase="transport", at_m=self.config.knock_out_transport_m)
        self._transport_knockout = CarryFailureTrigger()
        self._carry_failure = CarryFailureTrigger()
        self.carry_failures = 0  # drawn carry failures applied (simulation)
        self._held: list[tuple[float, str, Any, Any]] = []  # (wall deadline, key, command, apply)
        k = self.keys
        # Mode first: each loop turn drains channels in this order, so a command is judged against
        # the newest announcement that had arrived with it.
        self.subscribe(k.supervisor_mode, ModeAnnouncement, handler=self._on_mode)
        self.subscribe(k.cmd_servo, ServoChunk, handler=self._command(self.core.servo))
        self.subscribe(k.cmd_path, PathCommand, handler=self._command(self.core.path))
        self.subscribe(k.cmd_gripper, GripperCommand, handler=self._command(self.core.gripper))
        self.subscribe(k.cmd_stop, StopCommand, handler=self._command(self.core.stop))
        self.subscribe(k.cmd_drop_monitor, DropMonitorCommand, handler=self._command(self.core.drop_monitor))
        if self.sim is not None:
            self.subscribe(k.sim_perturb, Perturbation, handler=self._on_perturb)
            self.serve(k.sim_reset, SimReset, self._on_reset)
        self._obs_pub = session.declare_publisher(k.robot_obs)
        # taken between the steps of a catch-up (realtime pacing): a command applies at the next period
        self._command_keys = frozenset({k.supervisor_mode, k.cmd_servo, k.cmd_path, k.cmd_gripper, k.cmd_stop,
                                        k.cmd_drop_monitor})
        self.watch_liveliness(self.keys.alive(), self._on_liveliness)
        self.controller_losses = 0  # controlled stops because the controller's (or supervisor's) liveliness went
        self.controller_lost_t: float | None = None  # robot time of the last of them
        # Observation published -> the first servo chunk answering it arrived (wall ms), per observation;
        # kept as (wall time sent, robot time of the observation)
        self._obs_sent: dict[int, tuple[float, float]] = {}
        self._obs_sent_lock = threading.Lock()  # real cameras publish from the encoder thread
        self.obs_to_chunk_ms: deque[float] = deque(maxlen=5000)
        # wall-clock intervals between the drop monitor's checks while it is armed (real-time pacing)
        self.monitor_period_ms: deque[float] = deque(maxlen=5000)
        self._last_monitor_check: float | None = None

    def _connect_ur(self):
        from services.robot_bridge.ur.arm import UrRobot
        c = self.config
        if c.ur is None or c.real_cameras is None:
            raise ConfigError("robot_bridge.backend 'ur' needs the sections robot_bridge.ur (robot_ip, TCP, payload, "
                              "gripper) and robot_bridge.real_cameras: see deploy/config/ur.yaml")
        if c.pacing != "realtime":
            raise ConfigError("a real robot runs in realtime pacing: set robot_bridge.pacing: realtime")
        c.real_cameras.check_publishes(c.cameras.names, c.cameras.width, c.cameras.height)
        # The control period is 4 ms; Python's default GIL hand-off (5 ms) would let the camera and gripper
        # threads hold it for longer than that.
        sys.setswitchinterval(0.001)
        self.cameras = open_cameras(c.real_cameras)
        try:
            return UrRobot(c.ur, c.core.dt)
        except Exception:
            close_cameras(self.cameras)
            raise

    # --- commands ----------------------------------------------------------------------------------

    def _command(self, apply):
        def handle(key: str, command) -> None:
            if command.epoch > self.core.authority.epoch:
                # Sent under a mode announcement that has not reached us yet (another link): hold it.
                self._held.append((time.monotonic() + self.config.future_epoch_hold_s, key, command, apply))
                return
            self._apply(key, command, apply)
        return handle

    def _apply(self, key: str, command, apply) -> None:
        obs_t = self.core.robot.time
        if isinstance(command, ServoChunk):
            with self._obs_sent_lock:
                sent = self._obs_sent.pop(command.obs_seq, None)
            if sent is not None:
                self.obs_to_chunk_ms.append((time.perf_counter() - sent[0]) * 1e3)
                obs_t = sent[1]
        answers = isinstance(command, ServoChunk) and self._awaiting_obs is not None \
            and command.obs_seq >= self._awaiting_obs  # the awaited policy answer (fast pacing)
        if isinstance(command, ServoChunk) and command.source == self.core.authority.controller:
            if self.config.pacing == "fast" and not answers:
                # Not the answer to the observation the bridge asked: one from before this bridge applied
                # the policy's control (which of the two heard the announcement first), one the runtime
                # found due while the arm rested after a refusal, one that came after the wait for it ran
                # out. When it arrives is a race, so it is not applied: the arm stays at rest, which makes
                # the runtime due at the observation the bridge asks next.
                self.unasked_chunks_skipped += 1
                return
            # answered: the controller's runtime asks again when these steps have run out
            self._policy_chunk_end = obs_t + len(command.steps) * command.dt
        try:
            apply(command)
        except CommandRefused as exc:
            if answers:
                self._awaiting_obs = None
                self._hold_policy()
            self._refuse_motion(key, exc.kind, exc.reason, command.source)
            return
        self.accepted += 1
        if answers:
            self._awaiting_obs = None

    def _hold_policy(self) -> None:
        """A policy's answer moved nothing (refused, or its first setpoint unreachable): the arm holds for
        one observation period before the policy is asked again. Asked at once, a policy repeating the
        chunk would stop the robot clock, and the supervisor's limits with it."""
        self._policy_rest_until = self.core.robot.time + 1.0 / self.config.core.obs_hz

    def _refuse_motion(self, key: str, kind: str, reason: str, source: str) -> None:
        """Count, log and announce a refused motion (the supervisor counts them per episode)."""
        self.reject(key, kind, reason)
        self.motion_refusals += 1
        self.publish(self.keys.event_rejected, CommandRejected(
            t=self.core.robot.time, seq=self.motion_refusals, key=key, source=source, reason=reason[:300],
            kind=kind))

    def _release_held(self, now: float) -> None:
        held, self._held = self._held, []
        for deadline, key, command, apply in held:
            if command.epoch <= self.core.authority.epoch or now > deadline:
                self._apply(key, command, apply)  # judged now: accepted, or refused as stale/future
            else:
                self._held.append((deadline, key, command, apply))

    def _on_mode(self, _key: str, mode: ModeAnnouncement) -> None:
        was_correcting = self._correcting
        self.core.update_mode(mode)
        a = self.core.authority
        if self.sim is not None and self._correcting and not was_correcting:
            self._publish_truth()  # the regrasp plan now, not at the truth's next period
        if a.controller not in POLICY_ROLES:
            self._awaiting_obs = None

    def _on_liveliness(self, service: str, alive: bool) -> None:
        if alive:
            self.core.authority.service_alive(service)
            return
        if not self.core.service_lost(service):
            return
        self.controller_losses += 1
        self.controller_lost_t = self.core.robot.time
        self._awaiting_obs = None
        self.counters.last_error = f"{service} lost its liveliness while in control: controlled stop"
        log_event(self.log, logging.WARNING, "controller lost: controlled stop", service=service,
                  mode=self.core.authority.mode, epoch=self.core.authority.epoch)

    def _on_perturb(self, _key: str, p: Perturbation) -> None:
        if p.kind == "carry_failure":
            self._carry_failure.schedule(p.failure)  # in the carry after the next arming of the drop monitor
        elif p.kind == "grasp_failure":
            self.sim.induce_grasp_failure(every=p.at == "every")
        elif p.at == "now":
            self.sim.knock_out()
        else:
            self._transport_knockout.schedule(self._fixed_knock_out)  # after the next arming of the monitor

    def _on_reset(self, request: SimReset) -> ControlReply:
        if self.core.moving:
            return ControlReply(ok=False, message="the arm is moving: stop it before a reset")
        from services.robot_bridge.sim.setup import reset_sim
        self.sim.rendered(wait=True)  # frames still rendering show the old episode: never published
        self._awaiting_obs, self._policy_rest_until, self._policy_chunk_end = None, 0.0, 0.0
        reset_sim(self.sim, request.task, request.split, request.seed)
        self._hold_for_next_mode()
        self._transport_knockout.schedule(None)  # a failure asked for the last episode is not this one's
        self._carry_failure.schedule(None)
        self.core.reset_robot()
        self._realign_clock()
        # The reset restarted the simulation clock: the new placement's truth goes out now, not when
        # the clock gets back to the old schedule (a scripted operator would chase the old placement).
        self._publish_truth()
        return ControlReply(ok=True, message=f"reset to {request.task} {request.split} seed {request.seed}")

    # --- loop --------------------------------------------------------------------------------------

    def _realign_clock(self) -> None:
        self._wall0, self._sim0 = time.monotonic(), self.core.robot.time

    def tick(self, now: float) -> None:
        if self._held:
            self._release_held(now)
        if self.config.pacing == "realtime":
            behind = (now - self._wall0) - (self.core.robot.time - self._sim0)
            # A real controller gets one setpoint per period: a late period is skipped, never replayed in a burst.
            most = 1 if self.ur is not None else self.config.max_catchup_steps
            steps = min(int(behind / self.config.core.dt), most)
            if behind > most * self.config.core.dt * 4:
                self._realign_clock()  # fell far behind (e.g. a slow render): do not sprint to catch up
        else:
            waiting = self._held_for_mode(now) or self._waiting_for_policy(now)
            steps = 0 if waiting else self.config.max_catchup_steps
        for i in range(max(steps, 0)):
            if i and self.config.pacing == "realtime":
                self.drain_liveliness()  # a dead controller first, as in every loop turn
                self.drain(self._command_keys)
            self._publish_outputs(self.core.step())
            self._time_monitor_check()
            if self._awaiting_obs is not None or self._mode_hold is not None:
                break  # the policy's turn (it was asked with this step's observation), or the supervisor's
        if self.sim is not None:
            self._publish_rendered(wait=self._awaiting_obs is not None)

    def _time_monitor_check(self) -> None:
        if not self.core.monitor.armed:
            self._last_monitor_check = None
        elif self.core.monitor_ticked:
            now = time.perf_counter()
            if self._last_monitor_check is not None:
                self.monitor_period_ms.append((now - self._last_monitor_check) * 1e3)
            self._last_monitor_check = now

    def idle_wait_s(self, now: float) -> float:
        """Fast pacing: no sleep while the simulation steps, and until the policy's answer (or its time
        out, or the awaited observation's next sending) while it waits for one; realtime: until the next
        control period is due."""
        if self.config.pacing == "fast":
            if self._mode_hold is not None:
                return max(self.config.fast_wait_s - (now - self._mode_hold[0]), 0.0)
            if self._awaiting_obs is None:
                return 0.0
            timeout = max(self.config.fast_wait_s - (now - self._awaiting_since), 0.0)
            return min(timeout, max(self._resend_at - now, 0.0)) if self._awaited_payload else timeout
        due = self._wall0 + (self.core.robot.time - self._sim0) + self.config.core.dt
        return min(max(due - now, 0.0), self.config.core.dt)

    def _policy_tick_due(self) -> bool:
        """Fast pacing: a policy holds authority and is due by the runtime's own rule (the executed steps
        of its last chunk have run out, or the arm rests): the simulation waits for its answer to this
        observation of the 30 Hz stream, so a recording's frames stay on it. The same rule on both sides
        makes an episode independent of how fast the policy answers: the arm is still finishing the
        last chunk (the servo filter lags its reference) when the next one starts, as on a real cell."""
        c = self.core
        if self.config.pacing != "fast" or c.authority.controller not in POLICY_ROLES \
                or c.robot.time < self._policy_rest_until:
            return False
        return not c.moving or c.robot.time + 1e-6 >= self._policy_chunk_end

    def _hold_for_next_mode(self) -> None:
        """Fast pacing: the supervisor answers a reset (the episode's planner) and a drop (the corrector)
        with a new mode; the clock stands until it arrives, so when the announcement and the policy's
        subscription reach us does not decide at which robot time the policy is first asked."""
        if self.config.pacing == "fast":
            self._mode_hold = (time.monotonic(), self.core.authority.epoch)

    def _held_for_mode(self, now: float) -> bool:
        if self._mode_hold is None:
            return False
        since, epoch = self._mode_hold
        if self.core.authority.epoch > epoch:
            self._mode_hold = None
            return False
        if now - since > self.config.fast_wait_s:  # a reset no episode follows, a drop nobody handles
            self._mode_hold = None
            self.mode_holds_timed_out += 1
            return False
        return True

    def _waiting_for_policy(self, now: float) -> bool:
        if self._awaiting_obs is None:
            return False
        if now - self._awaiting_since > self.config.fast_wait_s:
            self._awaiting_obs = None  # the policy is late or dead: step on (the arm holds) as long as we waited
            self.policy_waits_timed_out += 1
            self._policy_rest_until = self.core.robot.time + self.config.fast_wait_s
            self.counters.last_error = "fast pacing: no policy answer in time"
            return False
        if self._awaited_payload is not None and now >= self._resend_at:
            self._obs_pub.put(self._awaited_payload)
            self.awaited_obs_resent += 1
            self._resend_interval *= 2.0
            self._resend_at = now + self._resend_interval
        return True

    def _publish_outputs(self, out: StepOutput) -> None:
        k = self.keys
        if out.state is not None:
            self.publish(k.robot_state, out.state)
        for progress in out.progress:
            self.publish(k.motion_progress, progress)
        if out.drop is not None:
            self.publish(k.event_drop, out.drop)
            self._hold_for_next_mode()
        if out.watchdog_stop:
            self.counters.last_error = "watchdog: no fresh servo command, controlled stop"
        if out.unreachable:
            if self.core.authority.controller in POLICY_ROLES:
                self._hold_policy()
            self._refuse_motion(self.keys.cmd_all, "joint_limits", "setpoint unreachable within joint limits: "
                                "arm stopped", self.core.authority.controller or "")
        if out.obs_due:
            self._publish_obs(ask_policy=self._policy_tick_due())
        if self.sim is not None:
            self._sim_extras()

    def _publish_obs(self, ask_policy: bool = False) -> None:
        """Capture the cameras and the state now; the render thread rasterises the images while the
        simulation steps on, and ``_publish_rendered`` sends the observation once they are done. Real
        cameras capture in their own threads: their newest frames go out at once."""
        if not ask_policy and not self._obs_pub.matching_status.matching:
            return  # nobody listens: skip the rendering (an asked policy may not have subscribed yet)
        self._obs_slot += 1
        if self.config.pacing == "fast" and not ask_policy \
                and self._obs_slot - self._sent_slot < self.config.fast_obs_every:
            return
        self._sent_slot = self._obs_slot
        self._obs_seq += 1
        cams = self.config.cameras
        if self.sim is None:
            self._publish_camera_frames(self._obs_seq)
            return
        self.sim.render_async((self._obs_seq, self.core.state()), cams.width, cams.height)
        if ask_policy:
            self._awaiting_obs, self._awaiting_since = self._obs_seq, time.monotonic()
            self._awaited_payload = None

    def _publish_rendered(self, wait: bool = False) -> None:
        cams = self.config.cameras
        for (seq, state), rgb in self.sim.rendered(wait):
            images = [camera_image(name, rgb[name], cams.jpeg_quality, t_capture=state.t) for name in cams.names]
            self._put_obs(Observation(t=state.t, seq=seq, state=state, images=images))

    def _publish_camera_frames(self, seq: int) -> None:
        """The cameras' newest frames with the state now, encoded and published by the encoder thread: the
        JPEG encoding of two frames (~3 ms) stays out of the control period."""
        if self._encoding is not None and not self._encoding.done():
            self.counters.last_error = "camera encoding behind: an observation was skipped"
            self.obs_skipped += 1
            return
        state, now = self.core.state(), time.monotonic()
        try:
            frames = latest_images(self.cameras, self.config.cameras.width, self.config.cameras.height,
                                   self.config.real_cameras.max_age_s, now=now)
        except StaleFrame as exc:
            # No observation with old images: no new chunk, and the servo watchdog stops the arm.
            self.reject(self.keys.robot_obs, "stale_camera", str(exc))
            return
        self._encoding = self._encoder.submit(self._encode_and_publish, seq, state, frames, now)
        self._encoding.add_done_callback(self._encoded)

    def _encoded(self, done: Future) -> None:
        if (exc := done.exception()) is not None:
            self.reject(self.keys.robot_obs, "camera_encoding", f"{type(exc).__name__}: {exc}")

    def _encode_and_publish(self, seq: int, state, frames, now: float) -> None:
        cams = self.config.cameras
        # each capture on the robot clock: the state's time less the frame's age when the state was taken
        images = [camera_image(name, frames[name].rgb, cams.jpeg_quality,
                               t_capture=max(0.0, state.t - (now - frames[name].captured_at))) for name in cams.names]
        self._put_obs(Observation(t=state.t, seq=seq, state=state, images=images))

    def _put_obs(self, obs: Observation) -> None:
        payload = codec.encode(obs)
        with self._obs_sent_lock:  # stamped before it goes: an answer can never come first
            self._obs_sent[obs.seq] = (time.perf_counter(), obs.t)
            if len(self._obs_sent) > 256:  # observations no chunk answered
                del self._obs_sent[next(iter(self._obs_sent))]
        if obs.seq == self._awaiting_obs:
            self._awaited_payload = payload
            self._resend_interval = self.config.fast_resend_s
            self._resend_at = time.monotonic() + self._resend_interval
        self._obs_pub.put(payload)

    def _sim_extras(self) -> None:
        sim = self.sim
        if self._transport_knockout.pending or self._carry_failure.pending:
            armed, tcp = self.core.monitor.armed, sim.tcp_pose()[:3]
            if self._transport_knockout.due(armed, tcp) is not None:
                sim.knock_out()
            failure = self._carry_failure.due(armed, tcp)
            if failure is not None:
                self._apply_carry_failure(failure)
        if sim.time + 1e-9 >= self._next_truth_t:
            self._publish_truth()

    def _apply_carry_failure(self, f: CarryFailure) -> None:
        if f.kind == "slip":
            self.sim.loosen_grip(f.friction_scale)
        else:
            self.sim.push(f.direction, f.speed_m_s, f.stroke_m, f.force_n)
        self.carry_failures += 1
        log_event(self.log, logging.INFO, "carry failure", kind=f.kind, phase=f.phase, t=round(self.sim.time, 3))

    @property
    def _correcting(self) -> bool:
        return self.core.authority.controller == "corrector"

    def _publish_truth(self) -> None:
        self._next_truth_t = self.sim.time + 1.0 / self.config.truth_hz
        self._truth_seq += 1
        # The regrasp's clearance check costs up to tens of ms: only the scripted corrector reads it.
        try:
            truth = truth_message(self.sim, self._truth_seq, plan_grasp=self._correcting)
        except ValidationError as exc:  # e.g. a part gone through the floor: the simulation steps on
            self.reject(self.keys.sim_truth, "invalid_truth", str(exc).splitlines()[0])
            return
        self.publish(self.keys.sim_truth, truth)

    def status_extra(self) -> dict[str, Any]:
        c = self.core
        return {"backend": self.config.backend, "pacing": self.config.pacing, "accepted": self.accepted,
                "policy_waits_timed_out": self.policy_waits_timed_out,
                "unasked_chunks_skipped": self.unasked_chunks_skipped, "awaited_obs_resent": self.awaited_obs_resent,
                "mode_holds_timed_out": self.mode_holds_timed_out,
                "robot_time": round(c.robot.time, 4), "motion": c.motion_state.value,
                "mode": c.authority.mode, "epoch": c.authority.epoch, "controller": c.authority.controller,
                "controller_lost": c.authority.lost, "controller_losses": self.controller_losses,
                "supervisor_lost": c.authority.supervisor_lost,
                "orphan_announcements": c.authority.orphan_announcements,
                "obs_to_chunk_ms": percentiles(self.obs_to_chunk_ms),
                "drop_monitor_armed": c.monitor.armed, "drop_monitor_period_ms": percentiles(self.monitor_period_ms),
                "released_while_armed": c.released_while_armed, "gripper_timeouts": c.gripper_timeouts,
                "superseded_commands": c.superseded_commands,
                "last_stop": dataclasses.asdict(c.last_stop) if c.last_stop else None,
                "obs_seq": self._obs_seq, "obs_skipped": self.obs_skipped, "fault": c.fault,
                "carry_failures": self.carry_failures,
                **({"ur": self.ur.status(),
                    "cameras": {n: dataclasses.asdict(cam.stats()) for n, cam in self.cameras.items()}}
                   if self.ur is not None else {})}

    def shutdown(self) -> None:
        if self.sim is not None:
            self.sim.close()  # the renderers' GL contexts belong to the loop's thread
        self._encoder.shutdown(wait=True)
        if self.ur is not None:
            self.ur.close()  # stops the control script: the arm holds, the controller's watchdog is moot
        close_cameras(self.cameras)

    def close(self) -> None:
        self._obs_pub.undeclare()
        super().close()
