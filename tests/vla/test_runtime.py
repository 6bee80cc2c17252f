"""The policy runtime's shaping of a chunk before it is sent: speed clamps and the workspace."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from schemas.examples import jpeg_image, robot_state
from schemas.messages import Observation
from services.common.config import load_config
from services.common.workspace import Workspace, cell_workspace
from vla.runtime import ChunkRunner, RuntimeConfig

FLOOR = Workspace(min_xyz=(-0.8, -0.8, 0.005), max_xyz=(0.8, 0.8, 0.8))


class FixedChunk:
    """A backend that always asks for the same chunk."""

    def __init__(self, chunk):
        self.chunk = np.asarray(chunk, dtype=float)

    def reset(self, task, instruction):
        pass

    def infer(self, obs):
        return self.chunk


def observation_at(xyz) -> Observation:
    state = robot_state(10)
    return Observation(t=state.t, seq=1, state=state.model_copy(update={"tcp_pose": [*xyz, np.pi, 0.0, 0.0]}),
                       images=[jpeg_image("wrist", 32), jpeg_image("side", 32)])


def test_a_chunk_into_the_board_is_cut_at_the_workspace_floor_not_refused():
    down = [[0.0, 0.001, -0.01, 0.0, 0.0, 0.02, 1.0]] * 4  # 1 cm per step toward the floor, closing
    runner = ChunkRunner(FixedChunk(down), RuntimeConfig(workspace_margin_m=0.003), FLOOR)
    runner.start("ram", "", 0.0)
    steps = runner.act(observation_at([0.4, -0.3, 0.025])).steps
    targets = 0.025 + np.cumsum(steps[:, 2])
    assert np.allclose(targets, [0.015, 0.008, 0.008, 0.008])  # down to 3 mm above the 5 mm floor
    assert np.allclose(steps[:, 1], 0.001) and np.allclose(steps[:, 5], 0.02) and np.all(steps[:, 6] == 1.0)
    assert runner.workspace_clipped_steps == 3
    assert all(FLOOR.contains([0.4, -0.3 + 0.001 * (k + 1), z]) for k, z in enumerate(targets))


def test_an_arm_within_the_margin_is_not_pushed_inward_and_one_outside_is_brought_back():
    down = [[0.0, 0.0, -0.01, 0.0, 0.0, 0.0, 0.0]] * 2
    runner = ChunkRunner(FixedChunk(down), RuntimeConfig(workspace_margin_m=0.01), FLOOR)
    runner.start("ram", "", 0.0)
    assert np.allclose(runner.act(observation_at([0.4, -0.3, 0.008])).steps[:, 2], 0.0)  # holds at 8 mm
    back = runner.act(observation_at([0.4, -0.3, 0.0049])).steps[:, 2]  # 0.1 mm below the floor
    assert 0.0049 + back[0] > 0.005 and np.allclose(back[1], 0.0)


def test_a_chunk_inside_the_workspace_is_sent_as_it_is():
    chunk = [[0.002, -0.001, -0.003, 0.0, 0.01, 0.0, 0.0]] * 4
    runner = ChunkRunner(FixedChunk(chunk), RuntimeConfig(), FLOOR)
    runner.start("ram", "", 0.0)
    assert np.array_equal(runner.act(observation_at([0.4, -0.3, 0.2])).steps, np.asarray(chunk))
    assert runner.workspace_clipped_steps == 0


def test_the_runtime_reads_the_workspace_the_bridge_enforces():
    cell = load_config(None)
    assert cell_workspace(cell) == Workspace()
    raised = cell.with_overrides({"services": {"robot_bridge": {"core": {"workspace": {
        "min_xyz": [-0.5, -0.5, 0.3]}}}}})
    assert cell_workspace(raised).min_xyz == (-0.5, -0.5, 0.3)


STOP_CHUNK = [[0.0] * 6 + [255.0]] * 4  # the stop token at the first step


def test_a_stop_on_empty_fingers_is_withheld_when_the_stop_needs_a_held_part():
    runner = ChunkRunner(FixedChunk(STOP_CHUNK), RuntimeConfig(), stop_needs_held_part=True)
    runner.start("cpu", "remove the CPU", 0.0)
    empty = observation_at([0.4, 0.0, 0.3])
    assert not empty.state.object_detected
    decision = runner.act(empty)
    assert not decision.stop and not runner.stopped and runner.withheld_stops == 1
    # answered with one step of holding still (a bridge waiting for the answer is not left waiting)
    assert decision.steps.tolist() == [[0.0] * 6 + [empty.state.gripper_command]]
    holding = empty.model_copy(update={"state": empty.state.model_copy(update={"motion": "servo"})})
    assert not runner.due(holding)
    assert runner.due(holding.model_copy(update={"t": empty.t + runner.step_dt}))  # once the hold has run
    held = empty.model_copy(update={"state": empty.state.model_copy(update={"object_detected": True})})
    decision = runner.act(held)
    assert decision.stop and runner.stopped and runner.withheld_stops == 1


def test_a_planner_stop_needs_no_held_part():
    runner = ChunkRunner(FixedChunk(STOP_CHUNK), RuntimeConfig())
    runner.start("cpu", "remove the CPU", 0.0)
    assert runner.act(observation_at([0.4, 0.0, 0.3])).stop and runner.stopped


@settings(max_examples=300)
@given(arrays(np.float64, (6, 3), elements=st.floats(-0.2, 0.2, allow_nan=False)),
       st.sampled_from([10.0, 30.0]))
def test_a_clamped_step_is_inside_the_bridges_servo_limits(translations, rate_hz):
    """The runtime's speed clamp at 10 Hz is the bridge's per-step limit itself (0.2 m/s x 0.1 s = 0.02 m):
    a scaled step rounded up past it was refused, chunk after chunk (4,570 refusals in one end-to-end
    episode)."""
    from services.robot_bridge.motion.errors import InvalidChunk
    from services.robot_bridge.motion.limits import MotionLimits
    from services.robot_bridge.motion.servo import make_chunk

    chunk = np.zeros((6, 7))
    chunk[:, :3] = translations
    runner = ChunkRunner(FixedChunk(chunk), RuntimeConfig(rate_hz=rate_hz, execute_steps=6))
    steps = runner.act(observation_at([0.3, -0.4, 0.3])).steps
    try:
        make_chunk(steps[:, :6], steps[:, 6], runner.step_dt, np.array([0.3, -0.4, 0.3, np.pi, 0.0, 0.0]),
                   MotionLimits())
    except InvalidChunk as exc:
        raise AssertionError(f"{exc}: {np.linalg.norm(steps[:, :3], axis=1).max()!r}") from None
