"""The SELF-VLA loop as a pure state machine (docs/architecture.md, "The state machine"; the paper's Algorithm 1).

Modes: idle, planner, skill, corrector, done, failed, estop, and e2e (the end-to-end baseline: one
policy, the planner process's e2e backend, for the whole task, ended by its stop token or the episode's
time limit; never by ground truth, which only judges it afterwards). Every mode change increments the epoch
and names the one controller that may command motion. Each event method returns a
:class:`Transition`: whether the event was accepted, why, and the :data:`Action` values the edge
performs in order (announce, invoke a skill, stop the arm, record the timeline, finish the episode).

The skill engine is told to abandon a run by the mode announcement itself (any mode but skill).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal, Protocol

from schemas.messages import (
    CONTROLLER_OF_MODE,
    CORRECTABLE_FAILURES,
    INSTRUCTIONS,
    Mode,
    SkillFailure,
    Task,
    TimelineEntry,
)

RunMode = Literal["selfvla", "e2e"]
SkillRun = Literal["full", "resume"]
StopAfter = Literal["approach", "correction"]
ACTIVE = frozenset({Mode.PLANNER, Mode.SKILL, Mode.CORRECTOR, Mode.E2E})
CAN_RUN = frozenset({Mode.IDLE, Mode.DONE, Mode.FAILED})


@dataclass(frozen=True)
class LoopConfig:
    """Limits and wiring of an episode."""

    episode_time_limit_s: float = 240.0  # an episode still active after this long fails (bridge clock)
    # A policy holding control this long without its stop token fails the episode (bridge clock, s):
    # a planner hovering a few mm off never stops, and should not use up the whole episode.
    planner_time_limit_s: float = 60.0
    corrector_time_limit_s: float = 90.0
    # A policy in control whose motion commands the bridge refuses without a break (each refusal within
    # ``refused_gap_s`` of the one before) for this long fails the episode (bridge clock, s): a learned
    # policy at a joint limit asks again and again for the same refused motion, the arm holding still.
    policy_refused_limit_s: float = 5.0
    refused_gap_s: float = 1.0
    max_corrector_attempts: int = 2  # corrections per episode; the next correctable failure fails it
    # Services that must be alive to start, and to keep running, an episode of each kind.
    selfvla_services: tuple[str, ...] = ("robot_bridge", "planner", "skills", "corrector")
    e2e_services: tuple[str, ...] = ("robot_bridge", "planner")

    def instruction_for(self, task: str) -> str:
        """The instruction of a run request that carries none."""
        return INSTRUCTIONS.get(task, "")


class SkillChoice(Protocol):
    """What skill selection returns (``services.skills.selection.Selection`` fits)."""

    skill: str | None
    task: str | None
    refused: bool
    reason: str


class SkillChooser(Protocol):
    def select(self, instruction: str) -> SkillChoice: ...


# --- actions ---------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Announce:
    mode: Mode
    epoch: int
    controller: str | None
    episode_id: str


@dataclass(frozen=True)
class InvokeSkill:
    skill: str
    run: SkillRun
    episode_id: str
    epoch: int


@dataclass(frozen=True)
class StopArm:
    controlled: bool  # False: immediate (estop)
    reason: str


@dataclass(frozen=True)
class RecordTimeline:
    entry: TimelineEntry  # the mode just entered


@dataclass(frozen=True)
class FinishEpisode:
    episode_id: str
    mode: Mode  # done, failed or estop
    reason: str


Action = Announce | InvokeSkill | StopArm | RecordTimeline | FinishEpisode


@dataclass(frozen=True)
class Transition:
    ok: bool
    message: str
    actions: tuple[Action, ...] = ()


@dataclass
class Episode:
    """The record of one episode, filled as it runs (read by ``report.py``)."""

    episode_id: str
    task: Task
    mode: RunMode
    seed: int | None
    instruction: str
    skill: str | None
    t_start: float
    t_end: float | None = None
    timeline: list[TimelineEntry] = field(default_factory=list)
    corrector_attempts: int = 0
    planner_stop_t: float | None = None  # when the planner's stop token invoked the skill
    ended_because: str = ""
    last_failure: str = ""  # e.g. "skill failed: grasp_failed at waypoint 9"
    stop_after: StopAfter | None = None  # end the episode at this phase's stop token (recording)


# --- the machine -----------------------------------------------------------------------------------


class SupervisorStateMachine:
    """Mode, epoch and episode of the cell. Times are the bridge clock (s)."""

    def __init__(self, chooser: SkillChooser, config: LoopConfig = LoopConfig()):
        self.config, self.chooser = config, chooser
        self.mode, self.epoch = Mode.IDLE, 0
        self.episode: Episode | None = None
        self.alive: set[str] = set()
        self._episodes = 0
        self._skill_run: SkillRun | None = None
        self._refused: tuple[float, float] | None = None  # (first, last) time of the controller's refusals

    @property
    def controller(self) -> str | None:
        return CONTROLLER_OF_MODE.get(self.mode)

    # --- operator ----------------------------------------------------------------------------------

    def run(self, t: float, task: str, mode: RunMode = "selfvla", seed: int | None = None,
            instruction: str | None = None, stop_after: StopAfter | None = None) -> Transition:
        """Start an episode: select the skill (SELF-VLA) and hand control to the planner. ``stop_after``
        ends it at the planner's (approach) or the corrector's (correction) stop token."""
        instruction = instruction or self.config.instruction_for(task)
        refusal = self._run_refusal(task, mode)
        choice = None if refusal or mode == "e2e" else self.chooser.select(instruction)
        refusal = refusal or _choice_refusal(choice, task)
        if refusal:
            return Transition(False, refusal)
        self._episodes += 1
        self.episode = Episode(f"ep{self._episodes:04d}", task, mode, seed, instruction,  # type: ignore[arg-type]
                               choice.skill if choice else None, t, stop_after=stop_after)
        first = Mode.E2E if mode == "e2e" else Mode.PLANNER
        return Transition(True, f"episode {self.episode.episode_id} started", tuple(self._enter(first, t)))

    def abort(self, t: float, reason: str = "operator abort") -> Transition:
        """Controlled stop of a running episode -> failed."""
        if self.mode is Mode.ESTOP:
            return Transition(False, "in estop: reset first")
        if self.mode not in ACTIVE:
            return Transition(False, f"nothing to abort in mode {self.mode.value}")
        return Transition(True, "aborted", tuple(self._fail(t, reason)))

    def estop(self, t: float) -> Transition:
        """Immediate stop; latched until :meth:`reset`."""
        actions: list[Action] = [StopArm(False, "estop")]
        if self.mode is not Mode.ESTOP:
            actions += self._finish(t, Mode.ESTOP, "estop") if self.mode in ACTIVE else self._enter(Mode.ESTOP, t)
        return Transition(True, "estop: motion refused until reset", tuple(actions))

    def reset(self, t: float) -> Transition:
        """Back to idle from estop, done or failed."""
        if self.mode in ACTIVE:
            return Transition(False, f"episode running in mode {self.mode.value}: abort first")
        if self.mode is Mode.IDLE:
            return Transition(True, "idle")
        return Transition(True, "reset: idle", tuple(self._enter(Mode.IDLE, t)))

    # --- controllers -------------------------------------------------------------------------------

    def planner_stop(self, t: float, epoch: int) -> Transition:
        """The planner's stop token: invoke the selected skill, full run. In an end-to-end episode (the
        planner process runs the baseline) the policy's stop token is its own end: done, judged as found."""
        if self.mode is Mode.E2E and epoch == self.epoch:
            return Transition(True, "done", tuple(self._finish(t, Mode.DONE, "e2e: stop token")))
        stale = self._stale(Mode.PLANNER, epoch)
        if stale:
            return Transition(False, stale)
        assert self.episode is not None  # a planner phase runs in an episode
        self.episode.planner_stop_t = t
        if self.episode.stop_after == "approach":
            return Transition(True, "done", tuple(self._finish(t, Mode.DONE, "stopped after approach")))
        return Transition(True, "planner stop: skill", tuple(self._invoke(t, "full")))

    def corrector_stop(self, t: float, epoch: int) -> Transition:
        """The corrector's stop token (regrasped): resume the skill from its placement waypoints."""
        stale = self._stale(Mode.CORRECTOR, epoch)
        if stale:
            return Transition(False, stale)
        assert self.episode is not None  # a corrector phase runs in an episode
        if self.episode.stop_after == "correction":
            return Transition(True, "done", tuple(self._finish(t, Mode.DONE, "stopped after correction")))
        return Transition(True, "corrector stop: skill resume", tuple(self._invoke(t, "resume")))

    def skill_done(self, t: float, run: SkillRun) -> Transition:
        """The skill finished its path (placement included) -> done."""
        if self.mode is not Mode.SKILL or run != self._skill_run:
            return Transition(False, f"skill done ({run}) ignored in mode {self.mode.value}")
        return Transition(True, "done", tuple(self._finish(t, Mode.DONE, "skill done: placement path finished")))

    def skill_failed(self, t: float, run: SkillRun, failure: SkillFailure | None, waypoint_index: int = -1,
                     reason: str = "") -> Transition:
        """A failed skill: a correctable failure (CORRECTABLE_FAILURES) -> corrector, within the attempt
        limit; any other failure, or one without a kind (``failure`` None: e.g. an invoke refused) -> failed."""
        if self.mode is not Mode.SKILL or run != self._skill_run:
            return Transition(False, f"skill failure ({run}) ignored in mode {self.mode.value}")
        failure = None if failure is None else SkillFailure(failure)
        label = failure.value if failure is not None else ""
        what = (reason if reason.startswith(label) else f"{label}: {reason}" if reason else label) or "unknown"
        assert self.episode is not None  # a skill runs in an episode
        self.episode.last_failure = f"skill failed: {what} at waypoint {waypoint_index}"
        if failure not in CORRECTABLE_FAILURES:
            return Transition(True, "failed", tuple(self._fail(t, self.episode.last_failure)))
        if self.episode.corrector_attempts >= self.config.max_corrector_attempts:
            why = f"{self.episode.last_failure}; corrector attempts exhausted ({self.episode.corrector_attempts})"
            return Transition(True, "failed", tuple(self._fail(t, why)))
        self.episode.corrector_attempts += 1
        return Transition(True, "corrector", tuple(self._enter(Mode.CORRECTOR, t, self.episode.last_failure)))

    # --- watchdogs ---------------------------------------------------------------------------------

    def tick(self, t: float) -> Transition:
        """Time passes: an active episode over its time limit, or a policy over its phase's, fails."""
        if self.mode not in ACTIVE:
            return Transition(True, "")
        assert self.episode is not None  # an active mode runs an episode
        if t - self.episode.t_start > self.config.episode_time_limit_s:
            why = f"time limit: {t - self.episode.t_start:.1f} s > {self.config.episode_time_limit_s:.1f} s"
            return Transition(True, "failed", tuple(self._fail(t, why)))
        limit = {Mode.PLANNER: self.config.planner_time_limit_s,
                 Mode.CORRECTOR: self.config.corrector_time_limit_s}.get(self.mode)
        phase_start = self.episode.timeline[-1].t_start if self.episode.timeline else self.episode.t_start
        if limit is not None and t - phase_start > limit:
            why = f"{self.mode.value} time limit: no stop token in {t - phase_start:.1f} s > {limit:.1f} s"
            return Transition(True, "failed", tuple(self._fail(t, why)))
        return Transition(True, "")

    def command_refused(self, t: float, source: str, kind: str) -> Transition:
        """The bridge refused a motion command of ``source`` (bridge time ``t``): a policy in control
        refused for ``policy_refused_limit_s`` without a break fails the episode."""
        if self.mode not in (Mode.PLANNER, Mode.CORRECTOR, Mode.E2E) or source != self.controller:
            return Transition(True, "")
        first = t if self._refused is None or not 0.0 <= t - self._refused[1] <= self.config.refused_gap_s \
            else self._refused[0]
        self._refused = (first, t)
        stuck = t - first
        if stuck < self.config.policy_refused_limit_s:
            return Transition(True, "")
        why = f"{self.mode.value} stuck: its motion commands refused for {stuck:.1f} s ({kind or 'unknown'})"
        return Transition(True, "failed", tuple(self._fail(t, why)))

    def robot_fault(self, t: float, fault: str) -> Transition:
        """The robot reports it cannot move (a protective or emergency stop, a lost link): an active
        episode fails with that reason. Nothing to do between episodes (a run is refused by the bridge)."""
        if self.mode not in ACTIVE:
            return Transition(True, "")
        return Transition(True, "failed", tuple(self._fail(t, f"robot fault: {fault}")))

    def service_alive(self, service: str) -> None:
        self.alive.add(service)

    def service_missing(self, t: float, service: str) -> Transition:
        """A liveliness token disappeared: fatal if the running episode needs that service."""
        self.alive.discard(service)
        if self.mode not in ACTIVE or self.episode is None or service not in self._needed(self.episode.mode):
            return Transition(True, "")
        # The controller gone, nobody commands the arm any more: the quick stop the bridge makes when it
        # sees the same loss itself (whichever of the two reaches the arm first, the stop is the same).
        controlled = service != self.controller
        return Transition(True, "failed", tuple(self._fail(t, f"service missing: {service}", controlled)))

    # --- restarts ----------------------------------------------------------------------------------

    @property
    def episodes_started(self) -> int:
        return self._episodes

    def restore(self, epoch: int, episodes: int, mode: Mode, episode: Episode | None) -> None:
        """Continue where a previous run of the supervisor stopped (its saved record): the same epoch
        (the next announcement is above it), episode count, mode (an estop stays latched) and episode."""
        self.epoch, self._episodes, self.mode, self.episode = epoch, episodes, mode, episode
        if mode is Mode.SKILL and episode is not None:
            self._skill_run = "resume" if episode.corrector_attempts else "full"

    def interrupted(self, t: float) -> Transition:
        """After a restart: an episode the previous run left active fails, and says so."""
        if self.mode not in ACTIVE:
            return Transition(True, "")
        reason = f"supervisor restarted: the episode was interrupted in mode {self.mode.value}"
        return Transition(True, "failed", tuple(self._fail(t, reason)))

    # --- internals ---------------------------------------------------------------------------------

    def _run_refusal(self, task: str, mode: RunMode) -> str:
        if self.mode not in CAN_RUN:
            return f"cannot run in mode {self.mode.value}" + (": reset first" if self.mode is Mode.ESTOP else "")
        if task not in ("cpu", "ram"):
            return f"unknown task {task!r}"
        missing = sorted(set(self._needed(mode)) - self.alive)
        return f"services not alive: {', '.join(missing)}" if missing else ""

    def _needed(self, mode: RunMode) -> tuple[str, ...]:
        return self.config.e2e_services if mode == "e2e" else self.config.selfvla_services

    def _stale(self, mode: Mode, epoch: int) -> str:
        if self.mode is not mode:
            return f"{mode.value} stop token ignored in mode {self.mode.value}"
        if epoch != self.epoch:
            return f"{mode.value} stop token of epoch {epoch} ignored (current epoch {self.epoch})"
        return ""

    def _invoke(self, t: float, run: SkillRun) -> list[Action]:
        assert self.episode is not None and self.episode.skill is not None  # a SELF-VLA episode selected one
        self._skill_run = run
        actions = self._enter(Mode.SKILL, t, run)
        return actions + [InvokeSkill(self.episode.skill, run, self.episode.episode_id, self.epoch)]

    def _fail(self, t: float, reason: str, controlled: bool = True) -> list[Action]:
        return [StopArm(controlled, reason)] + self._finish(t, Mode.FAILED, reason)

    def _finish(self, t: float, mode: Mode, reason: str) -> list[Action]:
        assert self.episode is not None  # only an episode finishes
        actions = self._enter(mode, t, reason)
        self.episode.t_end, self.episode.ended_because = t, reason
        return actions + [FinishEpisode(self.episode.episode_id, mode, reason)]

    def _enter(self, mode: Mode, t: float, note: str = "") -> list[Action]:
        self.mode, self.epoch = mode, self.epoch + 1
        self._refused = None
        episode_id = self.episode.episode_id if self.episode else ""
        actions: list[Action] = [Announce(mode, self.epoch, self.controller, episode_id)]
        if self.episode is not None and self.episode.t_end is None:
            entry = self._record(mode, t, note)
            actions.append(RecordTimeline(entry))
        return actions

    def _record(self, mode: Mode, t: float, note: str) -> TimelineEntry:
        assert self.episode is not None  # called while one runs
        timeline = self.episode.timeline
        if timeline:
            timeline[-1] = timeline[-1].model_copy(update={"t_end": t})
        terminal = mode not in ACTIVE
        entry = TimelineEntry(mode=mode, t_start=t, t_end=t if terminal else None, note=note[:300])
        timeline.append(entry)
        return entry


def _choice_refusal(choice: SkillChoice | None, task: str) -> str:
    if choice is None:
        return ""
    if choice.refused:
        return f"skill selection refused: {choice.reason}"
    if choice.task != task:
        return f"instruction selects skill {choice.skill!r} for task {choice.task}, not {task}"
    return ""
