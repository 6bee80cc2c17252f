"""Episodes written from what is on the bus: the recorder observes the live cell, it never drives it.

:class:`BusRecorder` subscribes, on any Zenoh session (an in-process cell's, or a client's of a
running sim or real cell), to the observations the policies receive, the mode announcements, the
commands, stop tokens, skill status, drop events and episode reports, and keeps them in arrival
order. :func:`assemble_episode` (pure, no Zenoh) turns one episode's messages into an
:class:`~vla.data.episode.Episode`:

- a frame per observation on ``robot/obs`` whose state carries one of the episode's active epochs, or
  that a policy answered under one, with its JPEG bytes as published;
- the phase of a frame is the supervisor's mode of that epoch (planner -> approach, corrector ->
  correction, skill -> skill, or resume once a correction came before it in the episode);
- the segment is the skill engine's running segment (``skills/status``);
- the action labels are increments of the commanded pose the bridge reports in each state.

Ground truth (``sim/truth``, simulation only) gives curation labels only, kept apart in
``Episode.privileged``: whether each correction ended holding the part, whether the part was placed;
and per-frame targets of auxiliary training losses, kept apart in ``Episode.truth``: where the part was.
"""

from __future__ import annotations

import threading
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np
import zenoh

from geometry import pose as P
from schemas import codec
from schemas.errors import DecodeError
from schemas.keys import Keys
from schemas.messages import (
    EpisodeReport,
    GroundTruth,
    Message,
    Mode,
    ModeAnnouncement,
    Observation,
    ServoChunk,
    SkillStatus,
    StopTokenEvent,
)

from .episode import PHASES, SEGMENTS, Episode
from .errors import DataError

# What the recorder listens to, besides the observations: (Keys property, schema).
OBSERVED_KEYS: tuple[str, ...] = (
    "supervisor_mode", "cmd_servo", "cmd_path", "cmd_gripper", "cmd_stop", "cmd_drop_monitor", "planner_stop",
    "corrector_stop", "skills_status", "event_drop", "event_rejected", "supervisor_status", "sim_truth")
_ACTIVE = (Mode.PLANNER, Mode.SKILL, Mode.CORRECTOR)


@dataclass(frozen=True)
class BusMessage:
    key: str  # relative to the cell root, e.g. "robot/obs"
    payload: bytes  # as it was on the wire
    message: Message


class BusRecorder:
    """Keeps every observed message of the cell, decoded and raw, until :meth:`take`."""

    def __init__(self, session: zenoh.Session, keys: Keys):
        self.keys = keys
        self._root = keys.root
        self._lock = threading.Lock()
        self._messages: list[BusMessage] = []
        self.undecodable = 0
        self._subscribers = [session.declare_subscriber(keys.robot_obs, self._on_sample)]
        self._subscribers += [session.declare_subscriber(getattr(keys, name), self._on_sample)
                              for name in OBSERVED_KEYS]

    def _on_sample(self, sample: zenoh.Sample) -> None:
        payload = sample.payload.to_bytes()
        try:
            message = codec.decode(payload)
        except DecodeError:
            self.undecodable += 1  # counted; a stray payload never becomes a frame
            return
        with self._lock:
            self._messages.append(BusMessage(str(sample.key_expr)[len(self._root):], payload, message))

    def snapshot(self) -> list[BusMessage]:
        with self._lock:
            return list(self._messages)

    def take(self) -> list[BusMessage]:
        """Everything observed so far; the recorder starts afresh."""
        with self._lock:
            taken, self._messages = self._messages, []
        return taken

    def close(self) -> None:
        for s in self._subscribers:
            s.undeclare()


# --- assembly (pure) -------------------------------------------------------------------------------


def episode_report(messages: Iterable[BusMessage], episode_id: str) -> EpisodeReport | None:
    for m in messages:
        if isinstance(m.message, EpisodeReport) and m.message.episode_id == episode_id:
            return m.message
    return None


def assemble_episode(messages: list[BusMessage], episode_id: str, meta: dict | None = None) -> Episode:
    """The episode ``episode_id`` from the messages a :class:`BusRecorder` kept (arrival order)."""
    announcements = _announcements(messages, episode_id)
    if not announcements:
        raise DataError(f"no mode announcement of episode {episode_id} was observed")
    report = episode_report(messages, episode_id)
    if report is None:
        raise DataError(f"no report of episode {episode_id} was observed")
    phase_of = _phases(announcements)
    framed = _frames(messages, phase_of)
    if not framed:
        raise DataError(f"episode {episode_id} has no observation in its active modes")
    observations = [obs for obs, _ in framed]
    statuses = [m.message for m in messages
                if isinstance(m.message, SkillStatus) and m.message.episode_id == episode_id]
    frames = _frame_arrays(framed, phase_of, statuses, announcements)
    cameras = [img.camera for img in observations[0].images]
    images = {c: [next(i.jpeg for i in obs.images if i.camera == c) for obs in observations] for c in cameras}
    first = announcements[min(announcements)]
    phases = frames["phase"]
    out_meta = {
        "episode_id": episode_id, "task": report.task, "instruction": first.instruction,
        "fps": _rate(frames["t"]), "frames": int(len(phases)),
        "image_size": [observations[0].images[0].height, observations[0].images[0].width], "cameras": cameras,
        "corrections": report.corrector_attempts,
        "phase_counts": {name: int(np.sum(phases == i)) for i, name in enumerate(PHASES)},
        "ended_because": report.ended_because, "duration_s": round(report.duration_s, 4),
        "report": report.model_dump(mode="json"), **(meta or {}),
    }
    bus = [(m.key, m.payload) for m in messages if not isinstance(m.message, (Observation, GroundTruth))
           and _belongs(m.message, episode_id, announcements)]
    t_end = report.timeline[-1].t_start if report.timeline else float("inf")
    truths = _episode_truths(messages, announcements)
    return Episode(frames, images, out_meta, _privileged(messages, announcements, truths, t_end), bus,
                   _truth_frames(truths, frames["t"]))


def _announcements(messages: list[BusMessage], episode_id: str) -> dict[int, ModeAnnouncement]:
    """The episode's announcements by epoch (re-announcements of an epoch are one)."""
    found: dict[int, ModeAnnouncement] = {}
    for m in messages:
        a = m.message
        if isinstance(a, ModeAnnouncement) and a.episode_id == episode_id and a.epoch not in found:
            found[a.epoch] = a
    return found


def _phases(announcements: dict[int, ModeAnnouncement]) -> dict[int, str]:
    """Epoch -> phase label, for the epochs of active modes."""
    phase_of, corrected = {}, False
    for epoch in sorted(announcements):
        mode = announcements[epoch].mode
        if mode is Mode.CORRECTOR:
            corrected = True
        if mode in _ACTIVE:
            phase_of[epoch] = {Mode.PLANNER: "approach", Mode.CORRECTOR: "correction"}.get(
                mode, "resume" if corrected else "skill")
    return phase_of


def _frames(messages: list[BusMessage], phase_of: dict[int, str]) -> list[tuple[Observation, int]]:
    """(observation, epoch of its phase), by sequence number, from the first observation of the
    episode's active epochs to the last. An observation a policy answered belongs to that policy's
    epoch: its first is often taken just before the bridge applied the announcement that gave the
    policy control (under the mode before, or the idle one), and so are the few after it until the
    bridge applied it. Epochs only grow along the frames."""
    answered = {m.message.obs_seq: m.message.epoch for m in messages
                if isinstance(m.message, (ServoChunk, StopTokenEvent)) and m.message.epoch in phase_of}
    observations: dict[int, Observation] = {}
    for m in messages:
        if isinstance(m.message, Observation):
            observations.setdefault(m.message.seq, m.message)
    own = {seq: answered.get(seq, obs.state.epoch if obs.state.epoch in phase_of else None)
           for seq, obs in observations.items()}
    inside = [seq for seq, epoch in own.items() if epoch is not None]
    if not inside:
        return []
    framed, newest = [], 0
    for seq in sorted(s for s in observations if min(inside) <= s <= max(inside)):
        newest = max(newest, own[seq] or 0)
        framed.append((observations[seq], newest))
    return framed


def _frame_arrays(framed: list[tuple[Observation, int]], phase_of: dict[int, str], statuses: list[SkillStatus],
                  announcements: dict[int, ModeAnnouncement]) -> dict[str, np.ndarray]:
    states = [o.state for o, _ in framed]
    epochs = [e for _, e in framed]
    cmd = np.array([s.commanded_tcp_pose if s.commanded_tcp_pose is not None else s.tcp_pose for s in states])
    gripper_command = np.array([s.gripper_command for s in states])
    segments = [_segment_at(s.t, statuses) if announcements[e].mode is Mode.SKILL else "none"
                for s, e in zip(states, epochs, strict=True)]
    return {
        "t": np.array([s.t for s in states]), "joints": np.array([s.joints for s in states]),
        "tcp": np.array([s.tcp_pose for s in states]), "gripper_width": np.array([s.gripper_width for s in states]),
        "gripper_command": gripper_command, "cmd_pose": cmd, "action": actions_from(cmd, gripper_command),
        "phase": np.array([PHASES.index(phase_of[e]) for e in epochs], dtype=np.int8),
        "segment": np.array([SEGMENTS.index(g) for g in segments], dtype=np.int8),
        "obs_seq": np.array([o.seq for o, _ in framed], dtype=np.int64),
        "epoch": np.array(epochs, dtype=np.int64),
    }


def _segment_at(t: float, statuses: list[SkillStatus]) -> str:
    """The skill engine's running segment at robot time ``t``: its last status at or before ``t``."""
    latest = None
    for status in statuses:
        if status.t <= t + 1e-9:
            latest = status
    if latest is None or latest.state in ("done", "failed"):
        return "none"
    return latest.segment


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


def _rate(t: np.ndarray) -> float:
    """The frame rate of the observation stream, in whole Hz (the bridge's obs_hz: 30 Hz on the 2 ms
    physics grid comes as 32 and 34 ms periods)."""
    if len(t) < 2 or t[-1] <= t[0]:
        raise DataError("an episode needs two observations at different times to know its frame rate")
    return float(round((len(t) - 1) / float(t[-1] - t[0])))


def _belongs(message: Message, episode_id: str, announcements: dict[int, ModeAnnouncement]) -> bool:
    if isinstance(message, (ModeAnnouncement, SkillStatus, EpisodeReport)):
        return message.episode_id == episode_id
    epoch = getattr(message, "epoch", None)
    return epoch is None or epoch in announcements


def _episode_truths(messages: list[BusMessage], announcements: dict[int, ModeAnnouncement]) -> list[GroundTruth]:
    # Samples from before the episode's first announcement, or after its report, belong to the clock of
    # another episode (a reset restarts it): only what arrived between the two counts.
    first = next(i for i, m in enumerate(messages) if isinstance(m.message, ModeAnnouncement)
                 and m.message.epoch in announcements)
    episode_id = announcements[min(announcements)].episode_id
    last = next((i for i, m in enumerate(messages) if i > first and isinstance(m.message, EpisodeReport)
                 and m.message.episode_id == episode_id), len(messages))
    return [m.message for m in messages[first:last] if isinstance(m.message, GroundTruth)]


def _truth_frames(truths: list[GroundTruth], t: np.ndarray) -> dict[str, np.ndarray]:
    """The part's position at each frame's time, interpolated between the episode's ground-truth samples
    (10 Hz: a part sliding after a push moves centimetres between two), held at the ends."""
    truths = sorted(truths, key=lambda g: g.t)
    if not truths:
        return {}
    ts = np.array([g.t for g in truths])
    xyz = np.array([g.component_pose[:3] for g in truths])
    return {"component_position": np.column_stack([np.interp(t, ts, xyz[:, i]) for i in range(3)])}


def _privileged(messages: list[BusMessage], announcements: dict[int, ModeAnnouncement],
                episode_truths: list[GroundTruth], t_end: float) -> dict:
    """Curation labels from the simulation's ground truth (absent on a real cell): at each corrector
    stop token of the episode, whether the part was held; at the end, the truth flags."""
    truths = [g for g in episode_truths if g.t <= t_end + 1e-9]
    if not truths:
        return {}
    held = []
    for m in messages:
        stop = m.message
        if isinstance(stop, StopTokenEvent) and stop.source == "corrector" and stop.epoch in announcements:
            before = [g for g in truths if g.t <= stop.t + 1e-9]
            held.append(bool(before[-1].flags.get("component_held")) if before else False)
    final = truths[-1].flags
    return {"correction_held": held, "success": bool(final.get("component_placed", False)),
            "truth_flags": {k: bool(v) for k, v in final.items()}}
