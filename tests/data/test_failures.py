"""Induced failures in the recordings: a knock-out in the transport, its correction, and what of it
the corrector dataset keeps."""

import numpy as np
import pytest

from selfvla.record import RecordConfig, fails, failure_kind_of, record
from tests.tiny import tiny_cell
from vla.data.build import dataset_episodes
from vla.data.episode import PHASES, SEGMENTS, list_episodes, read_episode


def test_mixed_failures_take_pickup_and_transport_in_turn():
    assert [failure_kind_of("mixed", i, 1.0) for i in range(4)] == ["pickup", "transport"] * 2
    # with half the episodes failing (the odd ones), the failing ones still alternate
    failing = [i for i in range(8) if fails(i, 0.5)]
    assert [failure_kind_of("mixed", i, 0.5) for i in failing] == ["pickup", "transport"] * 2
    assert failure_kind_of("transport", 3, 1.0) == "transport"


@pytest.fixture(scope="module")
def knocked_out(tmp_path_factory):
    out = tmp_path_factory.mktemp("knocked_out")
    config = RecordConfig(stop_after="correction", failure_kind="transport", limits={"max_linear_accel": 2.0})
    record("ram", 1, out, placements="random", failure_share=1.0, seed=3, config=config, cell_config=tiny_cell(),
           progress=False)
    ((_, path),) = list_episodes(out)
    episode = read_episode(path)
    return episode, episode.privileged["truth_flags"]


def test_the_part_knocked_out_in_the_transport_is_regrasped_from_the_board(knocked_out):
    episode, truth = knocked_out
    f = episode.frames
    meta = episode.meta
    assert meta["failure_kind"] == "transport" and meta["corrections"] == 1
    assert meta["ended_because"].startswith("stopped after correction")
    # the skill extracted and began placing (the drop monitor's transport), then the correction took over
    placing = np.flatnonzero((f["phase"] == PHASES.index("skill")) & (f["segment"] == SEGMENTS.index("place")))
    correcting = np.flatnonzero(f["phase"] == PHASES.index("correction"))
    assert len(placing) > 0 and len(correcting) > 30 and placing[-1] < correcting[0]
    # at the corrector's stop the fingers hold the module again, out of its slot
    assert episode.privileged["correction_held"] == [True] and truth["component_held"]
    assert f["gripper_width"][-1] > 0.002


def test_the_corrector_dataset_keeps_the_extraction_and_the_regrasp(knocked_out):
    episode, _ = knocked_out
    parts = dataset_episodes("corrector", episode)
    assert [p.meta["segment_source"] for p in parts] == ["correction", "pick_and_lift"]
