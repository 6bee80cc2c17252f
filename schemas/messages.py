"""Every message on the SELF-VLA bus, as a pydantic model (docs/architecture.md, "The wire contract").

Each model carries its schema name and version as class variables; the codec puts them on the wire.
Models are frozen and strict about types, finite numbers and ranges, so a payload that validates is
safe to act on. Times are the bridge's clock in seconds; ``seq`` increases per publisher.
"""

from __future__ import annotations

import math
from enum import Enum
from typing import Annotated, Any, ClassVar, Literal, get_args

from pydantic import AfterValidator, BaseModel, ConfigDict, Field, field_validator, model_validator

# The paper encodes the stop token in the gripper dimension with a value no gripper command takes.
STOP_TOKEN = 255.0

Finite = Annotated[float, Field(allow_inf_nan=False)]
Seconds = Annotated[float, Field(ge=0.0, allow_inf_nan=False)]
Seq = Annotated[int, Field(ge=0)]
Unit = Annotated[float, Field(ge=0.0, le=1.0, allow_inf_nan=False)]
Joints = Annotated[list[Finite], Field(min_length=6, max_length=6)]
Epoch = Annotated[int, Field(ge=0)]
Name = Annotated[str, Field(min_length=1, max_length=64, pattern=r"^[A-Za-z0-9_.\-]+$")]

# Sanity bounds of the wire format; the bridge enforces the cell's own (tighter) limits from config.
MAX_POSITION_M = 5.0
MAX_SERVO_STEP_M = 0.05
MAX_SERVO_STEP_RAD = 0.5
MAX_CHUNK_STEPS = 64
MAX_PATH_WAYPOINTS = 256

# The two disassembly tasks, and the instruction an episode carries when its run request names none.
Task = Literal["cpu", "ram"]
TASKS: tuple[Task, ...] = ("cpu", "ram")
INSTRUCTIONS: dict[str, str] = {"cpu": "extract the CPU from the socket", "ram": "remove the RAM module from the slot"}
Split = Literal["paper8", "train", "test"]


class Message(BaseModel):
    """Base of every wire message."""

    model_config = ConfigDict(frozen=True, extra="forbid", strict=False, allow_inf_nan=False)
    SCHEMA: ClassVar[str] = ""
    VERSION: ClassVar[int] = 1


def _check_pose(pose: list[float]) -> list[float]:
    if any(abs(v) > MAX_POSITION_M for v in pose[:3]):
        raise ValueError(f"position {pose[:3]} beyond {MAX_POSITION_M} m")
    if math.sqrt(sum(v * v for v in pose[3:])) > 2.0 * math.pi:
        raise ValueError("rotation vector longer than 2*pi")
    return pose


Pose = Annotated[list[Finite], Field(min_length=6, max_length=6), AfterValidator(_check_pose)]


# --- robot -------------------------------------------------------------------------------------


class RobotState(Message):
    SCHEMA = "robot.state"
    VERSION = 3
    t: Seconds
    seq: Seq
    joints: Joints  # rad
    joint_velocities: Joints  # rad/s
    tcp_pose: Pose  # [x, y, z, rx, ry, rz] base frame, UR axis-angle
    gripper_width: Annotated[float, Field(ge=0.0, le=0.2, allow_inf_nan=False)]  # m, measured gap
    gripper_command: Unit  # 0 open .. 1 closed
    object_detected: bool
    motion: Literal["idle", "path", "servo", "stopping", "waiting_gripper", "estop", "fault"] = "idle"
    # The control authority the bridge applied when it took this state: the epoch of the mode
    # announcement in force (0 before the first), so an observer labels each state with its mode.
    epoch: Epoch = 0
    # Where the commands aim now: a servo chunk's open-loop reference, otherwise the path setpoint
    # (None before the first command). The recorder's action labels are increments of it.
    commanded_tcp_pose: Pose | None = None
    # Why the robot cannot move ('' when it can): a real controller's protective or emergency stop, a
    # lost link, a stopped control script, a gripper fault. Motion commands are refused while it is set.
    fault: Annotated[str, Field(max_length=300)] = ""


class CameraImage(Message):
    SCHEMA = "robot.camera_image"
    camera: Name
    width: Annotated[int, Field(ge=8, le=4096)]
    height: Annotated[int, Field(ge=8, le=4096)]
    jpeg: Annotated[bytes, Field(min_length=4, max_length=8_000_000)]
    # Robot clock (s) when the frame was captured: the observation's time for a rendered camera; for a
    # real camera the newest frame's capture, older than the state it is published with.
    t_capture: Seconds | None = None

    @field_validator("jpeg")
    @classmethod
    def _is_jpeg(cls, v: bytes) -> bytes:
        if v[:2] != b"\xff\xd8":
            raise ValueError("image is not JPEG (missing SOI marker)")
        return v


class Observation(Message):
    SCHEMA = "robot.obs"
    VERSION = 3
    t: Seconds
    seq: Seq
    state: RobotState
    images: Annotated[list[CameraImage], Field(min_length=1, max_length=8)]


class ServoChunk(Message):
    """An action chunk: per step ``[dx, dy, dz, drx, dry, drz, g]`` (base-frame TCP delta, gripper in
    [0, 1] or the stop token), each step reached after ``dt`` seconds."""

    SCHEMA = "robot.cmd.servo"
    VERSION = 2
    source: Name
    epoch: Epoch
    obs_seq: Seq
    dt: Annotated[float, Field(gt=0.0, le=1.0, allow_inf_nan=False)]
    # The backend that made the chunk (e.g. torch, scripted): a recording tells a learned policy's part
    # from the operator's after an expert takeover.
    policy: Name | None = None
    steps: Annotated[list[Annotated[list[Finite], Field(min_length=7, max_length=7)]],
                     Field(min_length=1, max_length=MAX_CHUNK_STEPS)]

    @field_validator("steps")
    @classmethod
    def _steps_in_range(cls, steps: list[list[float]]) -> list[list[float]]:
        for i, s in enumerate(steps):
            # hypot, not a sum of squares: a finite 1e308 overflows ** (found by tests/fuzz)
            if math.hypot(s[0], s[1], s[2]) > MAX_SERVO_STEP_M:
                raise ValueError(f"step {i}: translation beyond {MAX_SERVO_STEP_M} m")
            if math.hypot(s[3], s[4], s[5]) > MAX_SERVO_STEP_RAD:
                raise ValueError(f"step {i}: rotation beyond {MAX_SERVO_STEP_RAD} rad")
            if not (0.0 <= s[6] <= 1.0 or s[6] == STOP_TOKEN):
                raise ValueError(f"step {i}: gripper {s[6]} outside [0, 1] and not the stop token")
        return steps


class PathWaypoint(Message):
    SCHEMA = "robot.path_waypoint"
    pose: Pose  # base frame target
    speed: Annotated[float, Field(gt=0.0, le=3.0, allow_inf_nan=False)]  # m/s tool speed
    accel: Annotated[float, Field(gt=0.0, le=15.0, allow_inf_nan=False)]  # m/s^2
    blend: Annotated[float, Field(ge=0.0, le=0.2, allow_inf_nan=False)]  # m, 0 = stop exactly
    gripper: Unit | None = None  # gripper action executed on reaching this waypoint


class PathCommand(Message):
    SCHEMA = "robot.cmd.path"
    source: Name
    epoch: Epoch
    path_id: Name
    waypoints: Annotated[list[PathWaypoint], Field(min_length=1, max_length=MAX_PATH_WAYPOINTS)]


class GripperCommand(Message):
    SCHEMA = "robot.cmd.gripper"
    source: Name
    epoch: Epoch
    position: Unit  # 0 open .. 1 closed
    speed: Unit = 1.0
    force: Unit = 0.5


class StopCommand(Message):
    SCHEMA = "robot.cmd.stop"
    source: Name
    epoch: Epoch
    controlled: bool = True  # False: immediate (estop-like) hold
    reason: Annotated[str, Field(max_length=200)] = ""


class DropMonitorCommand(Message):
    SCHEMA = "robot.cmd.drop_monitor"
    source: Name
    epoch: Epoch
    armed: bool


class MotionProgress(Message):
    """Bridge -> skills: progress of the current path."""

    SCHEMA = "robot.motion_progress"
    t: Seconds
    seq: Seq
    path_id: Name
    waypoint_index: Annotated[int, Field(ge=-1)]  # last waypoint reached, -1 before the first
    total: Annotated[int, Field(ge=1)]
    state: Literal["running", "done", "rejected", "stopped"]
    reason: Annotated[str, Field(max_length=200)] = ""


class DropEvent(Message):
    SCHEMA = "robot.events.drop"
    t: Seconds
    seq: Seq
    width_at_arm: Annotated[float, Field(ge=0.0, le=0.2, allow_inf_nan=False)]
    width: Annotated[float, Field(ge=0.0, le=0.2, allow_inf_nan=False)]
    reason: Annotated[str, Field(max_length=200)]


class CommandRejected(Message):
    """Bridge -> all: a motion command was refused (authority, limits, validation)."""

    SCHEMA = "robot.events.rejected"
    VERSION = 2
    t: Seconds
    seq: Seq
    key: Annotated[str, Field(max_length=200)]
    source: Annotated[str, Field(max_length=64)] = ""
    reason: Annotated[str, Field(max_length=300)]
    kind: Annotated[str, Field(max_length=64)] = ""  # e.g. workspace, limits, no_authority (the bridge's counters)


# --- skills ------------------------------------------------------------------------------------


class SkillInvoke(Message):
    SCHEMA = "skills.invoke"
    skill: Name
    run: Literal["full", "resume"] = "full"
    episode_id: Name
    epoch: Epoch


class SkillInvokeReply(Message):
    SCHEMA = "skills.invoke_reply"
    accepted: bool
    reason: Annotated[str, Field(max_length=300)] = ""


class SkillSelectRequest(Message):
    SCHEMA = "skills.select_request"
    instruction: Annotated[str, Field(min_length=1, max_length=300)]


class SkillSelection(Message):
    """The skill engine's answer to ``skills/select``: the paper's k = argmax_k psi_k(f_l(l))."""

    SCHEMA = "skills.selection"
    skill: Name | None
    task: Task | None
    refused: bool
    reason: Annotated[str, Field(max_length=300)] = ""
    scores: dict[str, Finite] = Field(default_factory=dict)


class SkillFailure(str, Enum):
    """Why a skill run failed. The correctable ones hand control to the corrector."""

    GRASP_FAILED = "grasp_failed"  # the grasp check found the fingers closed on nothing
    DROPPED = "dropped"  # the drop monitor saw the part leave the fingers
    MOTION_STOPPED = "motion_stopped"  # the bridge stopped the path (estop, watchdog, a stop command)
    MOTION_REJECTED = "motion_rejected"  # the bridge refused the path or could not reach a setpoint
    CANCELLED = "cancelled"  # the mode changed under the run (abort, another controller)


CORRECTABLE_FAILURES = frozenset({SkillFailure.GRASP_FAILED, SkillFailure.DROPPED})
SkillSegment = Literal["none", "pick", "lift", "place"]


class SkillStatus(Message):
    SCHEMA = "skills.status"
    VERSION = 2
    t: Seconds
    seq: Seq
    skill: Name
    episode_id: Name
    run: Literal["full", "resume"]
    state: Literal["running", "grasp_ok", "done", "failed"]
    waypoint_index: Annotated[int, Field(ge=-1)]
    total: Annotated[int, Field(ge=0)]
    reason: Annotated[str, Field(max_length=300)] = ""
    failure: SkillFailure | None = None  # set when state is failed
    segment: SkillSegment = "none"  # the path segment running (none: before the first, or a resume's check)


# --- policies ----------------------------------------------------------------------------------


class StopTokenEvent(Message):
    """The policy emitted the stop token (``planner/stop`` or ``corrector/stop``)."""

    SCHEMA = "policy.stop"
    VERSION = 2
    source: Name
    epoch: Epoch
    obs_seq: Seq
    gripper_value: Finite  # the decoded value that crossed the threshold
    t: Seconds
    policy: Name | None = None  # the backend that emitted it


# --- supervisor --------------------------------------------------------------------------------


class Mode(str, Enum):
    IDLE = "idle"
    PLANNER = "planner"
    SKILL = "skill"
    CORRECTOR = "corrector"
    E2E = "e2e"
    DONE = "done"
    FAILED = "failed"
    ESTOP = "estop"


# Who may command motion in each mode (the control authority); no entry: nobody.
CONTROLLER_OF_MODE: dict[Mode, str] = {Mode.PLANNER: "planner", Mode.SKILL: "skills", Mode.CORRECTOR: "corrector",
                                       Mode.E2E: "planner"}
POLICY_ROLES: tuple[str, ...] = ("planner", "corrector")


class OperatorVariation(Message):
    """Per-episode settings of the scripted (privileged) operator, the fields of its ScriptedConfig an
    episode overrides (None: the service's configured value). Learned policies ignore them."""

    SCHEMA = "supervisor.operator_variation"
    speed: Annotated[float, Field(gt=0.0, le=1.0, allow_inf_nan=False)] | None = None
    angular_speed: Annotated[float, Field(gt=0.0, le=5.0, allow_inf_nan=False)] | None = None
    fine_angular_speed: Annotated[float, Field(gt=0.0, le=5.0, allow_inf_nan=False)] | None = None
    wander_m: Annotated[float, Field(ge=0.0, le=0.1, allow_inf_nan=False)] | None = None
    noise_m: Annotated[float, Field(ge=0.0, le=0.05, allow_inf_nan=False)] | None = None
    noise_rad: Annotated[float, Field(ge=0.0, le=0.5, allow_inf_nan=False)] | None = None
    kick_m: Annotated[float, Field(ge=0.0, le=0.05, allow_inf_nan=False)] | None = None
    kick_rad: Annotated[float, Field(ge=0.0, le=0.5, allow_inf_nan=False)] | None = None
    kick_probability: Unit | None = None
    seed: Annotated[int, Field(ge=0, le=2**31 - 1)] | None = None
    # Expert takeover: with a learned planner configured to go first (planner takeover_checkpoint), the
    # operator takes over after this much robot time (s), or at the learned planner's stop token.
    takeover_after_s: Annotated[float, Field(ge=0.0, le=600.0, allow_inf_nan=False)] | None = None

    def overrides(self) -> dict[str, float | int]:
        """The ScriptedConfig fields this variation sets."""
        return {k: v for k, v in self.model_dump(exclude={"takeover_after_s"}).items() if v is not None}


CarryPhase = Literal["lift", "transport", "descent"]


class CarryFailure(Message):
    """A failure of the carry as the world makes one, drawn once per episode
    (``services/common/carry_failure.py``) and applied by the simulated cell without feedback on the
    part's state. ``push``: a pusher moving at ``speed_m_s`` relative to the TCP along ``direction``
    (tool frame) for ``stroke_m``, with at most ``force_n``; ``slip``: the pads' friction scaled by
    ``friction_scale`` until the gripper next opens. It happens in ``phase`` of the carry at ``at_m``:
    lift, the TCP's rise above where the drop monitor armed; transport, its horizontal distance from
    there; descent, its depth below the carry's highest point."""

    SCHEMA = "sim.carry_failure"
    kind: Literal["push", "slip"]
    phase: CarryPhase
    at_m: Annotated[float, Field(ge=0.0, le=1.0, allow_inf_nan=False)]
    direction: Annotated[list[Finite], Field(min_length=3, max_length=3)] = [0.0, 0.0, 1.0]
    speed_m_s: Annotated[float, Field(gt=0.0, le=2.0, allow_inf_nan=False)] = 0.5
    stroke_m: Annotated[float, Field(gt=0.0, le=0.2, allow_inf_nan=False)] = 0.05
    force_n: Annotated[float, Field(gt=0.0, le=500.0, allow_inf_nan=False)] = 100.0
    friction_scale: Annotated[float, Field(gt=0.0, le=1.0, allow_inf_nan=False)] = 1.0


KnockOutPhase = Literal["any", "lift", "transport", "descent", "placement"]
KNOCK_OUT_PHASES: tuple[str, ...] = get_args(KnockOutPhase)


class EpisodeOptions(Message):
    """What a run request may ask of one episode besides task, mode and seed."""

    SCHEMA = "supervisor.episode_options"
    # Placement split of a simulated episode (None: the supervisor's sim_split).
    split: Split | None = None
    # The language instruction (None: the task's default, INSTRUCTIONS).
    instruction: Annotated[str, Field(min_length=1, max_length=300)] | None = None
    # Simulation only: a failure of the carry. "placement": the part pushed out past the fingertips
    # 10 cm into the transport (the same every time: for tests and latency benchmarks); lift, transport,
    # descent or any (of the three): a CarryFailure drawn from the episode's seed in that phase.
    knock_out: KnockOutPhase | None = None
    # Simulation only: the next grasp fails as the part leaves its seat, or every grasp does.
    grasp_failure: Literal["next", "every"] | None = None
    # End the episode at the planner's stop token (approach) or the corrector's (correction): all a
    # planner or corrector dataset needs. The episode ends done, its report says why.
    stop_after: Literal["approach", "correction"] | None = None
    # The scripted operator's variation for this episode (demonstrations).
    operator: OperatorVariation | None = None


class ModeAnnouncement(Message):
    """Control authority: only ``controller`` may command motion, and only with this ``epoch``."""

    SCHEMA = "supervisor.mode"
    VERSION = 2
    mode: Mode
    epoch: Epoch
    controller: Name | None = None
    episode_id: Annotated[str, Field(max_length=64)] = ""
    task: Task | None = None
    instruction: Annotated[str, Field(max_length=300)] = ""  # the language instruction of the episode
    t: Seconds
    operator: OperatorVariation | None = None  # the episode's scripted-operator variation, if any


class ControlRequest(Message):
    SCHEMA = "supervisor.ctl_request"
    VERSION = 2
    command: Literal["run", "abort", "estop", "reset", "status"]
    task: Task | None = None
    mode: Literal["selfvla", "e2e"] = "selfvla"
    seed: Annotated[int, Field(ge=0, le=2**31 - 1)] | None = None
    options: EpisodeOptions = EpisodeOptions()


class TimelineEntry(Message):
    SCHEMA = "supervisor.timeline_entry"
    mode: Mode
    t_start: Seconds
    t_end: Seconds | None = None
    note: Annotated[str, Field(max_length=300)] = ""


class StopError(Message):
    """Where the planner's stop token came against the true pre-grasp pose (simulation only)."""

    SCHEMA = "supervisor.stop_error"
    distance_mm: Annotated[float, Field(ge=0.0, allow_inf_nan=False)]
    horizontal_mm: Annotated[float, Field(ge=0.0, allow_inf_nan=False)]
    angle_deg: Annotated[float, Field(ge=0.0, allow_inf_nan=False)]
    tolerance_mm: Annotated[float, Field(ge=0.0, allow_inf_nan=False)]  # the task's horizontal tolerance
    tolerance_deg: Annotated[float, Field(ge=0.0, allow_inf_nan=False)] | None = None  # and its angle's
    height_mm: Annotated[float, Field(allow_inf_nan=False)] | None = None  # signed: above the pre-grasp pose > 0


# Why a failed episode failed (services/supervisor/report.py, failure_category): the same for both modes.
FAILURE_CATEGORIES = (
    "stopped_outside_region",  # the planner's stop token came outside the valid pre-grasp region
    "no_stop",  # no stop token within the phase's (planner, end-to-end) limit
    "skill_failed",  # the skill failed physically, or finished without the part in the tray (where: ended_because)
    "grasp_check_failed",  # the grasp check failed and the corrector did not recover it
    "dropped_not_recovered",  # the drop monitor fired and the corrector did not recover it
    "corrector_gave_up",  # the corrector did not emit its stop token within its limit
    "refused_commands",  # the episode ran out of time while the bridge refused its policy's commands
    "time_limit",  # the episode's time limit, none of the above
    "not_placed",  # ended by its own end condition without the part at rest in the tray
    "estop_abort",  # an emergency stop, an operator abort or a robot fault
    "service_lost",  # a service the episode needed disappeared (or the supervisor restarted)
)
FailureCategory = Literal[FAILURE_CATEGORIES]  # type: ignore[valid-type]


class EpisodeReport(Message):
    SCHEMA = "supervisor.episode_report"
    VERSION = 3
    episode_id: Name
    task: Task
    mode: Literal["selfvla", "e2e"]
    planner: str
    corrector: str
    seed: int | None
    approaching: bool
    disassembly: bool
    final_success: bool
    duration_s: Seconds
    ended_because: Annotated[str, Field(max_length=300)]
    timeline: list[TimelineEntry]
    corrector_attempts: Annotated[int, Field(ge=0)] = 0
    stop_error: StopError | None = None  # simulation: the planner's stop pose error (None: no stop, a real cell)
    category: FailureCategory | None = None  # a failed episode's (no final success) failure category
    # Start to the release of the part (the time of a successful episode, as the paper times them).
    time_to_release_s: Seconds | None = None
    refused_commands: Annotated[int, Field(ge=0)] = 0  # the bridge's refusals during the episode
    refused_by_reason: dict[Annotated[str, Field(max_length=64)], int] = Field(default_factory=dict)
    placement_pose: Pose | None = None  # simulation: the component's pose at the start
    carry_failure: CarryFailure | None = None  # simulation: the carry's drawn failure, if one was asked for


class ControlReply(Message):
    SCHEMA = "supervisor.ctl_reply"
    ok: bool
    message: Annotated[str, Field(max_length=2000)] = ""
    mode: Mode | None = None
    epoch: Epoch | None = None
    episode_id: Annotated[str, Field(max_length=64)] = ""  # the running (or last) episode
    report: EpisodeReport | None = None  # the last finished episode's report


# --- service introspection ---------------------------------------------------------------------


class StatusQuery(Message):
    SCHEMA = "admin.status_query"


class ServiceStatus(Message):
    SCHEMA = "admin.service_status"
    service: Name
    uptime_s: Seconds
    received: Annotated[int, Field(ge=0)]
    rejected: Annotated[int, Field(ge=0)]
    rejected_by_reason: dict[str, int] = Field(default_factory=dict)
    last_error: Annotated[str, Field(max_length=1000)] = ""
    extra: dict[str, Any] = Field(default_factory=dict)


# --- simulation only ---------------------------------------------------------------------------


class GroundTruth(Message):
    """Privileged simulation state for the scripted operator and evaluation; never fed to a policy."""

    SCHEMA = "sim.truth"
    t: Seconds
    seq: Seq
    task: Task
    flags: dict[str, bool]
    component_pose: Pose
    pregrasp_pose: Pose  # where the skill must start (the valid pre-grasp region's centre)
    pregrasp_tolerance_m: Annotated[float, Field(gt=0.0, allow_inf_nan=False)]
    pregrasp_tolerance_rad: Annotated[float, Field(gt=0.0, allow_inf_nan=False)] = 0.05
    grasp_pose: Pose  # TCP pose that grasps the component where it lies now (for a regrasp)
    # The regrasp's opening (pad gap, m; None: fully open) and whether any grasp the gripper reaches
    # there touches nothing but the part (False: the resting pose is unrecoverable by a grasp; None: not
    # checked, as the simulated cell plans the regrasp only while the corrector holds control).
    grasp_open_width_m: Annotated[float, Field(gt=0.0, le=0.2, allow_inf_nan=False)] | None = None
    grasp_clear: bool | None = True


class Perturbation(Message):
    SCHEMA = "sim.perturb"
    kind: Literal["knock_out", "grasp_failure", "carry_failure"]
    # knock_out: now, or in the placement transport (robot_bridge.knock_out_transport_m after the next
    # arming of the drop monitor); grasp_failure: the next grasp, or every one; carry_failure: ``failure``
    at: Literal["now", "placement", "every"] = "now"
    failure: CarryFailure | None = None

    @model_validator(mode="after")
    def _failure_with_its_kind(self) -> Perturbation:
        if (self.kind == "carry_failure") != (self.failure is not None):
            raise ValueError("a carry_failure perturbation carries its failure, and only it does")
        return self


class SimReset(Message):
    """Put the simulated cell in a fresh episode: task, placement split and seed."""

    SCHEMA = "sim.reset"
    task: Task
    split: Split = "test"
    seed: Annotated[int, Field(ge=0, le=2**31 - 1)] = 0


ALL_MESSAGES: tuple[type[Message], ...] = (
    RobotState, CameraImage, Observation, ServoChunk, PathWaypoint, PathCommand, GripperCommand,
    StopCommand, DropMonitorCommand, MotionProgress, DropEvent, CommandRejected, SkillInvoke,
    SkillInvokeReply, SkillSelectRequest, SkillSelection, SkillStatus, StopTokenEvent, OperatorVariation,
    EpisodeOptions, ModeAnnouncement, ControlRequest, TimelineEntry,
    StopError, EpisodeReport, ControlReply, StatusQuery, ServiceStatus, GroundTruth, CarryFailure, Perturbation,
    SimReset,
)
