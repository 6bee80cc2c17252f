"""The scripted corrector gives a blocked move up as a missed regrasp, and after max_regrasps emits
the stop token, so the skill's checks and the supervisor's retry limit decide: it never pushes on."""

import numpy as np

from schemas import examples
from schemas.messages import STOP_TOKEN, GroundTruth, Observation
from vla.backends.scripted import ScriptedConfig, ScriptedCorrector


def _truth(seq: int, t: float, grasp: list[float], **plan) -> GroundTruth:
    return GroundTruth(t=t, seq=seq, task="ram", flags={"component_held": False}, component_pose=grasp,
                       pregrasp_pose=grasp, pregrasp_tolerance_m=0.003, grasp_pose=grasp, **plan)


def _at(t: float, tcp: np.ndarray) -> Observation:
    obs = examples.observation(seq=int(t * 30) + 1)
    return obs.model_copy(update={"t": t, "state": obs.state.model_copy(update={"tcp_pose": tcp.tolist()})})


def _setup():
    """(config, a grasp pose 10 cm below home, the via point above it, a reset corrector)."""
    config = ScriptedConfig()
    grasp = np.asarray(examples.HOME_POSE) - np.array([0.0, 0.0, 0.1, 0.0, 0.0, 0.0])
    via = grasp + np.array([0.0, 0.0, config.via_height, 0.0, 0.0, 0.0])
    corrector = ScriptedCorrector(config)
    corrector.reset("ram", "")
    return config, grasp, via, corrector


def _run(corrector: ScriptedCorrector, tcp_of, grasp: list[float], seconds: float, dt: float = 0.1,
         width_of=None, **plan):
    """Feed the corrector a resting part and observations for ``seconds``; its chunks, stages, regrasps."""
    out = []
    for i in range(int(seconds / dt)):
        t = i * dt
        corrector.observe_truth(_truth(i + 1, t, grasp, **plan))
        obs = _at(t, tcp_of(t))
        if width_of is not None:
            obs = obs.model_copy(update={"state": obs.state.model_copy(update={"gripper_width": width_of(t)})})
        out.append((corrector.infer(obs), corrector.stage, corrector._regrasps))
    return out


def test_a_descent_blocked_on_the_way_is_retried_then_given_up_with_the_stop_token():
    config, grasp, via, corrector = _setup()
    blocked = via - np.array([0.0, 0.0, 0.045, 0.0, 0.0, 0.0])  # resting on something 15 mm above the grasp
    # At the via point until the descent starts, then stuck where the fingers met the obstacle.
    steps = _run(corrector, lambda t: via if t < 0.5 else blocked, list(grasp), seconds=30.0)
    stages = [stage for _, stage, _ in steps]
    assert "descend" in stages
    stops = [i for i, (chunk, _, _) in enumerate(steps) if np.any(chunk[:, 6] == STOP_TOKEN)]
    assert stops, "a blocked descent must end in the stop token"
    assert steps[stops[0]][2] == config.max_regrasps  # every retry was used first
    # Each retry waited stall_s for progress, no longer than needed: the stop comes after them all.
    assert stops[0] * 0.1 > (config.max_regrasps + 1) * config.stall_s
    assert stops[0] * 0.1 < (config.max_regrasps + 1) * (config.stall_s + 2.0)
    # Until then every chunk moves toward the grasp pose or holds, always with the hand open.
    assert all(np.all(chunk[:, 6] == 0.0) for chunk, _, _ in steps[:stops[0]])


def test_a_descent_that_keeps_moving_is_not_a_stall():
    config, grasp, via, corrector = _setup()

    def slow_descent(t):  # 2 mm/s from the via point: slow, but it comes closer
        return via - np.array([0.0, 0.0, min(max(t - 0.5, 0.0) * 0.002, config.via_height), 0, 0, 0])

    steps = _run(corrector, slow_descent, list(grasp), seconds=20.0)
    assert all(stage in ("open", "descend") for _, stage, _ in steps)
    assert steps[-1][1] == "descend" and steps[-1][2] == 0


def test_it_opens_only_as_wide_as_the_regrasp_needs():
    config, grasp, via, corrector = _setup()
    # a 30 mm opening asked for; the hand reports 30 mm (narrower than the full-open threshold)
    steps = _run(corrector, lambda t: via, list(grasp), seconds=2.0, width_of=lambda t: 0.030,
                 grasp_open_width_m=0.030)
    command = 1.0 - 0.030 / config.gripper_stroke_m
    assert all(np.allclose(chunk[:, 6], command) for chunk, _, _ in steps)
    assert "descend" in [stage for _, stage, _ in steps]  # 30 mm is open enough for this regrasp


def test_a_part_no_grasp_reaches_clear_is_given_up_at_once_and_said_so():
    config, grasp, _, corrector = _setup()
    steps = _run(corrector, lambda t: np.asarray(examples.HOME_POSE), list(grasp), seconds=1.0, grasp_clear=False)
    stops = [i for i, (chunk, _, _) in enumerate(steps) if np.any(chunk[:, 6] == STOP_TOKEN)]
    # at the first inference that knows the part at rest (rest_samples still truth samples): no descent
    assert stops and stops[0] == config.rest_samples
    assert "no grasp" in corrector.gave_up and {stage for _, stage, _ in steps[:stops[0] + 1]} == {"open"}
