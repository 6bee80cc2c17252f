"""Expert takeover (HG-DAgger): the shipped learned planner approaches first, the operator takes over,
and only the operator's part is recorded."""

import numpy as np

from services.robot_bridge.sim import placements
from vla.backends.scripted_motion import error
from vla.data.recorder import EpisodeRecorder, EpisodeSpec, RecordConfig


def test_the_operator_takes_over_from_the_learned_planner_and_only_its_part_is_recorded():
    config = RecordConfig(image_width=64, image_height=64, stop_after="approach", takeover_checkpoint="planner_10hz",
                          takeover_after_s=(1.0, 1.0))
    recorder = EpisodeRecorder(config)
    try:
        episode = recorder.record(EpisodeSpec("ram", placements.sample("train", 5), "train", 5, False))
        final_error_m, _ = error(recorder.cell.tcp_pose(), np.asarray(recorder.cell.pregrasp_pose()))
    finally:
        recorder.close()
    takeover = episode.meta["takeover"]
    # the learned planner, 1 s in, is still on its way (it needs 3-5 s): the operator took over at its
    # first inference after 1 s (one per 4-step chunk at 10 Hz)
    assert takeover["because"] == "time" and 1.0 <= takeover["t_s"] <= 1.0 + 0.4 + 0.01
    assert takeover["error_mm"] > 10.0
    # the episode's clock starts at the reset (>= 0): no frame from before the takeover
    assert episode.frames["t"][0] >= takeover["t_s"] - 1e-6
    assert episode.meta["ended_because"] == "stopped after approach"
    assert final_error_m < 0.002 and len(episode) == episode.meta["frames"] > 10
