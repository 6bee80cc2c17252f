"""The policy runtime the planner and the corrector share: a thin Zenoh edge around a backend.

When the supervisor's mode names this role as the controller, each due observation goes to the
backend (in this service's own loop, never in a Zenoh callback) and the resulting chunk to the
bridge, stamped with the current epoch; the stop token is published on ``<role>/stop``.
"""

from __future__ import annotations

import time
from collections import deque
from typing import Any, Literal

from pydantic import Field

from schemas.errors import ConfigError
from schemas.messages import (
    GroundTruth,
    Mode,
    ModeAnnouncement,
    Observation,
    OperatorVariation,
    ServoChunk,
    StopTokenEvent,
)
from services.common.config import CellConfig, Frozen
from services.common.service import Service, percentiles
from services.common.workspace import cell_workspace
from vla.checkpoints import resolve_checkpoint
from vla.runtime import ChunkRunner, RuntimeConfig


class PolicyServiceConfig(Frozen):
    # Policy backend: scripted (privileged, simulation only), torch (a compact VLA checkpoint), teleop
    # (a person at an input device: demonstrations on a real or simulated cell), zero (holds still at
    # once: times the loop without policy compute), openpi (any openpi policy server: a fine-tuned pi0.5,
    # or `selfvla serve-policy`) or openvla (an OpenVLA / OpenVLA-OFT deploy server).
    backend: Literal["scripted", "torch", "teleop", "zero", "openpi", "openvla"] = "scripted"
    runtime: RuntimeConfig = RuntimeConfig()
    # torch: a checkpoint file, or the name of one shipped in vla/checkpoints (e.g. planner_10hz).
    checkpoint: str | None = None
    # Planner only: the end-to-end baseline's checkpoint, run when the supervisor's mode is e2e.
    e2e_checkpoint: str | None = None
    # CPU threads for inference.
    threads: int = 1
    # torch: run the checkpoint folded into one ONNX graph (normalisation in the weights) in ONNX Runtime,
    # or the torch module as trained (the reference the fast path is tested against).
    engine: Literal["onnxruntime", "torch"] = "onnxruntime"
    # torch: the stop token is emitted where the model's stop probability passes this.
    stop_probability: float = 0.5
    # Settings of the scripted backend (fields of vla.backends.scripted.ScriptedConfig).
    scripted: dict[str, Any] = Field(default_factory=dict)
    # Settings of the teleop backend (fields of vla.backends.teleop.TeleopConfig: device, mapping, ...).
    teleop: dict[str, Any] = Field(default_factory=dict)
    # Settings of the openpi backend (vla.backends.openpi.OpenpiConfig: host, port, keys, image_size, ...).
    openpi: dict[str, Any] = Field(default_factory=dict)
    # Settings of the openvla backend (vla.backends.openvla.OpenvlaConfig: host, port, protocol, ...).
    openvla: dict[str, Any] = Field(default_factory=dict)
    # Scripted backend, expert takeover (HG-DAgger): this learned checkpoint drives first in an episode
    # whose operator variation sets takeover_after_s; the operator takes over then or at its stop token.
    takeover_checkpoint: str | None = None


def make_backend(role: str, config: PolicyServiceConfig, operator: OperatorVariation | None = None):
    """The role's backend; ``operator``: an episode's variation of the scripted operator (others ignore it)."""
    if config.backend == "scripted":
        from vla.backends.scripted import ScriptedConfig, ScriptedCorrector, ScriptedPlanner

        settings = {**config.scripted, **(operator.overrides() if operator is not None else {})}
        cfg = ScriptedConfig(step_dt=1.0 / config.runtime.rate_hz, **settings)
        scripted = ScriptedCorrector(cfg) if role == "corrector" else ScriptedPlanner(cfg)
        if config.takeover_checkpoint and operator is not None and operator.takeover_after_s is not None:
            from vla.backends.takeover import TakeoverBackend

            learner = _torch_backend(config.takeover_checkpoint, role, config)
            return TakeoverBackend(learner, scripted, operator.takeover_after_s, config.runtime.stop_threshold)
        return scripted
    if config.backend == "torch":
        return _torch_backend(config.checkpoint, role, config)
    if config.backend == "teleop":
        from vla.backends.teleop import make_teleop_backend

        return make_teleop_backend(config.teleop, config.runtime)
    if config.backend == "zero":
        from vla.backends.zero import ZeroBackend

        return ZeroBackend(config.runtime.execute_steps)
    if config.backend == "openpi":
        from vla.backends.openpi import OpenpiBackend, OpenpiConfig

        return OpenpiBackend(_section(OpenpiConfig, config.openpi, "openpi"), config.runtime.stop_threshold)
    if config.backend == "openvla":
        from vla.backends.openvla import OpenvlaBackend, OpenvlaConfig

        return OpenvlaBackend(_section(OpenvlaConfig, config.openvla, "openvla"), config.runtime.stop_threshold)
    raise ConfigError(f"policy backend {config.backend!r} is not available")


def _section(model, raw: dict[str, Any], name: str):
    from pydantic import ValidationError

    try:
        return model(**raw)
    except ValidationError as exc:
        raise ConfigError(f"{name} backend settings: {exc}") from None


def _torch_backend(checkpoint: str | None, role: str, config: PolicyServiceConfig):
    from vla.backends.torch_policy import TorchBackend

    if not checkpoint:
        raise ConfigError(f"the torch backend of the {role} needs a checkpoint")
    return TorchBackend(resolve_checkpoint(checkpoint), role, config.runtime.rate_hz, config.threads,
                        config.stop_probability, config.engine)


def make_e2e_backend(role: str, config: PolicyServiceConfig):
    """The end-to-end baseline's policy (the planner process runs it), or None if not configured."""
    if role != "planner" or not config.e2e_checkpoint:
        return None
    return _torch_backend(config.e2e_checkpoint, "e2e", config)


class PolicyService(Service):
    role: str = "policy"
    stop_needs_held_part: bool = False  # the stop token counts only with a part in the gripper (vla.runtime)

    def __init__(self, session, cell: CellConfig):
        super().__init__(session, cell)
        self.config = cell.section(self.name, PolicyServiceConfig)
        self.backend = make_backend(self.role, self.config)
        self.workspace = cell_workspace(cell)  # the bridge's: chunks are kept inside it
        self.runner = self._role_runner = self._runner(self.backend)
        e2e = make_e2e_backend(self.role, self.config)
        self._e2e_runner = self._runner(e2e) if e2e is not None else None
        self.mode: ModeAnnouncement | None = None
        self._truth: GroundTruth | None = None
        self._varied_episode = ""  # the episode whose operator variation the scripted backend runs
        self._obs: Observation | None = None
        self._answered_seq = -1
        self.chunks_sent = 0
        self._infer_ms: deque[float] = deque(maxlen=2000)  # the latest inferences, observation in to decision out
        self._episode_infer_ms: list[float] = []  # this episode's (the evaluation's per-episode latency)
        self._episode_id = ""
        self._episode_gave_up = ""  # why the backend gave up in this episode ("" if it did not)
        self.subscribe(self.keys.supervisor_mode, ModeAnnouncement, handler=self._on_mode)
        if self.backend.needs_truth:
            self.subscribe(self.keys.sim_truth, GroundTruth, handler=self._on_truth, capacity=4)

    @property
    def in_control(self) -> bool:
        return self.mode is not None and self.mode.controller == self.role

    def _on_mode(self, _key: str, mode: ModeAnnouncement) -> None:
        if self.mode is not None and mode.epoch <= self.mode.epoch:
            return
        self.mode = mode
        if mode.episode_id != self._episode_id:
            self._episode_id, self._episode_infer_ms, self._episode_gave_up = mode.episode_id, [], ""
        if self.in_control:
            self._vary_operator(mode)
            e2e = mode.mode is Mode.E2E and self._e2e_runner is not None
            self.runner = self._e2e_runner if e2e else self._role_runner
            self.runner.start(mode.task or "", mode.instruction, self._obs.t if self._obs else 0.0)
        self._follow_observations(self.in_control)

    def _follow_observations(self, wanted: bool) -> None:
        """Subscribe to images only while in control, so the bridge renders only when someone needs them."""
        if wanted and not self.subscribed(self.keys.robot_obs):
            self.subscribe(self.keys.robot_obs, Observation, handler=self._on_obs, capacity=2)
        elif not wanted and self.subscribed(self.keys.robot_obs):
            self.unsubscribe(self.keys.robot_obs)
            self._obs = None

    def shutdown(self) -> None:
        close = getattr(self.backend, "close", None)  # a teleop device's thread and terminal, for one
        if close is not None:
            close()

    def _on_obs(self, _key: str, obs: Observation) -> None:
        self._obs = obs

    def _vary_operator(self, mode: ModeAnnouncement) -> None:
        """A new episode with an operator variation: the scripted backend is made anew with it (its
        random draws seeded by the variation), so an episode's demonstration depends on its options only."""
        if mode.operator is None or self.config.backend != "scripted" or mode.episode_id == self._varied_episode:
            return
        self._varied_episode = mode.episode_id
        self.backend = make_backend(self.role, self.config, mode.operator)
        if self._truth is not None:
            self.backend.observe_truth(self._truth)
        self.runner = self._role_runner = self._runner(self.backend)

    def _runner(self, backend) -> ChunkRunner:
        # a privileged operator knows whether it holds the part: its stop on empty fingers is a give-up
        held = self.stop_needs_held_part and not backend.needs_truth
        return ChunkRunner(backend, self.config.runtime, self.workspace, held)

    def _on_truth(self, _key: str, truth: GroundTruth) -> None:
        self._truth = truth
        self.backend.observe_truth(truth)

    def tick(self, now: float) -> None:
        obs = self._obs
        if not self.in_control or obs is None or obs.seq == self._answered_seq or not self.runner.due(obs):
            return
        self._answered_seq = obs.seq
        start = time.perf_counter()
        decision = self.runner.act(obs)
        self._infer_ms.append((time.perf_counter() - start) * 1000.0)
        self._episode_infer_ms.append(self._infer_ms[-1])
        policy = self.runner.backend.name
        epoch = self.mode.epoch
        if decision.steps is not None:
            self.publish(self.keys.cmd_servo, ServoChunk(
                source=self.role, epoch=epoch, obs_seq=obs.seq, dt=self.runner.step_dt, policy=policy,
                steps=decision.steps.tolist()))
            self.chunks_sent += 1
        if decision.stop:
            # a backend that stops because it judges the task hopeless says why (the scripted operator)
            self._episode_gave_up = getattr(self.runner.backend, "gave_up", "") or self._episode_gave_up
            self.publish(self.keys.policy_stop(self.role), StopTokenEvent(
                source=self.role, epoch=epoch, obs_seq=obs.seq, gripper_value=decision.stop_value, t=obs.t,
                policy=policy))

    def status_extra(self) -> dict[str, Any]:
        return {"role": self.role, "backend": self.config.backend, "in_control": self.in_control,
                "checkpoint": self.config.checkpoint, "e2e_checkpoint": self.config.e2e_checkpoint,
                "chunks_sent": self.chunks_sent, "clamped_steps": self.runner.clamped_steps,
                "workspace_clipped_steps": self.runner.workspace_clipped_steps,
                "withheld_stops": self.runner.withheld_stops,
                "stopped": self.runner.stopped,
                "mode": self.mode.mode.value if self.mode else None, "inference_ms": percentiles(self._infer_ms),
                "episode": self._episode_id, "episode_inference_ms": percentiles(self._episode_infer_ms),
                "episode_gave_up": self._episode_gave_up}
