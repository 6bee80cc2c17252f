"""Fast pacing waits for the policy wherever the policy runtime asks its backend, so an episode does not
depend on how long inference takes (the machine's load): the same placement gives the same episode."""

import itertools
import time

import numpy as np
import zenoh

from schemas import codec
from schemas.messages import Mode, ModeAnnouncement, Observation, RobotState, ServiceStatus, ServoChunk, StatusQuery
from selfvla.bench_policy import approach_probe
from selfvla.bus_client import query
from vla.backends.torch_policy import TorchBackend

from .bridge_driver import bridge_driver


def test_a_slow_policy_drives_the_same_episode_as_a_fast_one(monkeypatch):
    fast = approach_probe("planner_10hz", "ram", trials=1, seed=11, progress=False)["episodes"][0]
    infer = TorchBackend.infer

    def slow_infer(self, obs):
        time.sleep(0.05)  # 10x the inference time here, as on a loaded machine
        return infer(self, obs)

    monkeypatch.setattr(TorchBackend, "infer", slow_infer)
    slow = approach_probe("planner_10hz", "ram", trials=1, seed=11, progress=False)["episodes"][0]
    assert fast["stop_error"] is not None and fast["stop_error"] == slow["stop_error"], (fast, slow)


def test_a_policy_slow_to_take_control_drives_the_same_episode(monkeypatch):
    """After the reset the clock stands until the policy holds control, and the observation it is first
    asked with goes out again until it answers: a planner that subscribes to the observations late (its
    backend's reset takes half a second) is asked at the same robot time as a prompt one."""
    prompt = approach_probe("planner_10hz", "ram", trials=1, seed=11, progress=False)
    reset = TorchBackend.reset

    def slow_reset(self, task, instruction):
        time.sleep(0.5)
        return reset(self, task, instruction)

    monkeypatch.setattr(TorchBackend, "reset", slow_reset)
    late = approach_probe("planner_10hz", "ram", trials=1, seed=11, progress=False)
    assert late["stopped"] == 1 and late["chunks_accepted"] == prompt["chunks_accepted"], (prompt, late)
    assert late["episodes"][0]["stop_error"] == prompt["episodes"][0]["stop_error"], (prompt, late)
    assert late["episodes"][0]["duration_s"] == prompt["episodes"][0]["duration_s"], (prompt, late)


def test_rendering_a_third_of_the_stream_drives_the_same_episode():
    """A cell that renders each observation the policy is asked and, between those, one in three
    periods at most (``fast_obs_every``) drives the same episode: the policy sees what it would at 30 Hz."""
    full = approach_probe("planner_10hz", "ram", trials=1, seed=11, progress=False)["episodes"][0]
    third = approach_probe("planner_10hz", "ram", trials=1, seed=11, progress=False,
                           bridge={"fast_obs_every": 3})["episodes"][0]
    assert full["stop_error"] is not None and full["stop_error"] == third["stop_error"], (full, third)



def _every_third_chunk_refused(infer):
    """A planner one chunk in three of which starts with a 3 cm step: let through by its runtime (its
    speed clamp raised to 0.5 m/s), refused by the bridge (2 cm a step at most)."""
    calls = [0]

    def refused_now_and_then(self, obs):
        chunk = np.array(infer(self, obs), dtype=float)
        calls[0] += 1
        if calls[0] % 3 == 0 and chunk[0, 6] < 200.0:  # not the stop token
            chunk[0, :3] = [0.03, 0.0, 0.0]
        return chunk

    return refused_now_and_then


def test_a_policy_whose_chunks_are_refused_drives_the_same_episode_slow_or_fast(monkeypatch):
    """A refused chunk holds the arm one observation period before the policy is asked again: a slow
    planner whose chunks are refused now and then drives the same episode as a fast one, and the bridge
    never waits out its wait for an answer."""
    raised_clamp = {"runtime": {"rate_hz": 10.0, "max_speed": 0.5}}
    infer = TorchBackend.infer
    monkeypatch.setattr(TorchBackend, "infer", _every_third_chunk_refused(infer))
    fast = approach_probe("planner_10hz", "ram", trials=1, seed=11, progress=False, planner=raised_clamp)

    def slow(self, obs):
        time.sleep(0.05)
        return infer(self, obs)

    monkeypatch.setattr(TorchBackend, "infer", _every_third_chunk_refused(slow))
    late = approach_probe("planner_10hz", "ram", trials=1, seed=11, progress=False, planner=raised_clamp)
    assert fast["refused_commands"] > 0 and fast["stopped"] == 1, fast  # the case under test happened
    assert fast["policy_waits_timed_out"] == late["policy_waits_timed_out"] == 0, (fast, late)
    assert late["refused_commands"] == fast["refused_commands"], (fast, late)
    assert late["chunks_accepted"] == fast["chunks_accepted"], (fast, late)
    assert late["episodes"][0]["duration_s"] == fast["episodes"][0]["duration_s"], (fast, late)
    assert late["episodes"][0]["stop_error"] == fast["episodes"][0]["stop_error"], (fast, late)


def test_a_chunk_answering_an_observation_the_bridge_did_not_ask_is_not_applied():
    """Fast pacing: the bridge asks the policy in control at the observations its runtime finds due and
    applies the answers to those. A chunk answering another one (an observation published while the
    last chunk ran) arrives when the machine's load lets it: applied then, where the arm went would
    depend on that race."""
    with bridge_driver() as d:
        d.reset("ram", "test", 3)
        obs_sub = d.session.declare_subscriber(d.keys.robot_obs, zenoh.handlers.FifoChannel(256))
        state_sub = d.session.declare_subscriber(d.keys.robot_state, zenoh.handlers.RingChannel(1))
        d.epoch += 1
        d.session.put(d.keys.supervisor_mode, codec.encode(ModeAnnouncement(
            mode=Mode.PLANNER, epoch=d.epoch, controller="planner", t=0.0)))

        def next_obs(timeout=20.0) -> Observation:
            sample, deadline = None, time.monotonic() + timeout
            while sample is None and time.monotonic() < deadline:
                sample = obs_sub.try_recv()
                time.sleep(0.001)
            assert sample is not None, "no observation"
            return codec.decode(sample.payload.to_bytes(), Observation)

        def chunk(obs: Observation, dx: float, dy: float) -> bytes:
            return codec.encode(ServoChunk(source="planner", epoch=d.epoch, obs_seq=obs.seq, dt=0.1,
                                           policy="test", steps=[[dx, dy, 0.0, 0.0, 0.0, 0.0, 0.0]] * 4))

        # The asked observation is the one sent again (the clock stands until it is answered); those before
        # it went out before the bridge applied the planner's control.
        seen: set[int] = set()
        while (asked := next_obs()).seq not in seen:
            seen.add(asked.seq)
        start = np.array(asked.state.tcp_pose[:3])
        d.session.put(d.keys.cmd_servo, chunk(asked, 0.005, 0.0))  # 2 cm along x
        while (later := next_obs()).seq == asked.seq:  # the awaited observation sent again
            pass
        d.session.put(d.keys.cmd_servo, chunk(later, 0.0, -0.005))  # 2 cm along -y: not asked for
        time.sleep(3.0)  # the bridge waits out its wait for the next answer, which never comes
        state = codec.decode(state_sub.recv().payload.to_bytes(), RobotState)
        status = query(d.session, d.keys.service_status("robot_bridge"), StatusQuery(), ServiceStatus, 10.0)
        moved = np.array(state.tcp_pose[:3]) - start
        assert abs(moved[0] - 0.02) < 0.003 and abs(moved[1]) < 0.003, moved
        assert status.extra["unasked_chunks_skipped"] == 1, status.extra


def test_the_observations_a_policy_is_asked_count_toward_the_streams_rate():
    """Fast pacing with ``fast_obs_every`` 6 (an evaluation's cell): each observation the policy is
    asked goes out, and one it is not only six periods after the last that went out, so a film beside a
    policy costs no frame more than it needs. The policy is asked every 15 periods here (5 steps of
    0.1 s), out of step with the six."""
    period = 1.0 / 30.0
    with bridge_driver(fast_obs_every=6) as d:
        d.reset("ram", "test", 3)
        obs_sub = d.session.declare_subscriber(d.keys.robot_obs, zenoh.handlers.FifoChannel(256))
        d.epoch += 1
        d.session.put(d.keys.supervisor_mode, codec.encode(ModeAnnouncement(
            mode=Mode.PLANNER, epoch=d.epoch, controller="planner", t=0.0)))
        sent: dict[int, float] = {}  # seq -> robot time, in the order they went out
        asked: set[int] = set()  # sent again while the clock stood: the bridge awaits its answer
        answered: set[int] = set()
        deadline = time.monotonic() + 60.0
        while len(answered) < 8 and time.monotonic() < deadline:
            sample = obs_sub.try_recv()
            if sample is None:
                time.sleep(0.001)
                continue
            obs = codec.decode(sample.payload.to_bytes(), Observation)
            if obs.seq in sent:
                asked.add(obs.seq)
            sent.setdefault(obs.seq, obs.t)
            if obs.seq in asked and obs.seq not in answered:
                answered.add(obs.seq)
                dx = 0.001 if len(answered) % 2 else -0.001  # back and forth: moving until the chunk ends
                d.session.put(d.keys.cmd_servo, codec.encode(ServoChunk(
                    source="planner", epoch=d.epoch, obs_seq=obs.seq, dt=0.1, policy="test",
                    steps=[[dx, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]] * 5)))
        assert len(answered) == 8, (sent, asked)
    first = min(asked)  # before it, the planner's control had not reached the bridge
    seqs = [s for s in sorted(sent) if first <= s <= max(answered)]
    periods = {s: round((sent[s] - sent[first]) / period) for s in seqs}
    asks = [periods[s] for s in seqs if s in asked]
    # the chunk's end falls on the 15th period or, the clock being in 4 ms control periods, the 16th
    assert all(b - a in (15, 16) for a, b in itertools.pairwise(asks)), asks
    for before, s in itertools.pairwise(seqs):
        gap = periods[s] - periods[before]
        if s in asked:
            assert 0 < gap <= 6, (periods, asked)
        else:
            assert gap == 6, (periods, asked)  # not one period sooner, beside an asked one
    assert len(seqs) == 1 + 3 * (len(asks) - 1), (periods, asked)  # two unasked between asks 15 apart
