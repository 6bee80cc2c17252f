"""Expert takeover (HG-DAgger): the shipped learned planner approaches first (or the learned corrector
corrects first), the operator takes over, and only the operator's part is recorded."""

import numpy as np
import pytest

from schemas import codec
from selfvla.record import RecordConfig, record
from tests.tiny import tiny_cell
from vla.data.build import dataset_episodes
from vla.data.episode import PHASES, list_episodes, read_episode
from vla.data.errors import DataError


def test_the_operator_takes_over_from_the_learned_planner_and_only_its_part_is_recorded(tmp_path):
    config = RecordConfig(stop_after="approach", takeover_checkpoint="planner_10hz", takeover_after_s=(1.0, 1.0))
    record("ram", 1, tmp_path, placements="random", failure_share=0.0, seed=5, config=config, cell_config=tiny_cell(),
           progress=False)
    ((_, path),) = list_episodes(tmp_path)
    episode = read_episode(path, bus=True)
    takeover = episode.meta["takeover"]
    # the learned planner, 1 s in, is still on its way (it needs 3-5 s): the operator took over at its
    # first inference from 1 s on; the learned one's last answer was to an observation before 1 s (when the
    # inferences fall in robot time depends on the chunks' ends and the 30 Hz stream, not on a fixed period)
    assert takeover["because"] == "time" and takeover["last_learned_t_s"] < 1.0 <= takeover["t_s"]
    assert episode.meta["ended_because"].startswith("stopped after approach")
    # no frame from before the takeover: the first is the state taken over, the learned chunks are on the bus
    first_t = episode.frames["t"][0]
    assert set(episode.frames["phase"]) == {PHASES.index("approach")} and len(episode) == episode.meta["frames"] > 10
    report = episode.meta["report"]
    assert report["stop_error"]["distance_mm"] < 2.0  # the operator stops at the pre-grasp pose
    assert first_t > 1.0


def test_the_operator_takes_over_from_the_learned_corrector_and_only_its_part_of_the_correction_is_kept(tmp_path):
    config = RecordConfig(stop_after="correction", failure_kind="transport", takeover_checkpoint="corrector_10hz",
                          takeover_after_s=(1.0, 1.0), limits={"max_linear_accel": 2.0})
    record("ram", 1, tmp_path, placements="random", failure_share=1.0, seed=3, config=config,
           cell_config=tiny_cell(), progress=False)
    ((_, path),) = list_episodes(tmp_path)
    episode = read_episode(path, bus=True)
    f, meta = episode.frames, episode.meta
    ((correction,),) = [meta["takeover"]["corrections"]]
    assert meta["takeover"]["role"] == "corrector" and correction["because"] in ("time", "stop")
    assert meta["ended_because"].startswith("stopped after correction")
    # the learned corrector drove first: its chunks are on the bus, its frames are not in the episode
    chunks = [codec.decode(v) for k, v in episode.bus if k == "robot/cmd/servo"]
    learned = [c for c in chunks if c.source == "corrector" and c.policy != "scripted"]
    operator = [c for c in chunks if c.source == "corrector" and c.policy == "scripted"]
    assert learned and operator and max(c.obs_seq for c in learned) < min(c.obs_seq for c in operator)
    correcting = f["phase"] == PHASES.index("correction")
    assert correcting.any() and f["obs_seq"][correcting].min() == min(c.obs_seq for c in operator)
    assert not np.isin(f["obs_seq"], [c.obs_seq for c in learned]).any()
    # the approach and the skill before the drop are the operator's whole
    assert (f["phase"] == PHASES.index("approach")).any() and (f["phase"] == PHASES.index("skill")).any()
    assert len(episode) == meta["frames"]
    # the correction the operator finished is a corrector example; a takeover is never an end-to-end one
    assert "correction" in [p.meta["segment_source"] for p in dataset_episodes("corrector", episode)]
    assert dataset_episodes("e2e", episode) == []


def test_a_corrector_takeover_without_failures_is_refused(tmp_path):
    config = RecordConfig(takeover_checkpoint="corrector_10hz")
    with pytest.raises(DataError, match="failure-share"):
        record("ram", 1, tmp_path, placements="random", failure_share=0.0, seed=3, config=config,
               cell_config=tiny_cell(), progress=False)
