"""The scripted planner approaches the placement its ground truth names, and never one from another
clock (a sample from before a simulation reset)."""

import numpy as np

from schemas import examples
from schemas.messages import GroundTruth
from vla.backends.scripted import ScriptedConfig, ScriptedPlanner


def _truth(t: float, target: list[float]) -> GroundTruth:
    return GroundTruth(t=t, seq=1, task="cpu", flags={}, component_pose=target, pregrasp_pose=target,
                       pregrasp_tolerance_m=0.003, grasp_pose=target)


def test_planner_walks_toward_a_current_truth_and_holds_on_one_from_another_clock():
    obs = examples.observation(seq=3)  # t = 0.1 s
    target = list(np.asarray(obs.state.tcp_pose) + np.array([0.1, 0.0, 0.0, 0.0, 0.0, 0.0]))
    planner = ScriptedPlanner(ScriptedConfig(wander_m=0.0))
    planner.reset("cpu", "")
    planner.observe_truth(_truth(4.7, target))  # sent before the reset restarted the clock
    assert np.all(planner.infer(obs) == 0.0)
    planner.observe_truth(_truth(0.1, target))
    chunk = planner.infer(obs)
    assert chunk[:, 0].sum() > 0.005 and np.all(chunk[:, 6] < 1.0)


def test_kicks_near_the_goal_are_bounded_in_size_and_number():
    obs = examples.observation(seq=3)
    config = ScriptedConfig(wander_m=0.0, kick_distance=0.1)
    # the TCP is at the via point: on the final descent, 6 cm from the target
    target = list(np.asarray(obs.state.tcp_pose) - np.array([0.0, 0.0, config.via_height, 0.0, 0.0, 0.0]))
    quiet = ScriptedPlanner(config)
    kicked = ScriptedPlanner(config.model_copy(update=dict(kick_m=0.005, kick_probability=1.0, max_kicks=2)))
    for planner in (quiet, kicked):
        planner.reset("cpu", "")
        planner.observe_truth(_truth(0.1, target))
    extra = [np.linalg.norm(kicked.infer(obs)[0, :2] - quiet.infer(obs)[0, :2]) for _ in range(4)]
    assert np.allclose(extra, [0.005, 0.005, 0.0, 0.0], atol=1e-9)


def test_near_the_goal_the_planner_goes_straight_to_it_not_up_to_the_via_point():
    """Where it takes over from a learned policy (1 cm beside the target, at its height)."""
    obs = examples.observation(seq=3)
    target = list(np.asarray(obs.state.tcp_pose) + np.array([0.01, 0.0, 0.0, 0.0, 0.0, 0.0]))
    planner = ScriptedPlanner(ScriptedConfig(wander_m=0.0))
    planner.reset("cpu", "")
    planner.observe_truth(_truth(0.1, target))
    chunk = planner.infer(obs)
    assert chunk[:, 0].sum() > 0.003  # toward the target...
    assert abs(chunk[:, 2].sum()) < 1e-9  # ...without climbing to the via point 6 cm above it


def _near_goal(yaw_error_rad: float, distance_m: float):
    """An observation 'distance_m' beside the target (within the fine distance), its yaw off by 'yaw_error_rad'."""
    from geometry import pose as P

    obs = examples.observation(seq=3)
    target = P.apply_delta(np.asarray(obs.state.tcp_pose), np.array([distance_m, 0.0, 0.0, 0.0, 0.0, yaw_error_rad]))
    return obs, list(target)


def test_a_slow_final_turn_spreads_a_yaw_correction_over_several_steps():
    obs, target = _near_goal(0.1, 0.005)
    chunks = {}
    for fine in (None, 0.1):
        planner = ScriptedPlanner(ScriptedConfig(wander_m=0.0, fine_angular_speed=fine))
        planner.reset("cpu", "")
        planner.observe_truth(_truth(0.1, target))
        chunks[fine] = planner.infer(obs)
    assert abs(chunks[None][0, 5]) > 0.05  # the full angular speed turns most of the 0.1 rad at once
    turned = np.abs(chunks[0.1][:, 5])
    assert np.allclose(turned, 0.1 * 0.1, rtol=1e-6)  # 0.01 rad a step: ten steps for the correction


def test_yaw_noise_is_seeded_and_fades_at_the_goal():
    def yaw_steps(distance: float, seed: int) -> np.ndarray:
        obs, target = _near_goal(0.0, distance)
        planner = ScriptedPlanner(ScriptedConfig(wander_m=0.0, noise_rad=0.01, seed=seed))
        planner.reset("cpu", "")
        planner.observe_truth(_truth(0.1, target))
        return planner.infer(obs)[:, 5]

    far = yaw_steps(0.05, 1)
    assert np.std(far) > 0.002 and np.allclose(far, yaw_steps(0.05, 1))
    assert not np.allclose(far, yaw_steps(0.05, 2))
    near = yaw_steps(0.001, 1)  # 1 mm from the goal (outside the stop tolerance): 5 % of the noise
    assert len(near) == 4 and 0.0 < np.abs(near).max() < 0.0025
