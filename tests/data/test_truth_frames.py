"""The per-frame ground truth of a recording: the part's position at each frame's time, from the
samples of that episode's clock only (pure: no cell)."""

import numpy as np

from schemas import codec
from schemas.examples import HOME_POSE, all_examples
from schemas.messages import EpisodeReport, GroundTruth, Mode, ModeAnnouncement
from vla.data.recorder import BusMessage, _episode_truths, _truth_frames


def _message(key: str, message) -> BusMessage:
    return BusMessage(key, codec.encode(message), message)


def _truth(t: float, x: float) -> BusMessage:
    pose = [x, *HOME_POSE[1:]]
    return _message("sim/truth", GroundTruth(t=t, seq=1, task="ram", flags={}, component_pose=pose,
                                             pregrasp_pose=HOME_POSE, pregrasp_tolerance_m=0.005,
                                             grasp_pose=HOME_POSE))


def _announce(epoch: int, episode_id: str) -> BusMessage:
    return _message("supervisor/mode", ModeAnnouncement(mode=Mode.PLANNER, epoch=epoch, controller="planner",
                                                        episode_id=episode_id, t=0.0))


def test_the_parts_position_is_interpolated_between_samples_of_its_own_episode_only():
    report = next(m for m in all_examples() if isinstance(m, EpisodeReport)).model_copy(update={"episode_id": "ep-2"})
    messages = [
        _truth(0.5, 3.0),  # the episode before, on its clock: not this one's
        _announce(7, "ep-2"), _truth(0.0, 0.1), _truth(0.1, 0.2), _truth(0.3, 0.4),
        _message("supervisor/report", report),
        _truth(0.05, 2.0),  # after the report: the next episode's restarted clock
    ]
    announcements = {7: messages[1].message}
    part = _truth_frames(_episode_truths(messages, announcements), np.array([0.0, 0.05, 0.2, 0.5]))
    part = part["component_position"]
    np.testing.assert_allclose(part[:, 0], [0.1, 0.15, 0.3, 0.4])  # held at the last sample past the end
    np.testing.assert_allclose(part[:, 1:], np.tile(HOME_POSE[1:3], (4, 1)))
    assert _truth_frames(_episode_truths(messages[1:2], announcements), np.array([0.0])) == {}  # a real cell
