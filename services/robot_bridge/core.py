"""The bridge's pure logic: control authority, limits, the motion executor, drop monitor and watchdog
around one robot backend. No Zenoh here: the service edge decodes commands, hands them in, and
publishes what :meth:`BridgeCore.step` returns.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal, Protocol, runtime_checkable

import numpy as np

from geometry import pose as P
from schemas.messages import (
    STOP_TOKEN,
    DropEvent,
    DropMonitorCommand,
    GripperCommand,
    ModeAnnouncement,
    MotionProgress,
    PathCommand,
    RobotState,
    ServoChunk,
    StopCommand,
)
from services.common.config import Frozen
from services.common.workspace import Workspace
from services.robot_bridge.authority import ControlAuthority
from services.robot_bridge.drop_monitor import DropMonitor, DropMonitorConfig
from services.robot_bridge.motion import MotionExecutor, MotionLimits, MotionState, PathWaypoint
from services.robot_bridge.motion.controller_path import ControllerPath, ControllerPathState, GripperAction, Move
from services.robot_bridge.motion.errors import MotionError
from services.robot_bridge.watchdog import CommandWatchdog, WatchdogConfig


class RobotBackend(Protocol):
    """What the bridge needs of a robot: the MuJoCo cell or a UR5e over RTDE."""

    @property
    def time(self) -> float: ...
    def tcp_pose(self) -> np.ndarray: ...  # (6,)
    def joint_positions(self) -> np.ndarray: ...  # (6,)
    def joint_velocities(self) -> np.ndarray: ...  # (6,)
    def set_tcp_target(self, pose: np.ndarray, velocity: np.ndarray | None = None) -> bool: ...
    def set_gripper(self, command: float) -> None: ...
    def gripper_command(self) -> float: ...
    def gripper_width(self) -> float: ...
    def object_detected(self) -> bool: ...
    def step(self, n: int = 1) -> None: ...


@runtime_checkable
class ControllerBackend(RobotBackend, Protocol):
    """A robot whose own controller runs blended paths and reports faults (a UR5e over RTDE). The bridge's
    executor still makes the servo setpoints; paths go to the controller, cut at gripper actions."""

    def start_move(self, move: Move) -> bool: ...  # False: the controller refused it
    def move_status(self) -> tuple[bool, int]: ...  # (running, waypoint of the move it moves toward)
    def halt(self, controlled: bool) -> None: ...  # stop what the controller runs (decelerating)
    def at_rest(self) -> bool: ...
    def fault(self) -> str: ...  # why the robot cannot move ('' when it can)


class CoreConfig(Frozen):
    # Control period (s): one setpoint of the executor per period, 250 Hz as on the UR5e (deploy/config/ur.yaml);
    # the simulation runs it as whole physics steps (2 ms each), interpolating the servo's reference between.
    dt: float = 0.004
    # Robot state publication rate (Hz).
    state_hz: float = 100.0
    # Observation (images) publication rate (Hz).
    obs_hz: float = 30.0
    # Drop monitor rate (Hz), the paper's 50 Hz.
    drop_monitor_hz: float = 50.0
    # Servo watchdog: without a fresh servo command for this long while moving, a controlled stop (s).
    watchdog_s: float = 0.3
    # Gripper counts as settled when its width changed less than this over the settle window (m).
    gripper_settle_tolerance_m: float = 0.0002
    # Settle window, and the minimum time after a gripper command before it may count as settled (s).
    gripper_settle_window_s: float = 0.1
    gripper_min_settle_s: float = 0.25
    # A gripper still moving this long after its command (fingers rubbing on a part) has failed: a path
    # waiting for it stops, with the reason, instead of waiting for ever (s).
    gripper_settle_timeout_s: float = 3.0
    # Allowed TCP workspace.
    workspace: Workspace = Workspace()
    # Drop: the width falls this far below the width held at arming, or to the empty width (m).
    drop_width_threshold_m: float = 0.003
    drop_empty_width_m: float = 0.001
    # A controller-run move that ends farther than this from its last waypoint did not arrive (m): the
    # path stops there, with the reason, instead of acting on the gripper at the wrong pose.
    controller_move_tolerance_m: float = 0.005
    # A stop sent to the controller that has not brought the arm to rest after this long is sent again as
    # an immediate stop, and the robot's fault latched (s): at 0.25 m/s and 1 m/s^2 a stop takes 0.25 s.
    controller_stop_timeout_s: float = 2.0

    def drop_monitor(self) -> DropMonitorConfig:
        return DropMonitorConfig(period=1.0 / self.drop_monitor_hz, width_threshold=self.drop_width_threshold_m,
                                 empty_width=self.drop_empty_width_m)


@dataclass
class StepOutput:
    state: RobotState | None = None
    obs_due: bool = False
    drop: DropEvent | None = None
    progress: list[MotionProgress] = field(default_factory=list)
    watchdog_stop: bool = False
    unreachable: bool = False  # the setpoint left the joint limits: the arm was stopped


@dataclass(frozen=True)
class ArmStop:
    """The last stop of a moving arm: when (robot time), how, and why."""
    t: float
    controlled: bool  # decelerating along the motion; else a quick stop (the estop's deceleration)
    cause: str


@dataclass
class _GripperSettle:
    commanded_at: float
    history: list[tuple[float, float]] = field(default_factory=list)


class CommandRefused(Exception):
    """A command the bridge will not execute; ``kind`` labels the counter."""

    def __init__(self, kind: str, reason: str):
        super().__init__(f"{kind}: {reason}")
        self.kind, self.reason = kind, reason


class BridgeCore:
    def __init__(self, config: CoreConfig, robot: RobotBackend, limits: MotionLimits):
        self.config = config
        self.robot = robot
        self.limits = limits
        self.authority = ControlAuthority()
        self.executor = MotionExecutor(limits, config.dt)
        self.monitor = DropMonitor(config.drop_monitor())
        self.watchdog = CommandWatchdog(WatchdogConfig(config.watchdog_s))
        self._state_seq = self._drop_seq = self._progress_seq = 0
        self._step_count = 0
        self._state_period = 1.0 / config.state_hz  # on the robot clock: 100 Hz whether or not a period divides it
        self._next_state_t = 0.0
        self._monitor_every = max(1, round(1.0 / (config.drop_monitor_hz * config.dt)))
        self._obs_period = 1.0 / config.obs_hz
        self._next_obs_t = 0.0
        self._path_id: str | None = None
        self._path_total = 0
        self._last_reported_index = -1
        self._settle: _GripperSettle | None = None
        self.monitor_ticked = False  # the drop monitor ran in the last step
        # A robot whose controller runs paths itself (UR5e): the path it runs, and the fault it reports.
        self._controller = robot if isinstance(robot, ControllerBackend) else None
        self._controller_path: ControllerPath | None = None
        self._controller_path_index = -1  # the last waypoint the last controller path reached
        self._controller_halt_since: float | None = None  # robot time of a controller stop not yet at rest
        self.fault = ""
        self._publish_state_now = False
        self.released_while_armed = 0  # opening gripper commands that disarmed the drop monitor
        self.gripper_timeouts = 0  # gripper commands that never settled (gripper_settle_timeout_s)
        self.superseded_commands = 0  # late stops and disarms of a replaced controller (moot, not refused)
        self.last_stop: ArmStop | None = None

    # --- commands ------------------------------------------------------------------------------

    def update_mode(self, mode: ModeAnnouncement) -> None:
        was_estop, previous = self.authority.estop_latched, self.authority.controller
        if not self.authority.update_mode(mode.mode.value, mode.epoch, mode.controller):
            return

        if self.authority.estop_latched and not was_estop:
            self._halt(controlled=False, cause="estop")
        elif self.authority.controller != previous:
            # the motion and the monitor's arming are the previous controller's, who may no longer
            # command them, not even to stop or disarm (nobody holds authority any more, or the next
            # controller has yet to send its first command)
            self.monitor.disarm()
            if self.moving:
                self._halt(controlled=True, cause=f"authority withdrawn from {previous}")

    def service_lost(self, service: str) -> bool:
        """A service's liveliness disappeared. If it held control (or was the supervisor), the arm stops
        now, not when the servo watchdog runs out; True then. A quick stop (the estop's deceleration,
        along the motion: a UR ``stopL`` at ``halt_decel``), not a controlled one: nobody commands the
        arm any more, and the controlled stop's gentle profile would let it run on for a quarter second."""
        if not self.authority.service_lost(service):
            return False
        self._halt(controlled=False, cause=f"{service} lost its liveliness")
        self.watchdog.set_required(False, self.robot.time)
        return True

    def _superseded(self, source: str, epoch: int) -> bool:
        if self.authority.superseded(source, epoch):
            self.superseded_commands += 1
            return True
        return False

    def _authorize(self, source: str, epoch: int) -> None:
        reason = self.authority.check(source, epoch)
        if reason is not None:
            raise CommandRefused("no_authority", f"{source}@{epoch}: {reason}")
        if self.fault:
            raise CommandRefused("robot_fault", f"the robot reports: {self.fault}")

    def servo(self, cmd: ServoChunk) -> None:
        self._authorize(cmd.source, cmd.epoch)
        steps = np.asarray(cmd.steps, dtype=float)  # (N, 7)
        if np.any(steps[:, 6] == STOP_TOKEN):
            steps = steps[steps[:, 6] != STOP_TOKEN]  # the stop token is for the supervisor, not a motion
            if steps.size == 0:
                self.executor.stop(controlled=True)
                return
        speed = np.linalg.norm(steps[:, :3], axis=1).max() / cmd.dt
        if speed > self.limits.max_linear_speed:
            raise CommandRefused("limits", f"chunk asks {speed:.3f} m/s > {self.limits.max_linear_speed} m/s")
        end = self.robot.tcp_pose()
        for delta in steps[:, :6]:
            end = P.apply_delta(end, delta)
            self._check_workspace(end)
        if self._controller_path is not None:
            # The controller's path must come to rest before a servo stream starts: two motions commanded
            # together on a UR would pull the arm back or stop the program. This chunk is refused; the
            # policy's next one, after the stop, is taken.
            self._end_controller_path(controlled=True)
            self._controller_path = None
        if self._controller_halt_since is not None:
            raise CommandRefused("stopping", "the arm is still stopping a controller path: the next chunk is taken "
                                 "once it rests")
        try:
            self.executor.start_servo(steps[:, :6], steps[:, 6], cmd.dt, self.robot.tcp_pose())
        except MotionError as exc:
            raise CommandRefused("limits", str(exc)) from None
        # The chunk itself says how long it runs: the watchdog counts from its end.
        self.watchdog.set_required(True, self.robot.time)
        self.watchdog.kick(self.robot.time + len(steps) * cmd.dt)
        self._path_id = None

    def path(self, cmd: PathCommand) -> None:
        self._authorize(cmd.source, cmd.epoch)
        for i, wp in enumerate(cmd.waypoints):
            self._check_workspace(wp.pose[:3])
            if wp.speed > self.limits.max_linear_speed or wp.accel > self.limits.max_linear_accel:
                raise CommandRefused("limits", f"waypoint {i}: {wp.speed} m/s, {wp.accel} m/s^2 beyond "
                                     f"{self.limits.max_linear_speed} m/s, {self.limits.max_linear_accel} m/s^2")
        try:
            waypoints = [PathWaypoint(np.asarray(w.pose), w.speed, w.accel, w.blend, w.gripper)
                         for w in cmd.waypoints]
            if self._controller is not None:
                self._start_controller_path(waypoints)
            else:
                self.executor.start_path(waypoints, self.robot.tcp_pose())
        except MotionError as exc:
            raise CommandRefused("limits", str(exc)) from None
        self.watchdog.set_required(False, self.robot.time)
        self._path_id, self._path_total, self._last_reported_index = cmd.path_id, len(waypoints), -1

    def gripper(self, cmd: GripperCommand) -> None:
        self._authorize(cmd.source, cmd.epoch)
        self._command_gripper(cmd.position)

    def stop(self, cmd: StopCommand) -> None:
        """A stop is always safe: accepted from the supervisor and from the current controller. The
        replaced controller's own stop (sent before it heard of the handover) is moot: the handover
        stopped its motion, and the new controller's is not its to stop."""
        if self._superseded(cmd.source, cmd.epoch):
            return
        if cmd.source != "supervisor" and (reason := self.authority.check(cmd.source, cmd.epoch)) is not None:
            raise CommandRefused("no_authority", f"{cmd.source}@{cmd.epoch}: {reason}")
        self._halt(controlled=cmd.controlled, cause=f"stop from {cmd.source}: {cmd.reason}")
        self.watchdog.set_required(False, self.robot.time)

    def drop_monitor(self, cmd: DropMonitorCommand) -> None:
        if not cmd.armed and self._superseded(cmd.source, cmd.epoch):
            return  # the handover disarmed it
        self._authorize(cmd.source, cmd.epoch)
        if cmd.armed:
            self.monitor.arm(self.robot.gripper_width())
        else:
            self.monitor.disarm()

    def reset_robot(self) -> None:
        """After the robot was reset (simulation): hold where it is, forget commands and arming."""
        self.executor.reset(self.robot.tcp_pose())
        self.monitor.disarm()
        self.watchdog.set_required(False, self.robot.time)
        self._path_id, self._settle, self._controller_path = None, None, None
        self._next_obs_t = self._next_state_t = self.robot.time

    def _check_workspace(self, xyz) -> None:
        if not self.config.workspace.contains(xyz):
            raise CommandRefused("workspace", f"target {np.round(xyz, 4).tolist()} outside the workspace")

    def _command_gripper(self, position: float) -> None:
        if self.monitor.armed and position < self.robot.gripper_command() - 1e-6:
            # An opening command is the intended release, never a drop. The skill disarms the monitor
            # before it too, but its disarm crosses the bus and may arrive after the fingers opened.
            self.monitor.disarm()
            self.released_while_armed += 1
        self.robot.set_gripper(position)
        self._settle = _GripperSettle(self.robot.time)

    # --- one control period ----------------------------------------------------------------------

    def step(self) -> StepOutput:
        out = StepOutput()
        now = self.robot.time
        if self._controller is not None:
            self._step_controller(self._controller, out)
        setpoint = self.executor.tick(None if self.executor.has_pose else self.robot.tcp_pose())
        if setpoint.gripper is not None:
            self._command_gripper(setpoint.gripper)
        if setpoint.active:
            if not self.robot.set_tcp_target(setpoint.pose, setpoint.velocity):
                self._stop_executor(controlled=False, cause="setpoint unreachable")
                out.unreachable = True
                self._report(out, "rejected", "IK failed: target unreachable within joint limits")
        self._track_gripper_settle(now, out)
        self._track_progress(out)
        if self.watchdog.check(now):
            self._stop_executor(controlled=True, cause="servo watchdog")
            self.watchdog.set_required(False, now)
            out.watchdog_stop = True
        self.robot.step()
        self._step_count += 1
        self.monitor_ticked = self._step_count % self._monitor_every == 0
        if self.monitor_ticked:
            out.drop = self._check_drop()
        elif self.monitor.armed:
            self.monitor.observe(self.robot.gripper_width())
        state_due = self.robot.time + 1e-9 >= self._next_state_t
        if state_due:
            self._next_state_t = max(self._next_state_t + self._state_period, self.robot.time)
        if state_due or self._publish_state_now:
            self._publish_state_now = False
            out.state = self.state()
        if self.robot.time + 1e-9 >= self._next_obs_t:
            self._next_obs_t = max(self._next_obs_t + self._obs_period, self.robot.time)
            out.obs_due = True
        return out

    def _check_drop(self) -> DropEvent | None:
        event = self.monitor.update(self.robot.time, self.robot.gripper_width(), self.robot.object_detected())
        if event is None:
            return None
        self._drop_seq += 1
        return DropEvent(t=event.t, seq=self._drop_seq, width_at_arm=float(np.clip(event.held_width, 0.0, 0.2)),
                         width=float(np.clip(event.width, 0.0, 0.2)), reason=event.reason.value)

    def _track_gripper_settle(self, now: float, out: StepOutput) -> None:
        if self._settle is None:
            return
        s = self._settle
        s.history.append((now, self.robot.gripper_width()))
        window = self.config.gripper_settle_window_s
        while s.history and s.history[0][0] < now - window:
            s.history.pop(0)
        widths = [w for _, w in s.history]
        if now - s.commanded_at >= self.config.gripper_min_settle_s and \
                max(widths) - min(widths) < self.config.gripper_settle_tolerance_m:
            self._settle = None
            self.executor.gripper_settled()
            if self._controller_path is not None:
                self._controller_path.gripper_settled()
        elif now - s.commanded_at > self.config.gripper_settle_timeout_s:
            self._settle = None
            self.gripper_timeouts += 1
            if self.motion_state is MotionState.WAITING_GRIPPER:
                self._halt(controlled=True, cause="the gripper did not settle")
                self._report(out, "stopped", f"gripper still moving {self.config.gripper_settle_timeout_s:g} s after "
                             f"its command (width {min(widths) * 1000:.1f}-{max(widths) * 1000:.1f} mm)")

    def _track_progress(self, out: StepOutput) -> None:
        if self._path_id is None:
            return
        index = self.waypoint_index
        if index != self._last_reported_index:
            self._last_reported_index = index
            self._report(out, "running")
        if not self.moving and self._settle is None:
            self._report(out, "done" if index >= self._path_total - 1 else "stopped")
            self._path_id = None

    def _report(self, out: StepOutput, state: Literal["running", "done", "rejected", "stopped"],
                reason: str = "") -> None:
        if self._path_id is None:
            return
        self._progress_seq += 1
        out.progress.append(MotionProgress(
            t=self.robot.time, seq=self._progress_seq, path_id=self._path_id,
            waypoint_index=self.waypoint_index, total=self._path_total, state=state, reason=reason))
        if state in ("rejected", "stopped"):
            self._path_id = None

    def state(self) -> RobotState:
        self._state_seq += 1
        r = self.robot
        return RobotState(
            t=r.time, seq=self._state_seq, joints=r.joint_positions().tolist(),
            joint_velocities=r.joint_velocities().tolist(), tcp_pose=r.tcp_pose().tolist(),
            gripper_width=float(np.clip(r.gripper_width(), 0.0, 0.2)),
            gripper_command=float(np.clip(r.gripper_command(), 0.0, 1.0)),
            object_detected=bool(r.object_detected()),
            motion="estop" if self.authority.estop_latched else "fault" if self.fault else self.motion_state.value,
            fault=self.fault,
            epoch=max(self.authority.epoch, 0),
            commanded_tcp_pose=None if (cmd := self.executor.commanded_pose()) is None else cmd.tolist())

    @property
    def monitor_period_s(self) -> float:
        return self._monitor_every * self.config.dt

    @property
    def moving(self) -> bool:
        return self.motion_state is not MotionState.IDLE

    @property
    def motion_state(self) -> MotionState:
        run = self._controller_path
        if run is not None and run.active:
            return MotionState.WAITING_GRIPPER if run.state is ControllerPathState.WAITING_GRIPPER \
                else MotionState.PATH
        return self.executor.state

    @property
    def waypoint_index(self) -> int:
        run = self._controller_path
        if run is not None:
            return run.waypoint_index
        return self._controller_path_index if self._controller is not None else self.executor.waypoint_index

    # --- a robot whose controller runs the paths ------------------------------------------------

    def _stop_executor(self, controlled: bool, cause: str) -> None:
        """Stop the executor's motion; a stop of a moving arm is the last stop, with its cause."""
        if self.moving:
            self.last_stop = ArmStop(self.robot.time, controlled, cause[:200])
        self.executor.stop(controlled=controlled)

    def _halt(self, controlled: bool, cause: str) -> None:
        """Stop every motion. A controlled stop of a servo stream decelerates through the executor's own
        setpoints; a controller path, or any uncontrolled stop, is stopped by the controller too."""
        streaming = self.executor.state is not MotionState.IDLE
        self._stop_executor(controlled, cause)
        if self._controller_path is not None:
            self._end_controller_path(controlled)
        elif self._controller is not None and streaming and not controlled:
            self._controller_halt(controlled=False)

    def _start_controller_path(self, waypoints: list[PathWaypoint]) -> None:
        assert self._controller is not None
        busy = self.executor.state is not MotionState.IDLE or self._controller_path is not None \
            or self._controller_halt_since is not None or not self._controller.at_rest()
        if self._controller_path is not None:
            self._end_controller_path(controlled=True)
        if self.executor.state is not MotionState.IDLE:
            self.executor.stop(controlled=True)
        self._controller_path = ControllerPath(waypoints, wait_for_rest=busy)

    def _send_controller_action(self, robot: ControllerBackend, run: ControllerPath, out: StepOutput) -> None:
        action = run.next_action()
        if isinstance(action, Move):
            if not robot.start_move(action):
                self._report(out, "rejected", f"the controller refused the move to waypoint {action.last}: "
                             f"{robot.fault() or 'moveL returned False'}")
                run.stop()
                self._controller_halt(controlled=True)
        elif isinstance(action, GripperAction):
            self._command_gripper(action.position)

    def _end_controller_path(self, controlled: bool) -> None:
        assert self._controller is not None and self._controller_path is not None
        self._controller_path.stop()
        self._controller_halt(controlled)

    def _controller_halt(self, controlled: bool) -> None:
        assert self._controller is not None
        self._controller.halt(controlled)
        if self._controller_halt_since is None:
            self._controller_halt_since = self._controller.time

    def _watch_controller_stop(self, robot: ControllerBackend, out: StepOutput) -> None:
        """A stop sent to the controller is done once the arm rests; one that does not bite in time is
        sent again as an immediate stop and latched as a fault."""
        since = self._controller_halt_since
        if since is None:
            return
        if robot.at_rest():
            self._controller_halt_since = None
        elif robot.time - since > self.config.controller_stop_timeout_s:
            robot.halt(controlled=False)
            self._controller_halt_since = robot.time
            if not self.fault:
                self.fault = f"the arm was still moving {self.config.controller_stop_timeout_s:g} s after a stop"
                self._report(out, "stopped", f"robot fault: {self.fault}")
                self._publish_state_now = True

    def _step_controller(self, robot: ControllerBackend, out: StepOutput) -> None:
        fault = robot.fault()
        if fault and not self.fault:
            # Latched until the operator's reset (an idle announcement) finds the robot's fault cleared:
            # a short fault must not let a motion stream resume by itself.
            self.fault = fault  # set first: the halt below must not be refused
            self._report(out, "stopped", f"robot fault: {fault}")
            self.watchdog.set_required(False, robot.time)
            self._stop_executor(controlled=False, cause=f"robot fault: {fault}")
            if self._controller_path is not None:
                self._controller_path.stop()
            self._controller_halt(controlled=False)
            self._publish_state_now = True  # the supervisor hears of it at once, not at the next 100 Hz state
        elif self.fault and not fault and self.authority.mode == "idle":
            self.fault = ""  # cleared on the robot and the cell reset (selfvla-ctl reset): motion allowed again
        self._watch_controller_stop(robot, out)
        run = self._controller_path
        if run is None:
            return
        if run.state is ControllerPathState.WAITING_REST and self.executor.state is MotionState.IDLE \
                and robot.at_rest():
            run.at_rest()
        self._send_controller_action(robot, run, out)
        if run.state is ControllerPathState.MOVING:
            running, target = robot.move_status()
            if running:
                run.progress(target)
            else:
                move = run.current
                miss = float(np.linalg.norm(robot.tcp_pose()[:3] - move.waypoints[-1].pose[:3]))
                if miss > self.config.controller_move_tolerance_m:
                    self._report(out, "stopped", f"the controller ended the move {miss * 1000:.1f} mm from "
                                 f"waypoint {move.last}")
                    run.stop()
                    self._controller_halt(controlled=True)
                else:
                    run.move_finished()
                    self._send_controller_action(robot, run, out)  # chain on in the same step
        if not run.active:
            self._controller_path, self._controller_path_index = None, run.waypoint_index
            if self.executor.state is MotionState.IDLE:
                self.executor.reset(robot.tcp_pose())  # the next servo command starts where the path left the arm
