"""The compact VLA: features, model, training on a tiny real recording, checkpoint, torch backend."""

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

from geometry import pose as P
from schemas.errors import ConfigError
from schemas.examples import robot_state
from schemas.messages import STOP_TOKEN, CameraImage, Observation
from selfvla.record import RecordConfig, record
from tests.tiny import tiny_cell
from vla.backends.torch_policy import TorchBackend
from vla.compact.checkpoint import Checkpoint, CompactPolicy
from vla.compact.features import STATE_DIM, crop_window, state_features, token_batch, tokens, view_images
from vla.compact.model import CompactVLA, CropConfig, ModelConfig, parameter_count
from vla.compact.train import TrainConfig, chunk_targets, train
from vla.data.cli import build
from vla.data.episode import PHASES, encode_jpeg, list_episodes, read_episode
from vla.data.errors import DataError

TINY = RecordConfig(stop_after="approach", noise_m=0.002)


def test_state_features_are_continuous_where_the_axis_angle_flips():
    down = np.array([0.1, -0.4, 0.2, np.pi, 0.0, 0.0])
    a = P.compose(down, np.array([0, 0, 0, 0.01, 0, 0]))
    b = P.compose(down, np.array([0, 0, 0, -0.01, 0, 0]))
    assert np.linalg.norm(a[3:] - b[3:]) > 1.0  # the rotation vectors jump...
    fa, fb = state_features(a, 0.05), state_features(b, 0.05)
    assert fa.shape == (1, STATE_DIM)
    assert np.abs(fa - fb).max() < 0.03  # ...the features do not


def test_instruction_tokens_are_deterministic_and_tell_tasks_apart():
    cpu, ram = "extract the CPU from the socket", "remove the RAM module from the slot"
    assert tokens(cpu, 256) == tokens(cpu.upper() + "!", 256)
    assert set(tokens(cpu, 256)) != set(tokens(ram, 256))
    batch = token_batch([cpu, "ram"], 256)
    assert batch.shape == (2, 6) and batch[1, 1:].tolist() == [0] * 5 and batch.min() >= 0 and batch.max() < 256


def test_model_shapes_size_and_speed_budget():
    config = ModelConfig()
    model = CompactVLA(config).eval()
    n = parameter_count(model)
    assert n * 4 < 10e6  # float32 checkpoint under 10 MB
    images = torch.rand(3, len(config.cameras), 3, config.image_size, config.image_size)
    actions, stop = model(images, torch.zeros(3, STATE_DIM), torch.ones(3, 4, dtype=torch.long))
    assert actions.shape == (3, config.chunk_steps, config.action_dim) and stop.shape == (3, config.chunk_steps)


def test_a_crop_is_the_full_resolution_window_moved_inside_the_image():
    rgb = np.zeros((200, 300, 3), np.uint8)
    rgb[..., 0] = np.arange(300)[None, :] % 256
    rgb[..., 1] = np.arange(200)[:, None]
    window = crop_window(rgb, 0.5, 0.5, 0.25)  # side 0.25 x 200 = 50 px around (150, 100)
    assert window.shape == (50, 50, 3) and window[0, 0, 0] == 125 and window[0, 0, 1] == 75
    corner = crop_window(rgb, 0.99, 0.0, 0.5)  # would stick out at the top right: moved inside
    assert corner.shape == (100, 100, 3) and corner[0, -1, 0] == 299 % 256 and corner[0, 0, 1] == 0


def test_views_are_the_whole_images_then_the_crops_each_decoded_once(monkeypatch):
    rng = np.random.default_rng(0)
    wrist = (rng.random((128, 128, 3)) * 255).astype(np.uint8)
    side = np.full((128, 128, 3), 90, np.uint8)
    jpegs = {"wrist": encode_jpeg(wrist, 95), "side": encode_jpeg(side, 95)}
    crop = CropConfig(camera="wrist", center_x=0.5, center_y=0.5, size=0.25)  # 32 px: native at 32
    import vla.compact.features as features

    decoded_jpegs = []
    decode = features.decode_rgb
    monkeypatch.setattr(features, "decode_rgb", lambda jpeg: decoded_jpegs.append(jpeg) or decode(jpeg))
    views = view_images(jpegs, ("wrist", "side"), (crop,), 32)
    monkeypatch.undo()
    assert sorted(decoded_jpegs) == sorted(jpegs.values())  # the wrist JPEG once for its view and its crop
    assert views.shape == (3, 32, 32, 3) and views.dtype == np.uint8
    decoded = view_images(jpegs, ("wrist",), (), 128)[0]
    np.testing.assert_array_equal(views[2], decoded[48:80, 48:80])  # the crop is full resolution
    assert abs(float(views[1].mean()) - 90) < 2
    with pytest.raises(ValueError, match="lacks camera"):
        view_images({"side": jpegs["side"]}, ("side",), (crop,), 32)


def test_chunk_targets_pad_without_motion_and_keep_the_stop_token():
    action = np.array([[0.01, 0, 0, 0, 0, 0, 0.0], [0.0, 0.02, 0, 0, 0, 0, 1.0], [0, 0, 0, 0, 0, 0, STOP_TOKEN]])
    chunks, stop = chunk_targets(action, 4)
    assert chunks.shape == (3, 4, 7)
    np.testing.assert_allclose(chunks[0, :3], action)
    assert np.all(chunks[1, 2:, :6] == 0) and np.all(chunks[1, 2:, 6] == STOP_TOKEN)
    assert stop.tolist() == [[False, False, True, True], [False, True, True, True], [True] * 4]


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("compact")
    summary = record("ram", 2, tmp / "raw", placements="random", failure_share=0.0, config=TINY,
                     cell_config=tiny_cell(), progress=False)
    built = build([str(tmp / "raw")], str(tmp / "ds"), hz=[10], kinds=["planner", "e2e"])
    out = tmp / "planner.pt"
    result = train("planner", [tmp / "ds" / "planner_10hz"], out, 10.0, ModelConfig(image_size=32),
                   TrainConfig(steps=60, batch_size=16, log_every=10, threads=1), progress=False)
    return tmp, summary, built, out, result


def test_an_approach_only_recording_ends_at_the_stop_token_and_feeds_no_e2e_data(trained):
    tmp, summary, built, _, _ = trained
    assert summary["recorded"] == 2
    for _, path in list_episodes(tmp / "raw"):
        ep = read_episode(path, images=False)
        assert ep.meta["ended_because"] == "stopped after approach"
        assert set(np.unique(ep.frames["phase"])) == {PHASES.index("approach")}
    assert built["planner_10hz"]["episodes"] == 2 and built["e2e_10hz"]["episodes"] == 0


def test_training_lowers_the_loss_and_writes_a_complete_checkpoint(trained):
    tmp, _, _, out, result = trained
    rows = [json.loads(line) for line in Path(result["log"]).read_text().splitlines()]
    assert len(rows) == 6 and rows[-1]["step"] == 60
    assert rows[-1]["loss"] < rows[0]["loss"]
    ck = Checkpoint.load(out)
    assert ck.role == "planner" and ck.hz == 10.0 and ck.model_config.image_size == 32
    assert len(ck.meta["data_hash"]) == 64 and ck.meta["frames"] == result["frames"] > 20
    assert np.all(ck.norm.action_std > 0) and ck.norm.state_mean.shape == (STATE_DIM,)
    assert result["size_bytes"] < 10e6


def test_training_goes_on_from_a_checkpoint_with_its_weights_views_and_normalisation(trained):
    tmp, _, _, out, result = trained
    first = Checkpoint.load(out)
    again = tmp / "planner_more.pt"
    # the model options given are not used: the view and sizes are the checkpoint's
    train("planner", [tmp / "ds" / "planner_10hz"], again, 10.0, ModelConfig(image_size=64),
          TrainConfig(steps=10, batch_size=16, log_every=5, threads=1, lr=1e-4), progress=False, init=out)
    ck = Checkpoint.load(again)
    assert ck.model_config == first.model_config and ck.meta["init"]["checkpoint"] == str(out)
    assert np.array_equal(ck.norm.action_std, first.norm.action_std)
    before = [json.loads(line)["loss"] for line in Path(result["log"]).read_text().splitlines()]
    after = [json.loads(line)["loss"] for line in again.with_suffix(".train.jsonl").read_text().splitlines()]
    # it starts where the first run ended (its loss, not a fresh network's), and the weights moved on
    assert after[0] < before[0] / 2
    assert any(not torch.equal(ck.state_dict[k], first.state_dict[k]) for k in first.state_dict)
    with pytest.raises(DataError, match="cannot start a 10 Hz corrector"):
        train("corrector", [tmp / "ds" / "planner_10hz"], tmp / "x.pt", 10.0, init=out, progress=False)


def _observation(ep, k: int, cameras=("wrist", "side")) -> Observation:
    f = ep.frames
    state = robot_state().model_copy(
        update={"tcp_pose": f["tcp"][k].tolist(), "gripper_width": float(f["gripper_width"][k])})
    images = [CameraImage(camera=c, width=64, height=64, jpeg=ep.images[c][k]) for c in cameras]
    return Observation(t=float(f["t"][k]), seq=k, state=state, images=images)


def test_torch_backend_acts_from_images_and_state_only(trained):
    tmp, _, _, out, _ = trained
    backend = TorchBackend(out, "planner", 10.0)
    assert backend.needs_truth is False
    backend.reset("ram", "remove the RAM module from the slot")
    ((_, path), *_) = list_episodes(tmp / "ds" / "planner_10hz")
    ep = read_episode(path)
    chunk = backend.infer(_observation(ep, 0))
    assert chunk.ndim == 2 and chunk.shape[1] == 7 and 1 <= len(chunk) <= 4 and np.all(np.isfinite(chunk))
    motion = chunk[chunk[:, 6] != STOP_TOKEN]
    assert np.all((motion[:, 6] >= 0) & (motion[:, 6] <= 1))
    with pytest.raises(AssertionError):
        backend.observe_truth(None)
    with pytest.raises(ValueError, match="lacks camera"):
        backend.infer(_observation(ep, 0, cameras=("wrist",)))


def test_torch_backend_refuses_a_checkpoint_of_another_role_or_rate(trained):
    out = trained[3]
    with pytest.raises(ConfigError, match="planner role, not corrector"):
        TorchBackend(out, "corrector", 10.0)
    with pytest.raises(ConfigError, match="10 Hz"):
        TorchBackend(out, "planner", 30.0)
    with pytest.raises(ConfigError, match="does not exist"):
        CompactPolicy.load(out.parent / "missing.pt")


def test_a_model_with_a_wrist_crop_trains_and_runs_on_the_bridge_images(trained):
    tmp = trained[0]
    crop = CropConfig(camera="wrist", center_x=0.5, center_y=0.63, size=0.5)
    out = tmp / "planner_crop.pt"
    train("planner", [tmp / "ds" / "planner_10hz"], out, 10.0, ModelConfig(image_size=32, crops=(crop,)),
          TrainConfig(steps=10, batch_size=8, log_every=5, threads=1), progress=False)
    backend = TorchBackend(out, "planner", 10.0)
    assert backend.policy.config.crops == (crop,) and len(backend.policy.model.encoders) == 3
    backend.reset("ram", "remove the RAM module from the slot")
    ((_, path), *_) = list_episodes(tmp / "ds" / "planner_10hz")
    ep = read_episode(path)
    assert backend.images(_observation(ep, 0)).shape == (3, 32, 32, 3)
    chunk = backend.infer(_observation(ep, 0))
    assert chunk.shape[1] == 7 and np.all(np.isfinite(chunk))


def test_the_stop_logit_becomes_the_stop_token_in_the_gripper_dimension(trained):
    policy = CompactPolicy.load(trained[3])
    with torch.no_grad():
        policy.model.stop.bias.fill_(-50.0)
        policy.model.stop.bias[2] = 50.0  # step 2 stops
    policy.set_instruction("remove the RAM module")
    images = np.zeros((2, 32, 32, 3), np.uint8)
    chunk = policy.act(images, np.array([0.1, -0.4, 0.2, np.pi, 0, 0]), 0.08)
    assert len(chunk) == 3 and chunk[2, 6] == STOP_TOKEN and np.all(chunk[2, :6] == 0)
    assert np.all(chunk[:2, 6] <= 1.0)


def test_the_policy_service_config_names_its_checkpoint_clearly(trained):
    from vla.checkpoints import resolve_checkpoint
    from vla.policy_service import PolicyServiceConfig, make_backend, make_e2e_backend

    with pytest.raises(ConfigError, match="needs a checkpoint"):
        make_backend("planner", PolicyServiceConfig(backend="torch"))
    with pytest.raises(ConfigError, match="not one of the shipped"):
        resolve_checkpoint("no_such_checkpoint")
    config = PolicyServiceConfig(backend="torch", checkpoint=str(trained[3]))
    assert make_backend("planner", config).name == "torch"
    assert make_e2e_backend("planner", config) is None  # no e2e checkpoint configured
    with pytest.raises(ConfigError, match="planner role, not e2e"):
        make_e2e_backend("planner", config.model_copy(update={"e2e_checkpoint": str(trained[3])}))


def test_the_stop_probability_threshold_is_configurable_and_checked(trained):
    ck = Checkpoint.load(trained[3])
    images = np.zeros((2, 32, 32, 3), np.uint8)
    tcp = np.array([0.1, -0.4, 0.2, np.pi, 0, 0])
    stops = []
    for threshold in (0.5, 0.3):
        policy = CompactPolicy(ck, stop_probability=threshold)
        with torch.no_grad():
            policy.model.stop.weight.zero_()
            policy.model.stop.bias.fill_(float(np.log(0.4 / 0.6)))  # p = 0.4 at every step
        stops.append(policy.act(images, tcp, 0.08)[-1, 6] == STOP_TOKEN)
    assert stops == [False, True]
    with pytest.raises(ConfigError, match="outside"):
        CompactPolicy(ck, stop_probability=1.0)


def test_a_part_head_learns_where_the_part_is_from_the_recordings_ground_truth_only(trained):
    tmp = trained[0]
    data = tmp / "ds" / "planner_10hz"
    episodes = [read_episode(p, images=False) for _, p in list_episodes(data)]
    # the build carries the recording's ground truth, stop frames included, apart from the frames
    assert all(e.truth["component_position"].shape == (len(e), 3) for e in episodes)
    assert not any("component_position" in e.frames for e in episodes)
    out = tmp / "planner_part.pt"
    result = train("planner", [data], out, 10.0, ModelConfig(image_size=32, part_head=True),
                   TrainConfig(steps=60, batch_size=16, log_every=10, threads=1, part_weight=1.0), progress=False)
    rows = [json.loads(line) for line in Path(result["log"]).read_text().splitlines()]
    assert all("part_m" in r for r in rows) and rows[-1]["part_m"] < rows[0]["part_m"]
    # the head is a training target only: the run-time network (either engine) acts as without it
    ck = Checkpoint.load(out)
    assert ck.model_config.part_head and "part.weight" in ck.state_dict
    ep = read_episode(list_episodes(data)[0][1])
    images = view_images({c: ep.images[c][0] for c in ep.images}, ck.model_config.cameras, (), 32)
    by_engine = [CompactPolicy(ck, engine=e).act(images, ep.frames["tcp"][0], float(ep.frames["gripper_width"][0]))
                 for e in ("torch", "onnxruntime")]
    np.testing.assert_allclose(by_engine[0], by_engine[1], atol=1e-4)
    # a recording without ground truth (a real cell's) trains the actions alone
    no_truth = tmp / "no_truth"
    shutil.copytree(data, no_truth)
    for _, path in list_episodes(no_truth):
        (path / "truth.npz").unlink()
    again = train("planner", [no_truth], tmp / "planner_part_real.pt", 10.0, ModelConfig(image_size=32, part_head=True),
                  TrainConfig(steps=10, batch_size=16, log_every=5, threads=1), progress=False)
    rows = [json.loads(line) for line in Path(again["log"]).read_text().splitlines()]
    assert rows and not any("part_m" in r for r in rows)


def test_part_views_train_the_part_head_alone_and_are_never_taken_for_demonstrations(trained, tmp_path):
    from vla.data.part_views import record_part_views

    views = tmp_path / "views"
    summary = record_part_views("ram", 3, views, seed=5, poses=2, progress=False)
    assert summary["written"] == 3 and summary["frames"] == 6
    assert record_part_views("ram", 3, views, seed=5, poses=2, progress=False)["kept"] == 3  # resumable
    episode = read_episode(list_episodes(views)[0][1])
    assert np.isnan(episode.frames["action"]).all() and episode.truth["component_position"].shape == (2, 3)
    with pytest.raises(DataError, match="part views carry no actions"):
        train("corrector", [views], tmp_path / "bad.pt", 10.0, ModelConfig(image_size=32, part_head=True),
              TrainConfig(steps=1), progress=False)
    data = trained[0] / "ds" / "planner_10hz"
    with pytest.raises(DataError, match="part head"):
        train("planner", [data], tmp_path / "bad.pt", 10.0, ModelConfig(image_size=32), TrainConfig(steps=1),
              progress=False, part_views=[views])
    result = train("planner", [data], tmp_path / "views.pt", 10.0, ModelConfig(image_size=32, part_head=True),
                   TrainConfig(steps=40, batch_size=16, part_views_batch=4, log_every=10, threads=1, part_weight=1.0,
                               validation_share=0.3), progress=False, part_views=[views])
    rows = [json.loads(line) for line in Path(result["log"]).read_text().splitlines()]
    assert all("views_part_m" in r for r in rows) and rows[-1]["views_part_m"] < rows[0]["views_part_m"]
    assert "views_part_m" in rows[-1]["val"]
    assert Checkpoint.load(tmp_path / "views.pt").meta["part_view_frames"] == 6
