import math

import msgpack
import numpy as np
import pytest

from schemas import codec
from schemas import messages as m
from schemas.errors import DecodeError
from schemas.examples import all_examples, servo_chunk

SERVO_VERSION = m.ServoChunk.VERSION


def test_every_model_has_an_example_and_a_unique_schema():
    assert {type(e) for e in all_examples()} == set(m.ALL_MESSAGES)
    assert len({c.SCHEMA for c in m.ALL_MESSAGES}) == len(m.ALL_MESSAGES)


@pytest.mark.parametrize("message", all_examples(), ids=lambda e: e.SCHEMA)
def test_round_trip(message):
    back = codec.decode(codec.encode(message), type(message))
    assert back == message


def _envelope(schema, version, body):
    return msgpack.packb([schema, version, body], use_bin_type=True)


def _chunk_body(**override):
    body = servo_chunk(2).model_dump()
    body.update(override)
    return body


@pytest.mark.parametrize("payload,kind", [
    (b"", "malformed"),
    (b"\xc1\xff\x00garbage", "malformed"),
    (codec.encode(servo_chunk())[:-7], "malformed"),  # truncated
    (msgpack.packb({"a": 1}), "malformed"),
    (_envelope("robot.cmd.teleport", 1, {}), "unknown_schema"),
    (_envelope("robot.cmd.servo", SERVO_VERSION + 1, _chunk_body()), "wrong_version"),
    (_envelope("robot.cmd.servo", SERVO_VERSION, _chunk_body(dt="fast")), "invalid"),
    (_envelope("robot.cmd.servo", SERVO_VERSION, _chunk_body(epoch=-1)), "invalid"),
    (_envelope("robot.cmd.servo", SERVO_VERSION, _chunk_body(steps=[[math.nan, 0, 0, 0, 0, 0, 0]])), "invalid"),
    (_envelope("robot.cmd.servo", SERVO_VERSION, _chunk_body(steps=[[0, math.inf, 0, 0, 0, 0, 0]])), "invalid"),
    (_envelope("robot.cmd.servo", SERVO_VERSION, _chunk_body(steps=[[0.3, 0, 0, 0, 0, 0, 0]])), "invalid"),
    (_envelope("robot.cmd.servo", SERVO_VERSION, _chunk_body(steps=[[0, 0, 0, 0, 0, 0, 7.0]])), "invalid"),
    (_envelope("robot.cmd.servo", SERVO_VERSION, _chunk_body(steps=[[0, 0, 0]])), "invalid"),
    (_envelope("robot.cmd.servo", SERVO_VERSION, _chunk_body(extra_field=1)), "invalid"),
    (codec.encode(m.StatusQuery()), "unexpected_schema"),
])
def test_rejections(payload, kind):
    with pytest.raises(DecodeError) as info:
        codec.decode(payload, m.ServoChunk)
    assert info.value.kind == kind


def test_random_bytes_never_escape_as_other_errors():
    rng = np.random.default_rng(0)
    for _n in range(500):
        payload = rng.integers(0, 256, size=int(rng.integers(0, 200)), dtype=np.uint8).tobytes()
        with pytest.raises(DecodeError):
            codec.decode(payload, m.ServoChunk)


def test_stop_token_is_a_valid_gripper_value():
    chunk = codec.decode(codec.encode(m.ServoChunk(
        source="planner", epoch=1, obs_seq=1, dt=0.1, steps=[[0, 0, 0, 0, 0, 0, m.STOP_TOKEN]])), m.ServoChunk)
    assert chunk.steps[0][6] == 255.0


def test_non_jpeg_image_rejected():
    body = all_examples()[1].model_dump()
    body["jpeg"] = b"\x89PNG...."
    with pytest.raises(DecodeError, match="JPEG"):
        codec.decode(_envelope("robot.camera_image", 1, body))


def test_out_of_range_pose_rejected():
    body = m.PathWaypoint(pose=[0.4, 0, 0.3, 0, 0, 0], speed=0.1, accel=1, blend=0).model_dump()
    body["pose"] = [40.0, 0, 0.3, 0, 0, 0]
    with pytest.raises(DecodeError, match="beyond"):
        codec.decode(_envelope("robot.path_waypoint", 1, body))
