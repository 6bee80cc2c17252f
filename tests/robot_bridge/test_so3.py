"""The hot-path quaternion helpers agree with geometry.pose."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from geometry import pose as P
from services.robot_bridge.motion import _so3

rotvecs = st.tuples(*[st.floats(-3.0, 3.0)] * 3).map(np.array)


@given(rotvecs)
@settings(max_examples=200, deadline=None)
def test_exp_and_log_match_pose(r):
    q = _so3.exp(*r)
    assert np.allclose(q, P.rotvec_to_quat(r), atol=1e-12)
    assert np.allclose(P.rotvec_to_matrix(_so3.log(q)), P.rotvec_to_matrix(r), atol=1e-9)


@given(rotvecs, rotvecs, rotvecs)
@settings(max_examples=200, deadline=None)
def test_mul_and_rotate_match_matrices(a, b, v):
    ab = _so3.log(_so3.mul(_so3.exp(*a), _so3.exp(*b)))
    assert np.allclose(P.rotvec_to_matrix(ab), P.rotvec_to_matrix(a) @ P.rotvec_to_matrix(b), atol=1e-9)
    assert np.allclose(_so3.rotate(_so3.exp(*a), tuple(v)), P.rotvec_to_matrix(a) @ v, atol=1e-9)
