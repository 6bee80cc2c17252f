"""Fast pacing waits for the policy wherever the policy runtime asks its backend, so an episode does not
depend on how long inference takes (the machine's load): the same placement gives the same episode."""

import time

from selfvla.bench_policy import approach_probe
from vla.backends.torch_policy import TorchBackend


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
    """The evaluation's cells render every third observation and each one the policy is asked
    (``fast_obs_every``): the policy sees what it would at 30 Hz."""
    full = approach_probe("planner_10hz", "ram", trials=1, seed=11, progress=False)["episodes"][0]
    third = approach_probe("planner_10hz", "ram", trials=1, seed=11, progress=False,
                           bridge={"fast_obs_every": 3})["episodes"][0]
    assert full["stop_error"] is not None and full["stop_error"] == third["stop_error"], (full, third)
