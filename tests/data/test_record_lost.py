"""An episode the recorder cannot finish (here: started on the cell, then its last observation "never
comes") is aborted on the cell and left out, and the recording goes on with the next one; a rerun records
it. Episodes lost one after the other stop the recording: the cell is stuck."""

import pytest

import selfvla.record as recording
from selfvla.bus_client import CellUnreachable
from selfvla.ctl import start_episode, wait_for_report
from selfvla.record import MAX_LOST_IN_A_ROW, RecordConfig, record
from tests.tiny import tiny_cell
from vla.data.episode import list_episodes
from vla.data.errors import DataError

APPROACH = RecordConfig(limits={"max_linear_accel": 2.0}, stop_after="approach")


def test_a_lost_episode_is_aborted_left_out_and_recorded_by_the_rerun(tmp_path, monkeypatch):
    real = recording.record_one
    lost_id = []

    def last_observation_never_comes(session, cell, recorder, task, plan, config, simulated=True):
        if plan.index == 1:  # the lost one was ended by the recorder, not by its own stop token
            report = wait_for_report(session, cell, lost_id[0], 30.0)
            assert report.ended_because == "operator abort", report.ended_because
        if plan.index != 0:
            return real(session, cell, recorder, task, plan, config, simulated)
        reply = start_episode(session, cell, task, "selfvla", plan.placement_seed, plan.options, wait_ready_s=60.0)
        assert reply.ok, reply.message  # it runs on the cell: the recorder has to end it
        lost_id.append(reply.episode_id)
        raise CellUnreachable(f"the last observation of {reply.episode_id} did not come within 30 s")

    monkeypatch.setattr(recording, "record_one", last_observation_never_comes)
    summary = record("ram", 2, tmp_path, "random", 0.0, seed=5, config=APPROACH, cell_config=tiny_cell(),
                     progress=False)
    assert summary["recorded"] == 1 and list(summary["lost"]) == [0], summary
    assert "did not come" in summary["lost"][0]
    assert [i for i, _ in list_episodes(tmp_path)] == [1]

    monkeypatch.setattr(recording, "record_one", real)
    again = record("ram", 2, tmp_path, "random", 0.0, seed=5, config=APPROACH, cell_config=tiny_cell(),
                   progress=False)
    assert again["recorded"] == 1 and again["skipped"] == 1 and again["lost"] == {}
    assert [i for i, _ in list_episodes(tmp_path)] == [0, 1]


def test_episodes_lost_one_after_the_other_stop_the_recording(tmp_path, monkeypatch):
    lost = []

    def refused(session, cell, recorder, task, plan, config, simulated=True):
        lost.append(plan.index)
        raise DataError(f"the cell refused episode {plan.index}: busy")

    monkeypatch.setattr(recording, "record_one", refused)
    with pytest.raises(DataError, match=f"{MAX_LOST_IN_A_ROW} episodes lost in a row"):
        record("ram", 10, tmp_path, "random", 0.0, seed=5, config=APPROACH, cell_config=tiny_cell(), progress=False)
    assert lost == list(range(MAX_LOST_IN_A_ROW)) and list_episodes(tmp_path) == []
