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
    yaws = np.array([abs(p.yaw_deg) for p in test])
    assert (yaws > PL.TRAIN_YAW_DEG).any() and (yaws <= PL.TRAIN_YAW_DEG).any()
