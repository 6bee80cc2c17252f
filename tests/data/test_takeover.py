"""Expert takeover (HG-DAgger): the shipped learned planner approaches first, the operator takes over,
and only the operator's part is recorded."""

from selfvla.record import RecordConfig, record
from tests.tiny import tiny_cell
from vla.data.episode import PHASES, list_episodes, read_episode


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
