import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from geometry import pose as P

finite = st.floats(-3.0, 3.0, allow_nan=False)
poses = st.lists(finite, min_size=6, max_size=6).map(np.array)


@given(poses)
@settings(max_examples=200, deadline=None)
def test_matrix_round_trip(p):
    q = P.matrix_to_pose(P.pose_to_matrix(p))
    assert np.allclose(P.pose_to_matrix(p), P.pose_to_matrix(q), atol=1e-9)


@given(poses, poses)
@settings(max_examples=200, deadline=None)
def test_relative_then_compose_recovers_target(a, b):
    assert np.allclose(P.pose_to_matrix(P.compose(a, P.relative(a, b))), P.pose_to_matrix(b), atol=1e-8)


@given(poses, poses)
@settings(max_examples=200, deadline=None)
def test_delta_round_trip(a, b):
    back = P.apply_delta(a, P.delta_between(a, b))
    assert np.allclose(P.pose_to_matrix(back), P.pose_to_matrix(b), atol=1e-8)


@given(poses, poses, st.floats(0.0, 1.0))
@settings(max_examples=200, deadline=None)
def test_interpolate_endpoints_and_monotone_angle(a, b, t):
    assert np.allclose(P.pose_to_matrix(P.interpolate(a, b, 0.0)), P.pose_to_matrix(a), atol=1e-8)
    assert np.allclose(P.pose_to_matrix(P.interpolate(a, b, 1.0)), P.pose_to_matrix(b), atol=1e-8)
    total = np.linalg.norm(P.orientation_error(a, b))
    part = np.linalg.norm(P.orientation_error(a, P.interpolate(a, b, t)))
    assert part <= total * t + 1e-7


def test_rotvec_angle_is_canonical():
    r = P.matrix_to_rotvec(P.rotvec_to_matrix(np.array([0.0, 0.0, 1.5 * np.pi])))
    assert np.isclose(np.linalg.norm(r), 0.5 * np.pi)
