"""A recording is what the live services put on the bus: one RAM episode with a failed grasp and its
correction, recorded by the bus observer from an in-process cell."""

import itertools

import numpy as np
import pytest

from schemas import codec
from schemas.messages import Mode, ModeAnnouncement, Observation
from selfvla.local_cell import local_cell
from selfvla.record import RecordConfig, plan_episode, record_one, recording_cell
from services.corrector.service import CorrectorService
from services.planner.service import PlannerService
from services.robot_bridge.service import BridgeService
from services.skills.service import SkillsService
from services.supervisor.service import SupervisorService
from tests.tiny import tiny_cell
from vla.data.episode import PHASES
from vla.data.recorder import BusRecorder

PHASE_OF_MODE = {Mode.PLANNER: "approach", Mode.CORRECTOR: "correction"}


def _keeping_observations(cls):
    """The policy service, keeping every observation it received (by seq)."""

    class Kept(cls):
        def __init__(self, session, cell):
            super().__init__(session, cell)
            self.received: dict[int, Observation] = {}

        def _on_obs(self, key, obs):
            self.received[obs.seq] = obs
            super()._on_obs(key, obs)

    return Kept


@pytest.fixture(scope="module")
def recorded():
    config = RecordConfig(limits={"max_linear_accel": 2.0})
    cell = recording_cell(config, tiny_cell())
    classes = (BridgeService, SkillsService, SupervisorService, _keeping_observations(PlannerService),
               _keeping_observations(CorrectorService))
    with local_cell(cell, classes) as running:
        published: dict[int, bytes] = {}
        announced: dict[int, ModeAnnouncement] = {}

        def tap(sample):
            message = codec.decode(sample.payload.to_bytes())
            if isinstance(message, Observation):
                published[message.seq] = sample.payload.to_bytes()
            elif isinstance(message, ModeAnnouncement):
                announced.setdefault(message.epoch, message)

        taps = [running.session.declare_subscriber(k, tap) for k in (cell.keys.robot_obs, cell.keys.supervisor_mode)]
        recorder = BusRecorder(running.session, cell.keys)
        plan = plan_episode(config, 0, "random", 1.0, seed=5)  # the grasp fails at pick-up
        try:
            episode = record_one(running.session, cell, recorder, "ram", plan, config)
        finally:
            recorder.close()
            for t in taps:
                t.undeclare()
        planner, corrector = running.service("planner"), running.service("corrector")
        return episode, published, announced, planner.received, corrector.received


def test_every_frame_is_an_observation_as_published_and_each_one_a_policy_acted_on_is_stored(recorded):
    episode, published, _, planner_got, corrector_got = recorded
    phases = [PHASES[p] for p in episode.frames["phase"]]
    assert {"approach", "skill", "correction", "resume"} <= set(phases)
    frame_of = {int(seq): k for k, seq in enumerate(episode.frames["obs_seq"])}
    for seq, k in frame_of.items():
        wire = codec.decode(published[seq], Observation)
        for camera, images in episode.images.items():
            assert images[k] == next(i.jpeg for i in wire.images if i.camera == camera)  # byte for byte
        assert episode.frames["t"][k] == wire.t and list(episode.frames["tcp"][k]) == wire.state.tcp_pose
    # every observation a policy answered (a chunk or its stop token) is a frame, as the policy got it
    answered = [(codec.decode(v).source, codec.decode(v).obs_seq) for k, v in episode.bus
                if k in ("robot/cmd/servo", "planner/stop", "corrector/stop")]
    assert {source for source, _ in answered} == {"planner", "corrector"}
    for source, seq in answered:
        got = {"planner": planner_got, "corrector": corrector_got}[source][seq]
        k = frame_of[seq]
        assert phases[k] == {"planner": "approach", "corrector": "correction"}[source]
        assert [episode.images[c][k] for c in ("wrist", "side")] == [i.jpeg for i in got.images]


def test_the_phase_labels_are_the_supervisors_modes(recorded):
    episode, _, announced, _, _ = recorded
    report = episode.meta["report"]
    corrected = False
    for epoch, phase in zip(episode.frames["epoch"], episode.frames["phase"], strict=True):
        mode = announced[int(epoch)].mode
        corrected = corrected or mode is Mode.CORRECTOR
        assert PHASES[phase] == PHASE_OF_MODE.get(mode, "resume" if corrected else "skill")
    # the frames' phases run in the order of the supervisor's timeline, each mode once
    runs = [PHASES[p] for p, _ in itertools.groupby(episode.frames["phase"])]
    timeline = [e["mode"] for e in report["timeline"] if e["mode"] in ("planner", "skill", "corrector")]
    assert runs == ["approach", "skill", "correction", "resume"]
    assert timeline == ["planner", "skill", "corrector", "skill"]
    assert report["final_success"]


def test_commands_and_events_are_kept_and_ground_truth_only_as_privileged_labels(recorded):
    episode, *_ = recorded
    keys = {k for k, _ in episode.bus}
    assert {"robot/cmd/servo", "robot/cmd/path", "planner/stop", "corrector/stop", "skills/status",
            "supervisor/mode", "supervisor/status"} <= keys
    assert not any(k.startswith("sim/") or k == "robot/obs" for k in keys)
    assert episode.privileged["correction_held"] == [True] and episode.privileged["success"]
    assert "correction_held" not in episode.meta and "truth_flags" not in episode.meta
    assert not {"component_position", "component_pose"} & set(episode.frames)
    # the action labels replay the commanded poses
    assert np.all(np.isfinite(episode.frames["action"])) and episode.meta["fps"] == 30.0


def test_the_parts_position_at_each_frame_is_kept_apart_as_ground_truth(recorded):
    episode, *_ = recorded
    part = episode.truth["component_position"]
    phase = episode.frames["phase"]
    assert part.shape == (len(episode), 3) and np.all(np.isfinite(part))
    approach = part[phase == PHASES.index("approach")]
    # at rest in its slot while the planner approaches, then carried to the tray: it ends far from there
    assert np.ptp(approach, axis=0).max() < 1e-3
    assert np.linalg.norm(part[-1, :2] - approach[0, :2]) > 0.1
    # carried in the closed fingers after the correction: the TCP-to-part offset barely changes
    held = np.flatnonzero((phase == PHASES.index("resume")) & (episode.frames["gripper_command"] > 0.5))
    offset = part[held] - episode.frames["tcp"][held, :3]
    assert np.ptp(offset, axis=0).max() < 0.01 and np.ptp(episode.frames["tcp"][held, 0]) > 0.05
