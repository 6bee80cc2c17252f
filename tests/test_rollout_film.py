"""The evaluation's rollout film: what it keeps of the observations a cell publishes, and its end."""

import time

import zenoh

from schemas import codec
from schemas.examples import observation
from selfvla.evaluate import RolloutFilm
from services.common.config import load_config
from services.common.session import in_process_config


def _wait_for(predicate, timeout=5.0) -> bool:
    deadline = time.monotonic() + timeout
    while not predicate() and time.monotonic() < deadline:
        time.sleep(0.01)
    return predicate()


def test_the_film_keeps_one_observation_per_period_and_ends_its_thread_at_close():
    cell = load_config(None)
    session = zenoh.open(in_process_config())
    try:
        film = RolloutFilm(session, cell, period_s=0.1)
        film.start()
        pub = session.declare_publisher(cell.keys.robot_obs)
        for seq in range(1, 31):  # 1 s of the 30 Hz stream
            pub.put(codec.encode(observation(64, seq)))
            time.sleep(0.002)
        pub.put(b"not an observation")
        assert _wait_for(lambda: len(film._times) >= 10)
        frames, times = film.stop()
        assert len(frames) == len(times) == 10 and all(len(f) == 2 for f in frames)  # both cameras
        assert all(later - earlier >= 0.1 - 1e-3 for earlier, later in zip(times, times[1:], strict=False))
        film.close()
        assert not film._drain.is_alive()  # ended with the subscription, not left inside Zenoh at exit
    finally:
        session.close()
