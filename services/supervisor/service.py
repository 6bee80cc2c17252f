"""The supervisor's Zenoh edge: control requests in, mode + epoch out, the SELF-VLA state machine in
the middle (:mod:`services.supervisor.state_machine`), episode reports on ``supervisor/status``.

Blocking requests to other services (skill selection, skill invocation, a simulation reset) run in
this service's own loop, never in a Zenoh callback.
"""

from __future__ import annotations

import os
import time
from pathlib import Path
from typing import Any

from schemas import codec
from schemas.errors import DecodeError
from schemas.keys import SERVICES
from schemas.messages import (
    CarryFailure,
    CommandRejected,
    ControlReply,
    ControlRequest,
    EpisodeReport,
    GroundTruth,
    Message,
    Mode,
    ModeAnnouncement,
    OperatorVariation,
    Perturbation,
    RobotState,
    SimReset,
    SkillInvoke,
    SkillInvokeReply,
    SkillSelection,
    SkillSelectRequest,
    SkillStatus,
    StopCommand,
    StopTokenEvent,
)
from services.common.carry_failure import draw_carry_failure
from services.common.config import CellConfig, Frozen
from services.common.service import Service
from services.supervisor import persist
from services.supervisor.report import RefusalCount, TruthLog, build_report
from services.supervisor.state_machine import (
    ACTIVE,
    CAN_RUN,
    Announce,
    FinishEpisode,
    InvokeSkill,
    LoopConfig,
    StopArm,
    SupervisorStateMachine,
    Transition,
)

# A truth sample judges the robot's TCP only as long as it shows the same moment (the part may move).
TRUTH_MAX_AGE_S = 0.25


class SupervisorConfig(Frozen):
    # Period of the mode re-announcement, so late joiners learn the authority (s).
    mode_period_s: float = 0.5
    # Timeout of requests to other services (skill selection and invocation, sim reset) (s).
    request_timeout_s: float = 3.0
    # Episode time limit on the bridge clock (s).
    episode_time_limit_s: float = LoopConfig.episode_time_limit_s
    # The planner's and the corrector's phases fail after this long without their stop token (s).
    planner_time_limit_s: float = LoopConfig.planner_time_limit_s
    corrector_time_limit_s: float = LoopConfig.corrector_time_limit_s
    # A policy in control whose motion commands the bridge refuses without a break for this long fails
    # the episode (s; e.g. a learned policy asking again and again for motion past a joint limit).
    policy_refused_limit_s: float = LoopConfig.policy_refused_limit_s
    # Corrections allowed per episode.
    max_corrector_attempts: int = LoopConfig.max_corrector_attempts
    # Backend names written into reports (what the planner and corrector services run).
    planner_backend: str = "scripted"
    corrector_backend: str = "scripted"
    # Placement split of simulated episodes started by `run` (the held-out test split by default).
    sim_split: str = "test"
    # Where the supervisor keeps its epoch, episode counter, active episode and last report, so a
    # restart continues the cell; reports are appended to episodes.jsonl beside it. "": none, unless the
    # supervisor runs as a process of a cell started by `selfvla up` (then supervisor-state.json in the
    # run directory, $SELFVLA_RUN_DIR). In-process cells (eval, record, tests) keep nothing.
    state_file: str = ""
    # After a restart, how long to wait for the bridge clock before finishing the interrupted episode (s).
    restart_wait_s: float = 2.0


def with_run_dir_state(cell: CellConfig) -> CellConfig:
    """The supervisor process's cell: its state file in the run directory unless the config names one."""
    run_dir = os.environ.get("SELFVLA_RUN_DIR")
    if cell.section("supervisor", SupervisorConfig).state_file or not run_dir:
        return cell
    state_file = str(Path(run_dir) / "supervisor-state.json")
    return cell.with_overrides({"services": {"supervisor": {"state_file": state_file}}})


class _Chooser:
    """Skill selection, asked of the skill engine over the bus (services never import each other)."""

    def __init__(self, service: SupervisorService):
        self.service = service

    def select(self, instruction: str) -> SkillSelection:
        reply = self.service.request(self.service.keys.skills_select, SkillSelectRequest(instruction=instruction),
                                     SkillSelection)
        if reply is None:
            return SkillSelection(skill=None, task=None, refused=True, reason="skill engine did not answer")
        return reply


class SupervisorService(Service):
    name = "supervisor"

    def __init__(self, session, cell: CellConfig):
        super().__init__(session, cell)
        self.config = cell.section(self.name, SupervisorConfig)
        self.machine = SupervisorStateMachine(_Chooser(self), LoopConfig(
            episode_time_limit_s=self.config.episode_time_limit_s,
            planner_time_limit_s=self.config.planner_time_limit_s,
            corrector_time_limit_s=self.config.corrector_time_limit_s,
            policy_refused_limit_s=self.config.policy_refused_limit_s,
            max_corrector_attempts=self.config.max_corrector_attempts))
        self.truth_log = TruthLog()
        self.carry_failure: CarryFailure | None = None  # the running episode's drawn failure (simulation)
        self.refusals = RefusalCount()
        self.truth: GroundTruth | None = None
        self.state: RobotState | None = None
        self.last_report: EpisodeReport | None = None
        self._instruction = ""
        self._operator: OperatorVariation | None = None
        self._task: str | None = None
        self._last_announce = -1e9
        self.stale_after_reset = 0  # robot states and truths of the old clock dropped after simulation resets
        self._wall = 0.0  # monotonic time of the current loop turn
        self.state_path = Path(self.config.state_file) if self.config.state_file else None
        self._saved: tuple[int, str] | None = None  # (epoch, last report id) in the state file
        self._interrupted_since: float | None = None  # restarted with an active episode: since when
        record = persist.load(self.state_path) if self.state_path is not None else None
        if record is not None:
            self.machine.restore(record.epoch, record.episodes, record.mode, record.episode)
            self.last_report = record.last_report
            self._saved = (record.epoch, record.last_report.episode_id if record.last_report else "")
            if record.mode in ACTIVE:
                self._interrupted_since = time.monotonic()
            if record.episode is not None:
                self._task, self._instruction = record.episode.task, record.episode.instruction
        self.watch_liveliness(self.keys.alive(), self._on_liveliness)
        self.serve(self.keys.supervisor_ctl, ControlRequest, self._on_ctl)
        self.subscribe(self.keys.planner_stop, StopTokenEvent, handler=self._on_planner_stop)
        self.subscribe(self.keys.corrector_stop, StopTokenEvent, handler=self._on_corrector_stop)
        self.subscribe(self.keys.skills_status, SkillStatus, handler=self._on_skill_status)
        self.subscribe(self.keys.robot_state, RobotState, handler=self._on_state, capacity=4)
        self.subscribe(self.keys.sim_truth, GroundTruth, handler=self._on_truth, capacity=8)
        self.subscribe(self.keys.event_rejected, CommandRejected, handler=self._on_rejected, capacity=64)

    @property
    def now(self) -> float:
        """The bridge clock, as last seen."""
        return self.state.t if self.state is not None else 0.0

    # --- requests to other services ------------------------------------------------------------

    def request(self, key: str, message: Message, reply_type):
        for reply in self.session.get(key, payload=codec.encode(message), timeout=self.config.request_timeout_s):
            if reply.ok is None:
                self.counters.last_error = f"{key}: {reply.err.payload.to_string()}"
                return None
            try:
                return codec.decode(reply.ok.payload.to_bytes(), reply_type)
            except DecodeError as exc:
                self.reject(key, exc.kind, exc.reason)
                return None
        self.counters.last_error = f"{key}: no answer"
        return None

    # --- control -------------------------------------------------------------------------------

    def _on_ctl(self, request: ControlRequest) -> ControlReply:
        self.drain_liveliness()  # judge a run against the freshest liveliness
        m, t = self.machine, self.now
        if request.command == "run":
            return self._run(request)
        if request.command == "status":
            return self._reply(True, f"mode {m.mode.value}")
        transition = {"abort": lambda: m.abort(t), "estop": lambda: m.estop(t), "reset": lambda: m.reset(t)}[
            request.command]()
        self._perform(transition)
        return self._reply(transition.ok, transition.message)

    def _run(self, request: ControlRequest) -> ControlReply:
        if request.task is None:
            return self._reply(False, "run needs a task (cpu or ram)")
        if self.machine.mode not in CAN_RUN:  # checked before the simulation reset disturbs anything
            hint = ": reset first" if self.machine.mode is Mode.ESTOP else ""
            return self._reply(False, f"cannot run in mode {self.machine.mode.value}{hint}")
        if self.state is not None and self.state.fault:
            return self._reply(False, f"the robot reports a fault: {self.state.fault} (clear it on the teach pendant, "
                               "then selfvla-ctl reset)")
        self.carry_failure = None
        if self.cell.profile == "sim" and not self._reset_simulation(request):
            return self._reply(False, f"simulation reset failed: {self.counters.last_error}")
        options = request.options
        instruction = options.instruction or self.machine.config.instruction_for(request.task)
        self.truth_log, self._instruction, self._task = TruthLog(), instruction, request.task
        self.refusals = RefusalCount()
        self._operator = options.operator
        transition = self.machine.run(self.now, request.task, request.mode, request.seed, instruction,
                                      options.stop_after)
        self._perform(transition)
        return self._reply(transition.ok, transition.message)

    def _reset_simulation(self, request: ControlRequest) -> bool:
        options = request.options
        split = options.split or self.config.sim_split
        reply = self.request(self.keys.sim_reset, SimReset(task=request.task, split=split, seed=request.seed or 0),
                             ControlReply)
        if reply is None or not reply.ok:
            self.counters.last_error = reply.message if reply is not None else self.counters.last_error
            return False
        # Both belong to the old clock (the reset restarted it), and so do the states and truths still
        # waiting in the inboxes: they arrived while this waited for the reply, which the bridge sends after
        # them on the same link. Taken, one would date the new episode's start by the old clock (a planner
        # time limit long past at once) and log the old episode's placed part into the new one.
        self.truth = self.state = None
        self.stale_after_reset += self.discard(self.keys.robot_state) + self.discard(self.keys.sim_truth)
        if options.knock_out == "placement":
            self.publish(self.keys.sim_perturb, Perturbation(kind="knock_out", at=options.knock_out))
        elif options.knock_out:
            self.carry_failure = draw_carry_failure(request.seed or 0, options.knock_out)
            self.publish(self.keys.sim_perturb, Perturbation(kind="carry_failure", failure=self.carry_failure))
        if options.grasp_failure:
            # "every": each regrasp fails too, an episode the corrector cannot recover
            at = "every" if options.grasp_failure == "every" else "now"
            self.publish(self.keys.sim_perturb, Perturbation(kind="grasp_failure", at=at))
        return True

    def _reply(self, ok: bool, message: str) -> ControlReply:
        episode = self.machine.episode
        return ControlReply(ok=ok, message=message[:2000], mode=self.machine.mode, epoch=self.machine.epoch,
                            episode_id=episode.episode_id if episode else "", report=self.last_report)

    # --- events --------------------------------------------------------------------------------

    def _on_planner_stop(self, _key: str, event: StopTokenEvent) -> None:
        planner_phase = self.machine.mode is Mode.PLANNER
        transition = self.machine.planner_stop(self.now, event.epoch)
        if transition.ok and planner_phase and self.truth is not None and self.state is not None:
            self.truth_log.planner_stopped(self.state.tcp_pose, self.truth.pregrasp_pose,
                                           self.truth.pregrasp_tolerance_m, self.truth.pregrasp_tolerance_rad)
        self._perform(transition)

    def _on_corrector_stop(self, _key: str, event: StopTokenEvent) -> None:
        self._perform(self.machine.corrector_stop(self.now, event.epoch))

    def _on_skill_status(self, _key: str, status: SkillStatus) -> None:
        if self.machine.episode is None or status.episode_id != self.machine.episode.episode_id:
            return
        if status.state == "done":
            self._perform(self.machine.skill_done(self.now, status.run))
        elif status.state == "failed":
            self._perform(self.machine.skill_failed(self.now, status.run, status.failure, status.waypoint_index,
                                                    status.reason))

    def _on_state(self, _key: str, state: RobotState) -> None:
        self.state = state
        if state.fault:
            self._perform(self.machine.robot_fault(self.now, state.fault))
        truth = self.truth
        # Only the end-to-end approach is judged on where the TCP passed (SELF-VLA's where the planner
        # stopped); the pre-grasp pose moves with the component: against a truth sample of this moment.
        if truth is not None and self.machine.mode is Mode.E2E and abs(state.t - truth.t) <= TRUTH_MAX_AGE_S:
            self.truth_log.observe_tcp(state.tcp_pose, truth.pregrasp_pose, truth.pregrasp_tolerance_m,
                                       truth.pregrasp_tolerance_rad)

    def _on_truth(self, _key: str, truth: GroundTruth) -> None:
        self.truth = truth
        if self.machine.mode in ACTIVE:
            tcp = self.state.tcp_pose if self.state is not None else None
            self.truth_log.observe(truth.flags, tcp, truth.pregrasp_pose, truth.pregrasp_tolerance_m,
                                   truth.pregrasp_tolerance_rad, t=truth.t, component_pose=truth.component_pose)

    def _on_rejected(self, _key: str, event: CommandRejected) -> None:
        if self.machine.mode in ACTIVE:
            self.refusals.add(event)
            self._perform(self.machine.command_refused(event.t, event.source, event.kind))

    # --- actions -------------------------------------------------------------------------------

    def _perform(self, transition: Transition) -> None:
        for action in transition.actions:
            if isinstance(action, Announce):
                self._announce()
            elif isinstance(action, StopArm):
                self.publish(self.keys.cmd_stop, StopCommand(source=self.name, epoch=self.machine.epoch,
                                                             controlled=action.controlled, reason=action.reason[:200]))
            elif isinstance(action, InvokeSkill):
                self._invoke(action)
            elif isinstance(action, FinishEpisode):
                self._finish()

    def _invoke(self, action: InvokeSkill) -> None:
        reply = self.request(self.keys.skills_invoke, SkillInvoke(
            skill=action.skill, run=action.run, episode_id=action.episode_id, epoch=action.epoch), SkillInvokeReply)
        if reply is None or not reply.accepted:
            why = reply.reason if reply is not None else "skill engine did not answer"
            self._perform(self.machine.skill_failed(self.now, action.run, None, reason=f"invoke refused: {why}"))

    def _finish(self) -> None:
        report = build_report(self.machine.episode, self.truth_log, self.config.planner_backend,
                              self.config.corrector_backend, now=self.now, refused_by_reason=self.refusals.by_reason(),
                              carry_failure=self.carry_failure)
        self.last_report = report
        if self.state_path is not None:
            with open(self.state_path.with_name("episodes.jsonl"), "a") as journal:
                journal.write(report.model_dump_json() + "\n")
                journal.flush()
                os.fsync(journal.fileno())
        self._save()
        self.publish(self.keys.supervisor_status, report)

    def _save(self) -> None:
        """Write the state file if the epoch or the last report changed (before either goes out)."""
        m = self.machine
        saved = (m.epoch, self.last_report.episode_id if self.last_report else "")
        if self.state_path is None or saved == self._saved:
            return
        persist.save(self.state_path, persist.SupervisorRecord(
            epoch=m.epoch, episodes=m.episodes_started, mode=m.mode, episode=m.episode, last_report=self.last_report))
        self._saved = saved

    def _announce(self) -> None:
        m = self.machine
        self._save()  # an epoch is on disk before anyone can see it: a restart announces above it
        self._last_announce = self._wall
        self.publish(self.keys.supervisor_mode, ModeAnnouncement(
            mode=m.mode, epoch=m.epoch, controller=m.controller,
            episode_id=m.episode.episode_id if m.episode else "", task=self._task,
            instruction=self._instruction, t=self.now, operator=self._operator if m.episode else None))

    # --- loop ----------------------------------------------------------------------------------

    def _on_liveliness(self, service: str, alive: bool) -> None:
        if alive:
            self.machine.service_alive(service)
        else:
            self._perform(self.machine.service_missing(self.now, service))

    def tick(self, now: float) -> None:
        self._wall = now
        if self._interrupted_since is not None and (self.state is not None
                                                    or now - self._interrupted_since > self.config.restart_wait_s):
            self._interrupted_since = None  # the bridge clock is known (or will not be): end it on it
            self._perform(self.machine.interrupted(self.now))
        self._perform(self.machine.tick(self.now))
        if now - self._last_announce >= self.config.mode_period_s:
            self._announce()

    def shutdown(self) -> None:
        """Stopped (SIGTERM, `selfvla down`) during an episode: stop the arm and report it as aborted
        rather than leave it to the next start to find it interrupted."""
        if self.machine.mode in ACTIVE:
            self._perform(self.machine.abort(self.now, "supervisor stopped during the episode"))

    def status_extra(self) -> dict[str, Any]:
        m = self.machine
        return {"mode": m.mode.value, "epoch": m.epoch, "controller": m.controller,
                "episode": m.episode.episode_id if m.episode else None,
                "missing_services": sorted(set(SERVICES) - m.alive - {self.name}),
                "last_report": self.last_report.episode_id if self.last_report else None,
                "stale_after_reset": self.stale_after_reset}

