import numpy as np

from services.robot_bridge.sim import placements as PL


def test_paper8_is_eight_fixed_placements():
    p = PL.paper8()
    assert len(p) == 8 and len(set(p)) == 8
    assert all(PL.split_of(x) == "paper8" for x in p)


def test_sampling_is_reproducible():
    assert PL.sample("train", 7) == PL.sample("train", 7)
    assert PL.sample("test", 7) == PL.sample("test", 7)
    assert PL.sample("train", 7) != PL.sample("train", 8)


def test_train_and_test_are_disjoint():
    train = PL.sample_many("train", 500, seed=1)
    test = PL.sample_many("test", 500, seed=2)
    assert all(PL.split_of(p) == "train" for p in train)
    assert all(PL.split_of(p) == "test" for p in test)
    assert not set(train) & set(test)


def test_test_placements_interleave_with_training_ones_over_the_same_range():
    train = PL.sample_many("train", 500, seed=1)
    test = PL.sample_many("test", 300, seed=2)
    for split in (train, test):
        xs, ys, yaws = (np.array([getattr(p, k) for p in split]) for k in ("x", "y", "yaw_deg"))
        assert xs.min() < PL.BOX[0] + 0.02 and xs.max() > PL.BOX[1] - 0.02
        assert ys.min() < PL.BOX[2] + 0.02 and ys.max() > PL.BOX[3] - 0.02
        assert yaws.min() < -PL.YAW_DEG + 5 and yaws.max() > PL.YAW_DEG - 5
    # interleaved: one cell over in x from a held-out placement is a training region
    width = (PL.BOX[1] - PL.BOX[0]) / PL.CELLS[0]
    for p in test[:50]:
        shifted = PL.Placement(x=p.x + width if p.x + width <= PL.BOX[1] else p.x - width, y=p.y, yaw_deg=p.yaw_deg)
        assert PL.split_of(shifted) == "train"
