"""Episode reports: the paper's three stage outcomes (Table I notes) from the mode timeline and
ground truth (simulation ``sim.truth`` flags and poses, passed in as plain values), judged the same way
for SELF-VLA and the end-to-end baseline:

- approaching: the robot reached a valid pre-grasp configuration and began the contact-rich process.
  SELF-VLA: the planner emitted its stop token with the TCP inside the pre-grasp region. End-to-end
  (no planner stop): the TCP was inside the region, and afterwards the gripper closed on the component
  or the CPU's lever moved.
- disassembly: the component was out of its seat and held at the same time (for the CPU also the lever
  unlocked and the bracket opened at some point).
- final_success: when the episode ended (by its own end condition: the skill's placement path, the
  end-to-end policy's stop token; or by a limit), the component lay released in the tray, at rest.

A successful episode's time runs from its start to the release of the part. A failed one gets one
failure category (``schemas.messages.FAILURE_CATEGORIES``), from what happened.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from geometry import pose as P
from schemas.messages import (
    CORRECTABLE_FAILURES,
    CarryFailure,
    CommandRejected,
    EpisodeReport,
    FailureCategory,
    Mode,
    SkillFailure,
    StopError,
)

from .state_machine import Episode

CPU_STEPS = ("lever_unlocked", "bracket_open")  # truth flags the CPU's unlocking must have shown


@dataclass(frozen=True)
class ReportConfig:
    """How the pre-grasp region is judged beside the truth's horizontal position tolerance."""

    height_tolerance_m: float = 0.005  # allowed |dz| between the TCP and the pre-grasp pose
    # Allowed orientation error between the TCP and the pre-grasp pose, where the truth gives no
    # tolerance of its own (it does: the task's measured yaw tolerance).
    angle_tolerance_deg: float = 5.0


def in_pregrasp_region(tcp_pose: Sequence[float], pregrasp_pose: Sequence[float], tolerance_m: float,
                       tolerance_rad: float | None = None, config: ReportConfig = ReportConfig()) -> bool:
    """Horizontal distance within ``tolerance_m``, orientation within ``tolerance_rad`` (else the
    config's angle), height within the config's."""
    tcp, target = np.asarray(tcp_pose, dtype=float), np.asarray(pregrasp_pose, dtype=float)
    horizontal = float(np.linalg.norm(tcp[:2] - target[:2]))
    angle = np.rad2deg(P.rotation_angle(P.orientation_error(target, tcp)))
    limit = config.angle_tolerance_deg if tolerance_rad is None else np.rad2deg(tolerance_rad)
    return bool(horizontal <= tolerance_m and abs(tcp[2] - target[2]) <= config.height_tolerance_m
                and angle <= limit + 1e-9)


class TruthLog:
    """What ground truth showed during one episode. Feed :meth:`observe` with every truth sample and
    :meth:`planner_stopped` once, when the planner's stop token is accepted."""

    def __init__(self, config: ReportConfig = ReportConfig()):
        self.config = config
        self.seen: set[str] = set()  # flags true in at least one observation
        self.last_flags: dict[str, bool] = {}
        self.extracted_and_held = False  # out of seat and held in the same observation
        self.region_reached = False  # TCP inside the pre-grasp region in some observation
        self.began_after_region = False  # and later the gripper on the component, or the lever moved
        self.stop_in_region: bool | None = None  # None: the planner never stopped
        self.stop_error: StopError | None = None  # where the planner stopped against the pre-grasp pose
        self.release_t: float | None = None  # the last time a held component was let go
        self.first_pose: list[float] | None = None  # the component's pose in the first sample

    def observe(self, flags: Mapping[str, bool], tcp_pose: Sequence[float] | None = None,
                pregrasp_pose: Sequence[float] | None = None, tolerance_m: float | None = None,
                tolerance_rad: float | None = None, t: float | None = None,
                component_pose: Sequence[float] | None = None) -> None:
        """One truth sample at time ``t``: flags, and (optionally) the TCP pose (6,) against the pre-grasp
        pose (6,), and the component's pose."""
        if self.first_pose is None and component_pose is not None:
            self.first_pose = [float(v) for v in component_pose]
        if self.last_flags.get("component_held") and not flags.get("component_held") and t is not None:
            self.release_t = t
        self.last_flags = dict(flags)
        self.seen |= {name for name, value in flags.items() if value}
        if flags.get("component_out_of_seat") and flags.get("component_held"):
            self.extracted_and_held = True
        if self.region_reached and (flags.get("component_grasped") or flags.get("lever_moved")):
            self.began_after_region = True
        if tcp_pose is not None and pregrasp_pose is not None and tolerance_m is not None:
            self.observe_tcp(tcp_pose, pregrasp_pose, tolerance_m, tolerance_rad)

    def observe_tcp(self, tcp_pose: Sequence[float], pregrasp_pose: Sequence[float], tolerance_m: float,
                    tolerance_rad: float | None = None) -> None:
        """One measured TCP pose (6,) against the latest pre-grasp pose. Fed from the robot's 100 Hz state
        as well as from the truth samples: a policy that does not pause (the end-to-end one) passes the
        region's 10 mm of height in about 0.15 s, which 10 Hz truth samples can miss."""
        self.region_reached |= self.in_region(tcp_pose, pregrasp_pose, tolerance_m, tolerance_rad)

    @property
    def placed_at_rest(self) -> bool:
        return bool(self.last_flags.get("component_placed") and self.last_flags.get("component_at_rest"))

    def planner_stopped(self, tcp_pose: Sequence[float], pregrasp_pose: Sequence[float], tolerance_m: float,
                        tolerance_rad: float | None = None) -> None:
        """Judge the approach where the planner emitted its (first) stop token."""
        if self.stop_in_region is None:
            self.stop_in_region = self.in_region(tcp_pose, pregrasp_pose, tolerance_m, tolerance_rad)
            tcp, target = np.asarray(tcp_pose, dtype=float), np.asarray(pregrasp_pose, dtype=float)
            angle = float(np.rad2deg(P.rotation_angle(P.orientation_error(target, tcp))))
            self.stop_error = StopError(
                distance_mm=round(float(np.linalg.norm(tcp[:3] - target[:3])) * 1000.0, 3),
                horizontal_mm=round(float(np.linalg.norm(tcp[:2] - target[:2])) * 1000.0, 3),
                height_mm=round(float(tcp[2] - target[2]) * 1000.0, 3), angle_deg=round(angle, 3),
                tolerance_mm=round(tolerance_m * 1000.0, 3),
                tolerance_deg=None if tolerance_rad is None else round(float(np.rad2deg(tolerance_rad)), 3))

    def in_region(self, tcp_pose: Sequence[float], pregrasp_pose: Sequence[float], tolerance_m: float,
                  tolerance_rad: float | None = None) -> bool:
        return in_pregrasp_region(tcp_pose, pregrasp_pose, tolerance_m, tolerance_rad, self.config)

    def disassembled(self, task: str) -> bool:
        steps_done = task != "cpu" or all(step in self.seen for step in CPU_STEPS)
        return self.extracted_and_held and steps_done


class RefusalCount:
    """The bridge's refusals of motion commands during one episode, from its ``CommandRejected`` events.
    The events' sequence numbers count the ones a full subscriber queue dropped too."""

    def __init__(self) -> None:
        self.first_seq: int | None = None
        self.last_seq = -1
        self.received: dict[str, int] = {}

    def add(self, event: CommandRejected) -> None:
        if self.first_seq is None:
            self.first_seq = event.seq
        self.last_seq = max(self.last_seq, event.seq)
        kind = event.kind or "unknown"
        self.received[kind] = self.received.get(kind, 0) + 1

    def by_reason(self) -> dict[str, int]:
        """Refusals by kind (the bridge's: workspace, limits, ...); the ones not received as ``unseen``."""
        if self.first_seq is None:
            return {}
        unseen = (self.last_seq - self.first_seq + 1) - sum(self.received.values())
        return {**self.received, **({"unseen": unseen} if unseen > 0 else {})}


def build_report(episode: Episode, truth: TruthLog, planner: str, corrector: str,
                 now: float | None = None, refused_by_reason: Mapping[str, int] | None = None,
                 carry_failure: CarryFailure | None = None) -> EpisodeReport:
    """The episode's report; ``now`` (bridge clock) gives the duration of an unfinished episode;
    ``refused_by_reason``: the bridge's refusals of motion commands during the episode."""
    end = episode.t_end if episode.t_end is not None else (now if now is not None else episode.t_start)
    approached = truth.began_after_region if episode.mode == "e2e" else bool(truth.stop_in_region)
    success = truth.placed_at_rest
    refused = dict(refused_by_reason or {})
    released = truth.release_t if success and truth.release_t is not None else None
    return EpisodeReport(
        episode_id=episode.episode_id, task=episode.task, mode=episode.mode, planner=planner,
        corrector=corrector if episode.mode == "selfvla" else "", seed=episode.seed,
        approaching=approached, disassembly=truth.disassembled(episode.task), final_success=success,
        duration_s=max(0.0, end - episode.t_start), ended_because=ended_because(episode)[:300],
        timeline=list(episode.timeline), corrector_attempts=episode.corrector_attempts,
        stop_error=truth.stop_error,
        category=None if success else failure_category(episode, truth, sum(refused.values())),
        time_to_release_s=None if released is None else max(0.0, released - episode.t_start),
        refused_commands=sum(refused.values()), refused_by_reason=refused, placement_pose=truth.first_pose,
        carry_failure=carry_failure)


# A failed episode that ran out of time with at least this many commands refused failed on them.
REFUSALS_THAT_FAIL = 10


def failure_category(episode: Episode, truth: TruthLog, refused: int = 0) -> FailureCategory:
    """Why an episode without final success failed, from its record (first match wins)."""
    reason, failure = episode.ended_because, _failure_kind(episode.last_failure)
    if reason == "estop" or reason.startswith(("operator abort", "robot fault", "supervisor stopped")):
        return "estop_abort"
    if reason.startswith(("service missing", "supervisor restarted")):
        return "service_lost"
    if episode.mode == "selfvla" and truth.stop_in_region is False:
        return "stopped_outside_region"
    timed_out = "time limit" in reason
    if timed_out and refused >= REFUSALS_THAT_FAIL:
        return "refused_commands"
    if reason.startswith("corrector time limit"):
        return "corrector_gave_up"
    if reason.startswith("planner time limit") or (timed_out and episode.mode == "e2e"):
        return "no_stop"
    if failure in CORRECTABLE_FAILURES and (timed_out or "corrector attempts exhausted" in reason
                                            or episode.corrector_attempts > 0):
        return "dropped_not_recovered" if failure is SkillFailure.DROPPED else "grasp_check_failed"
    if timed_out:
        return "time_limit"
    if reason.startswith("skill failed"):
        return "skill_failed"
    if episode.mode == "selfvla" and episode.timeline and episode.timeline[-1].mode is Mode.DONE:
        return "skill_failed" if episode.stop_after is None else "not_placed"
    return "not_placed"


def _failure_kind(last_failure: str) -> SkillFailure | None:
    """The kind in a ``skill failed: <kind>...`` record."""
    for kind in SkillFailure:
        if last_failure.startswith(f"skill failed: {kind.value}"):
            return kind
    return None


def ended_because(episode: Episode) -> str:
    """Why the episode ended, with the last skill failure when the end came from something else."""
    reason = episode.ended_because or "running"
    if episode.last_failure and episode.last_failure not in reason:
        return f"{reason} (after {episode.last_failure})"
    return reason
