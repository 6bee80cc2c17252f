"""Episode reports: the paper's three stage outcomes (Table I notes) from the mode timeline and
ground truth (simulation ``sim.truth`` flags and poses, passed in as plain values).

- approaching: SELF-VLA: the planner emitted the stop token with the TCP inside the valid pre-grasp
  region; e2e (no stop token): the TCP entered that region at some point.
- disassembly: the component was out of its seat and held at the same time (for the CPU also the lever
  unlocked and the bracket opened at some point).
- final_success: the last ground truth shows the component placed.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from geometry import pose as P
from schemas.messages import EpisodeReport, StopError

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
        self.stop_in_region: bool | None = None  # None: the planner never stopped
        self.stop_error: StopError | None = None  # where the planner stopped against the pre-grasp pose

    def observe(self, flags: Mapping[str, bool], tcp_pose: Sequence[float] | None = None,
                pregrasp_pose: Sequence[float] | None = None, tolerance_m: float | None = None,
                tolerance_rad: float | None = None) -> None:
        """One truth sample: flags, and (optionally) the TCP pose (6,) against the pre-grasp pose (6,)."""
        self.last_flags = dict(flags)
        self.seen |= {name for name, value in flags.items() if value}
        if flags.get("component_out_of_seat") and flags.get("component_held"):
            self.extracted_and_held = True
        if tcp_pose is not None and pregrasp_pose is not None and tolerance_m is not None:
            self.region_reached |= self.in_region(tcp_pose, pregrasp_pose, tolerance_m, tolerance_rad)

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
                angle_deg=round(angle, 3), tolerance_mm=round(tolerance_m * 1000.0, 3),
                tolerance_deg=None if tolerance_rad is None else round(float(np.rad2deg(tolerance_rad)), 3))

    def in_region(self, tcp_pose: Sequence[float], pregrasp_pose: Sequence[float], tolerance_m: float,
                  tolerance_rad: float | None = None) -> bool:
        return in_pregrasp_region(tcp_pose, pregrasp_pose, tolerance_m, tolerance_rad, self.config)

    def disassembled(self, task: str) -> bool:
        steps_done = task != "cpu" or all(step in self.seen for step in CPU_STEPS)
        return self.extracted_and_held and steps_done


def build_report(episode: Episode, truth: TruthLog, planner: str, corrector: str,
                 now: float | None = None) -> EpisodeReport:
    """The episode's report; ``now`` (bridge clock) gives the duration of an unfinished episode."""
    end = episode.t_end if episode.t_end is not None else (now if now is not None else episode.t_start)
    approached = truth.region_reached if episode.mode == "e2e" else bool(truth.stop_in_region)
    return EpisodeReport(
        episode_id=episode.episode_id, task=episode.task, mode=episode.mode, planner=planner,
        corrector=corrector if episode.mode == "selfvla" else "", seed=episode.seed,
        approaching=approached, disassembly=truth.disassembled(episode.task),
        final_success=bool(truth.last_flags.get("component_placed", False)),
        duration_s=max(0.0, end - episode.t_start), ended_because=ended_because(episode)[:300],
        timeline=list(episode.timeline), corrector_attempts=episode.corrector_attempts,
        stop_error=truth.stop_error)


def ended_because(episode: Episode) -> str:
    """Why the episode ended, with the last skill failure when the end came from something else."""
    reason = episode.ended_because or "running"
    if episode.last_failure and episode.last_failure not in reason:
        return f"{reason} (after {episode.last_failure})"
    return reason
