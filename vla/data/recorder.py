"""Full demonstrations in the simulated cell, in process: the scripted operator (privileged planner
and corrector) and the skill engine's state machine drive :class:`BridgeCore` exactly as they would
over the bus, and a frame (both cameras, state, phase) is taken at every observation tick (30 Hz).

Episode: approach (planner, to its stop token) -> skill (full path from where the planner stopped)
-> done; or, with an induced grasp failure, the skill's grasp check fails at pick-up -> correction
(scripted corrector regrasps and lifts, to its stop token) -> resume (the placement path).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal
from pathlib import Path

import numpy as np

from geometry import pose as P
from schemas.messages import (CameraImage, DropMonitorCommand, Mode, ModeAnnouncement, Observation, PathCommand,
                              ServoChunk, StopCommand)
from services.common.config import Frozen, load_config
from services.robot_bridge.core import BridgeCore, CommandRefused
from services.robot_bridge.motion import MotionLimits
from services.robot_bridge.service import BridgeConfig, camera_images, truth_message
from services.robot_bridge.sim.knockout import TransportKnockOut
from services.skills.execution import SendPath, SetDropMonitor, SkillExecution, StopArm
from services.skills.library import Skill, load_library
from vla.backends.scripted import ScriptedConfig, ScriptedCorrector, ScriptedPlanner
from vla.backends.scripted_motion import error
from vla.runtime import ChunkRunner, RuntimeConfig

from .episode import CAMERAS, PHASES, SEGMENTS, Episode, encode_jpeg
from .errors import DataError

import services.skills as _skills_pkg

LIBRARY_DIR = Path(_skills_pkg.__file__).resolve().parent / "library"
INSTRUCTIONS = {"cpu": "extract the CPU from the socket", "ram": "remove the RAM module from the slot"}
# A valid JPEG standing in for the camera images in the scripted operator's observations: it reads
# only state and ground truth, so rendering is done once per frame, for the recording.
_PLACEHOLDER_JPEG = encode_jpeg(np.zeros((8, 8, 3), np.uint8), 50)


class RecordConfig(Frozen):
    # Frame rate of the recording (Hz): the bridge's observation rate.
    fps: float = 30.0
    # Recorded image size (pixels), both cameras.
    image_width: int = 256
    image_height: int = 256
    # JPEG quality of the stored images (OpenCV 0-100).
    jpeg_quality: int = 95
    # An episode still running after this much robot time ends unsuccessful (s).
    max_time_s: float = 120.0
    # Where an episode's induced failure strikes: "pickup" (the skill's grasp fails as the component
    # leaves its seat), "transport" (the part is knocked out of the fingers in the transport, as
    # ``selfvla demo --knock-out`` does, and falls onto the board), "mixed" (the two in turn).
    failure_kind: Literal["pickup", "transport", "mixed"] = "pickup"
    # Corrections allowed per episode (the supervisor's max_corrector_attempts).
    max_corrections: int = 1
    # Human-like variation of the operator per episode: speed scale range, wander amplitude range (m).
    speed_scale: tuple[float, float] = (0.8, 1.2)
    wander_m: tuple[float, float] = (0.004, 0.015)
    # Operator's DART-style execution noise (m, per-step std; ScriptedConfig.noise_m).
    noise_m: float = 0.0
    # ...and its yaw noise (rad, per-step std; ScriptedConfig.noise_rad).
    noise_rad: float = 0.0
    # Operator's angular speed in the last 2 cm (rad/s, ScriptedConfig.fine_angular_speed; None: its
    # angular speed), scaled per episode like its speed.
    fine_angular_speed: float | None = None
    # Operator's kicks near the goal (ScriptedConfig.kick_m, kick_rad, kick_probability).
    kick_m: float = 0.0
    kick_rad: float = 0.0
    kick_probability: float = 0.0
    # End the episode early: "approach" at the planner's stop token (all a planner dataset needs),
    # "correction" at the corrector's stop token (skips the resumed placement); "end" records it all.
    stop_after: Literal["end", "approach", "correction"] = "end"
    # Overrides of the bridge's motion limits (fields of MotionLimits), on top of the cell config's.
    limits: dict[str, float] = {}
    # Expert takeover (HG-DAgger): a learned planner checkpoint drives the approach first, seeing only
    # what the bridge publishes; the operator takes over when it emits its stop token or after a time
    # drawn from takeover_after_s (s), and only the operator's part is recorded. The demonstrations then
    # start where the learned policy goes wrong (hovering a few mm or degrees off, stopping too early).
    takeover_checkpoint: str | None = None
    takeover_after_s: tuple[float, float] = (2.0, 12.0)


@dataclass
class EpisodeSpec:
    task: str
    placement: object  # services.robot_bridge.sim.placements.Placement
    split: str
    seed: int
    grasp_failure: bool
    failure_kind: Literal["pickup", "transport"] = "pickup"


def skill_for(task: str, library_dir: Path = LIBRARY_DIR) -> Skill:
    skills = [s for s in load_library(library_dir).values() if s.task == task]
    if len(skills) != 1:
        raise DataError(f"expected one skill for task {task!r} in {library_dir}, found {len(skills)}")
    return skills[0]


class _Frames:
    """Accumulates per-frame values; ``episode()`` turns them into arrays with actions."""

    def __init__(self):
        self.rows: dict[str, list] = {k: [] for k in ("t", "joints", "tcp", "gripper_width", "gripper_command",
                                                      "cmd_pose", "phase", "segment")}
        self.images: dict[str, list[bytes]] = {c: [] for c in CAMERAS}

    def add(self, cell, commanded: np.ndarray | None, phase: str, segment: str, config: RecordConfig) -> None:
        r = self.rows
        r["t"].append(cell.time)
        r["joints"].append(cell.joint_positions())
        r["tcp"].append(cell.tcp_pose())
        r["gripper_width"].append(cell.gripper_width())
        r["gripper_command"].append(cell.gripper_command())
        # What was commanded (a servo chunk's reference, or the path setpoint), not the tracking filter's
        # output: the labels are the operator's intent, as a teleoperator's recorded commands are.
        r["cmd_pose"].append(cell.commanded_tcp_pose() if commanded is None else commanded)
        r["phase"].append(PHASES.index(phase))
        r["segment"].append(SEGMENTS.index(segment))
        for cam in CAMERAS:
            rgb = cell.render(cam, config.image_width, config.image_height)
            self.images[cam].append(encode_jpeg(rgb, config.jpeg_quality))

    def arrays(self) -> dict[str, np.ndarray]:
        f = {k: np.asarray(v, dtype=np.int8 if k in ("phase", "segment") else np.float64) for k, v in self.rows.items()}
        f["action"] = actions_from(f["cmd_pose"], f["gripper_command"])
        return f


def actions_from(cmd_pose: np.ndarray, gripper_command: np.ndarray) -> np.ndarray:
    """(N, 7): the commanded motion from frame k to frame k+1, ``delta_between(cmd_k, cmd_k+1)`` in the
    base frame, and frame k+1's gripper command (the last frame: no motion, its own command).

    Increments of the commanded pose, not "from the measured TCP to the next target": the bridge chains
    a chunk's steps from its own reference, so a chunk of these steps replays the demonstration; the
    tracking lag between reference and TCP (~1 cm at speed) would otherwise be added to every step."""
    n = len(cmd_pose)
    out = np.zeros((n, 7))
    for k in range(n):
        j = min(k + 1, n - 1)
        out[k, :6] = P.delta_between(cmd_pose[k], cmd_pose[j])
        out[k, 6] = gripper_command[j]
    return out


class EpisodeRecorder:
    """Owns one SimCell and records episodes in it, one after another."""

    def __init__(self, config: RecordConfig = RecordConfig(), cell_config: str | None = None):
        """``cell_config``: the cell config file whose robot_bridge section (core, limits, sim) the
        recording uses, as the bridge would (None: the built-in defaults)."""
        from services.robot_bridge.sim.cell import SimCell
        from services.robot_bridge.sim.config import SimConfig

        bridge = load_config(cell_config).section("robot_bridge", BridgeConfig)
        self.config = config
        self.cell = SimCell(SimConfig(**bridge.sim))
        core = bridge.core.model_copy(update={"dt": self.cell.config.timestep, "obs_hz": config.fps})
        self.core = BridgeCore(core, self.cell, MotionLimits(**{**bridge.limits, **config.limits}))
        self.runtime = RuntimeConfig()
        self.cameras = bridge.cameras
        self.knockout_transport_m = bridge.knock_out_transport_m
        self.learner = None
        if config.takeover_checkpoint is not None:
            from vla.backends.torch_policy import TorchBackend
            from vla.checkpoints import resolve_checkpoint

            backend = TorchBackend(resolve_checkpoint(config.takeover_checkpoint), "planner", self.runtime.rate_hz)
            self.learner = ChunkRunner(backend, self.runtime)

    def close(self) -> None:
        self.cell.close()

    def record(self, spec: EpisodeSpec, skill: Skill | None = None) -> Episode:
        return _Run(self, spec, skill or skill_for(spec.task)).run()


class _Run:
    def __init__(self, rec: EpisodeRecorder, spec: EpisodeSpec, skill: Skill):
        self.rec, self.spec, self.skill = rec, spec, skill
        self.cell, self.core, self.config = rec.cell, rec.core, rec.config
        rng = np.random.default_rng(spec.seed)
        scale = rng.uniform(*self.config.speed_scale)
        base = ScriptedConfig()
        fine_turn = self.config.fine_angular_speed
        op = ScriptedConfig(speed=base.speed * scale, angular_speed=base.angular_speed * scale,
                            wander_m=rng.uniform(*self.config.wander_m), noise_m=self.config.noise_m,
                            noise_rad=self.config.noise_rad, seed=spec.seed,
                            fine_angular_speed=None if fine_turn is None else fine_turn * scale,
                            kick_m=self.config.kick_m, kick_rad=self.config.kick_rad,
                            kick_probability=self.config.kick_probability,
                            step_dt=1.0 / rec.runtime.rate_hz, chunk_steps=rec.runtime.execute_steps)
        self.planner = ChunkRunner(ScriptedPlanner(op), rec.runtime)
        self.corrector = ChunkRunner(ScriptedCorrector(op), rec.runtime)
        self.frames = _Frames()
        self.epoch = max(self.core.authority.epoch, 0)  # epochs only grow over the cell's life
        self.phase = "approach"
        self.policy: ChunkRunner | None = None
        self.controller = ""
        self.execution: SkillExecution | None = None
        self.corrections = 0
        self.correction_held: list[bool] = []  # at each corrector stop token (ground truth, for curation)
        self.transport_knockout = TransportKnockOut(rec.knockout_transport_m)
        self.ended = ""
        self.obs_seq = self.truth_seq = 0
        self.next_infer_t = 0.0
        self.instruction = INSTRUCTIONS[spec.task]
        # With a learned planner first (takeover), frames are taken only once the operator has control.
        self.recording = rec.learner is None
        self.takeover_at = float(rng.uniform(*self.config.takeover_after_s))
        self.takeover: dict = {}

    # --- control hand-overs ----------------------------------------------------------------------

    def announce(self, mode: Mode, controller: str) -> None:
        self.epoch += 1
        self.controller = controller
        self.core.update_mode(ModeAnnouncement(mode=mode, epoch=self.epoch, controller=controller, t=self.cell.time))

    def give_to_policy(self, runner: ChunkRunner, mode: Mode, name: str, phase: str) -> None:
        self.announce(mode, name)
        self.policy, self.phase = runner, phase
        runner.start(self.spec.task, self.instruction, self.cell.time)
        self.next_infer_t = self.cell.time

    def start_skill(self, run: str) -> None:
        self.announce(Mode.SKILL, "skills")
        self.policy = None
        self.phase = "skill" if run == "full" else "resume"
        tcp = self.cell.tcp_pose() if run == "full" else None
        self.execution = SkillExecution(self.skill, run, tcp)
        self.perform(self.execution.start())

    # --- the loop --------------------------------------------------------------------------------

    def run(self) -> Episode:
        self.cell.reset(self.spec.task, self.spec.placement)
        self.core.reset_robot()
        t0 = self.cell.time
        self.give_to_policy(self.rec.learner or self.planner, Mode.PLANNER, "planner", "approach")
        while not self.ended:
            out = self.core.step()
            knockout = self.transport_knockout
            if knockout.pending and knockout.due(self.core.monitor.armed, self.cell.tcp_pose()[:3]):
                self.cell.knock_out()
            if self.execution is not None:
                for progress in out.progress:
                    self.perform(self.execution.on_progress(progress))
                if out.state is not None:
                    self.perform(self.execution.on_state(out.state))
                if out.drop is not None:
                    self.perform(self.execution.on_drop(out.drop))
                self.after_skill_update()
            if out.obs_due and not self.ended and self.recording:
                segment = self.execution.current.phase if self.execution is not None and self.execution.active else "none"
                self.frames.add(self.cell, self.core.executor.commanded_pose(), self.phase, segment, self.config)
            if self.policy is not None and self.policy is self.rec.learner and self.policy_due():
                self.learner_tick(t0)
            elif self.policy is not None and self.policy_due():
                self.policy_tick()
            if self.cell.time - t0 > self.config.max_time_s and not self.ended:
                self.ended = "time limit"
        return self.episode(t0)

    def policy_due(self) -> bool:
        """Like the runtime: once the executed part of the last chunk has run out, or the arm rests."""
        if self.policy.stopped:
            return False
        return self.cell.time + 1e-6 >= self.next_infer_t or not self.core.moving

    def policy_tick(self) -> None:
        self.truth_seq += 1
        self.policy.backend.observe_truth(truth_message(self.cell, self.truth_seq))
        self.obs_seq += 1
        obs = Observation(t=self.cell.time, seq=self.obs_seq, state=self.core.state(),
                          images=[CameraImage(camera="wrist", width=8, height=8, jpeg=_PLACEHOLDER_JPEG)])
        decision = self.policy.act(obs)
        if decision.stop and self.phase == "correction":
            self.correction_held.append(bool(self.cell.truth()["component_held"]))
        if decision.stop and self.config.stop_after in ("approach", "correction") and self.phase == self.config.stop_after:
            self.ended = f"stopped after {self.phase}"
        elif decision.stop:
            if self.phase == "approach" and self.spec.grasp_failure and self.spec.failure_kind == "transport":
                self.transport_knockout.schedule()
            elif self.phase == "approach" and self.spec.grasp_failure:
                self.cell.induce_grasp_failure()
            self.start_skill("full" if self.phase == "approach" else "resume")
        elif decision.steps is not None:
            self.next_infer_t = self.cell.time + len(decision.steps) * self.policy.step_dt
            self.core.servo(ServoChunk(source=self.controller, epoch=self.epoch, obs_seq=obs.seq,
                                       dt=self.policy.step_dt, steps=decision.steps.tolist()))

    def learner_tick(self, t0: float) -> None:
        """The learned planner's inference on what the bridge would publish; the operator takes over at
        its stop token or once the drawn time has passed."""
        self.obs_seq += 1
        obs = Observation(t=self.cell.time, seq=self.obs_seq, state=self.core.state(),
                          images=camera_images(self.cell, self.rec.cameras))
        decision = self.policy.act(obs)
        because = "stop" if decision.stop else "time" if self.cell.time - t0 >= self.takeover_at else ""
        if because:
            pos, rot = error(self.cell.tcp_pose(), np.asarray(self.cell.pregrasp_pose()))
            self.takeover = {"because": because, "t_s": round(self.cell.time - t0, 3),
                             "error_mm": round(pos * 1000.0, 2), "error_deg": round(float(np.rad2deg(rot)), 2),
                             "checkpoint": self.config.takeover_checkpoint}
            self.recording = True
            self.give_to_policy(self.planner, Mode.PLANNER, "planner", "approach")
            # the first frame is the state taken over: the operator may stop at once (the learned
            # policy stopped within its tolerance), and that is a stop example too
            self.frames.add(self.cell, self.core.executor.commanded_pose(), self.phase, "none", self.config)
        elif decision.steps is not None:
            self.next_infer_t = self.cell.time + len(decision.steps) * self.policy.step_dt
            try:
                self.core.servo(ServoChunk(source=self.controller, epoch=self.epoch, obs_seq=obs.seq,
                                           dt=self.policy.step_dt, steps=decision.steps.tolist()))
            except CommandRefused:
                self.next_infer_t = self.cell.time  # an out-of-limits chunk moves nothing: infer again

    def perform(self, actions) -> None:
        try:
            self._perform(actions)
        except CommandRefused as exc:
            raise DataError(f"the bridge refused the skill's command ({exc}); the skill library and the "
                            "bridge's motion limits disagree (RecordConfig.limits overrides the limits)") from None

    def _perform(self, actions) -> None:
        for a in actions:
            if isinstance(a, SendPath):
                self.core.path(PathCommand(source="skills", epoch=self.epoch, path_id=a.path_id,
                                           waypoints=list(a.waypoints)))
            elif isinstance(a, SetDropMonitor):
                self.core.drop_monitor(DropMonitorCommand(source="skills", epoch=self.epoch, armed=a.armed))
            elif isinstance(a, StopArm):
                self.core.stop(StopCommand(source="skills", epoch=self.epoch, reason=a.reason[:200]))

    def after_skill_update(self) -> None:
        ex = self.execution
        if ex.state == "done":
            self.ended = "skill done"
        elif ex.state == "failed":
            self.execution = None
            correctable = ex.reason in ("grasp_failed", "dropped")
            if correctable and self.corrections < self.config.max_corrections:
                self.corrections += 1
                self.give_to_policy(self.corrector, Mode.CORRECTOR, "corrector", "correction")
            else:
                self.ended = f"skill failed: {ex.reason}"

    def episode(self, t0: float) -> Episode:
        frames = self.frames.arrays()
        if len(frames["t"]) == 0:
            raise DataError("episode recorded no frames")
        truth = self.cell.truth()
        phases = frames["phase"]
        p = self.spec.placement
        meta = {
            "task": self.spec.task, "instruction": self.instruction,
            "placement": {"x": p.x, "y": p.y, "yaw_deg": p.yaw_deg, "split": self.spec.split},
            "seed": self.spec.seed, "fps": self.config.fps, "frames": int(len(phases)),
            "image_size": [self.config.image_height, self.config.image_width], "cameras": list(CAMERAS),
            "grasp_failure_induced": self.spec.grasp_failure, "corrections": self.corrections,
            "failure_kind": self.spec.failure_kind if self.spec.grasp_failure else None,
            "correction_held": self.correction_held,
            "phase_counts": {name: int(np.sum(phases == i)) for i, name in enumerate(PHASES)},
            "ended_because": self.ended, "duration_s": round(self.cell.time - t0, 4),
            "success": bool(truth.get("component_placed", False)),
            "truth_flags": {k: bool(v) for k, v in truth.items() if isinstance(v, (bool, np.bool_))},
        }
        if self.takeover:
            meta["takeover"] = self.takeover
        return Episode(frames, self.frames.images, meta)
