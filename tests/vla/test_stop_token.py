import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from vla.stop_token import StopTokenConfig, StopTokenError, decode_chunk, first_stop

gripper_values = st.floats(-5.0, 300.0, allow_nan=False)
chunks = st.lists(st.tuples(*[st.floats(-0.01, 0.01)] * 6, gripper_values), min_size=1, max_size=16).map(
    lambda rows: np.array(rows, dtype=float))


@given(chunks)
def test_steps_before_the_first_stop_are_kept_and_none_after(chunk):
    decoded = decode_chunk(chunk)
    stops = np.flatnonzero(chunk[:, 6] >= 200.0)
    expected = int(stops[0]) if stops.size else None
    assert decoded.stop_index == expected
    assert len(decoded.steps) == (len(chunk) if expected is None else expected)
    assert np.array_equal(decoded.steps[:, :6], chunk[: len(decoded.steps), :6])


@given(chunks)
def test_kept_gripper_values_are_clipped_into_the_unit_interval(chunk):
    decoded = decode_chunk(chunk)
    g = decoded.steps[:, 6]
    assert np.all((0.0 <= g) & (g <= 1.0))
    assert np.allclose(g, np.clip(chunk[: len(g), 6], 0.0, 1.0))


@given(chunks)
def test_the_stop_value_is_the_raw_value_that_crossed(chunk):
    decoded = decode_chunk(chunk)
    if decoded.stopped:
        assert decoded.stop_value == chunk[decoded.stop_index, 6] >= 200.0
    else:
        assert decoded.stop_value is None


@given(st.floats(1.01, 255.0), st.lists(gripper_values, min_size=1, max_size=20))
def test_threshold_is_configurable(threshold, values):
    index = first_stop(np.array(values), StopTokenConfig(threshold))
    assert all(v < threshold for v in values[: index if index is not None else len(values)])
    if index is not None:
        assert values[index] >= threshold


def test_examples():
    chunk = np.zeros((4, 7))
    chunk[:, 6] = [0.3, 1.2, 254.6, 0.0]
    decoded = decode_chunk(chunk)
    assert decoded.stop_index == 2 and decoded.stop_value == pytest.approx(254.6)
    assert decoded.steps[:, 6].tolist() == [0.3, 1.0]
    assert decode_chunk(np.zeros((3, 7))).stop_index is None


@pytest.mark.parametrize("bad", [np.full((2, 7), np.nan), np.zeros((2, 6)), np.zeros(7)])
def test_bad_chunks_and_configs_raise(bad):
    with pytest.raises(StopTokenError):
        decode_chunk(bad)


@pytest.mark.parametrize("threshold", [0.5, 1.0, 300.0])
def test_threshold_must_lie_above_the_gripper_range(threshold):
    with pytest.raises(StopTokenError):
        StopTokenConfig(threshold)
