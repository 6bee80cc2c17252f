"""A recorder SIGKILLed in the middle of a recording leaves every finished episode whole and readable,
and no half-written one visible; the next run clears the leftovers and carries on. One of several
recording cells killed is replaced, and the recording completes."""

import multiprocessing
import os
import signal
import subprocess
import sys
import threading
import time

from selfvla.record import record
from tests.data.test_pipeline import TINY, TINY_CELL
from vla.data.episode import list_episodes, read_episode, remove_stale_temporaries


def test_a_killed_recording_keeps_its_finished_episodes_and_hides_the_rest(tmp_path):
    out = tmp_path / "raw"
    script = ("from selfvla.record import record\nfrom tests.data.test_pipeline import TINY, TINY_CELL\n"
              f"record('ram', 3, {str(out)!r}, config=TINY, cell_config=TINY_CELL, progress=False)\n")
    recorder = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + 300
        while not list_episodes(out) and recorder.poll() is None and time.monotonic() < deadline:
            time.sleep(0.05)
        assert list_episodes(out), recorder.stderr.read().decode()[-2000:] if recorder.poll() is not None else "slow"
        time.sleep(1.0)  # into the next episode: its frames are in memory, or being written
        os.kill(recorder.pid, signal.SIGKILL)
        recorder.wait(timeout=30)
    finally:
        recorder.kill()
        recorder.wait()
    finished = list_episodes(out)
    assert finished and [i for i, _ in finished] == list(range(len(finished)))
    for _, path in finished:
        episode = read_episode(path)
        assert len(episode) == episode.meta["frames"] > 0 and len(episode.images["wrist"]) == len(episode)
    visible = sorted(p.name for p in out.iterdir() if not p.name.startswith("."))
    assert visible == sorted(["recording.json", *(p.name for _, p in finished)])
    remove_stale_temporaries(out)  # what the next `selfvla record` does first
    assert sorted(p.name for p in out.iterdir()) == visible


def test_a_recording_cell_that_dies_is_replaced_and_the_recording_completes(tmp_path):
    """``--cells 2``: one cell's process SIGKILLed (as a native crash ends it) after the first episode is
    written; a new cell records what of its share was not on disk, and the summary says so."""
    out = tmp_path / "raw"
    summary: dict = {}
    recording = threading.Thread(target=lambda: summary.update(
        record("ram", 4, out, config=TINY, cell_config=TINY_CELL, progress=False, cells=2)), daemon=True)
    recording.start()
    try:
        deadline = time.monotonic() + 300
        while not list_episodes(out) and recording.is_alive() and time.monotonic() < deadline:
            time.sleep(0.05)
        cells = multiprocessing.active_children()
        assert list_episodes(out) and len(cells) == 2, "no episode came" if recording.is_alive() else summary
        os.kill(cells[0].pid, signal.SIGKILL)  # one episode written: each cell has one or two of its two left
        recording.join(timeout=600)
        assert not recording.is_alive()
    finally:
        for child in multiprocessing.active_children():
            child.kill()
    assert [i for i, _ in list_episodes(out)] == list(range(4))
    assert summary["recorded"] == 4 and len(summary["cell_deaths"]) == 1, summary
    assert summary["cell_deaths"][0].startswith(f"a cell died (exit -{int(signal.SIGKILL)})")
