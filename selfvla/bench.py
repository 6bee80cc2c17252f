"""``selfvla bench``: benchmarks that print numbers (they are not timed tests)."""

from __future__ import annotations

import json
import socket
import subprocess
import sys
import time

import numpy as np

from schemas import codec
from schemas.examples import observation, servo_chunk
from schemas.messages import Observation, ServoChunk


def _time_us(fn, repeats: int) -> np.ndarray:
    out = np.empty(repeats)
    for i in range(repeats):
        t0 = time.perf_counter()
        fn()
        out[i] = (time.perf_counter() - t0) * 1e6
    return out


def _summary(samples: np.ndarray, unit: str) -> dict:
    return {"p50": round(float(np.percentile(samples, 50)), 2), "p99": round(float(np.percentile(samples, 99)), 2),
            "mean": round(float(samples.mean()), 2), "unit": unit, "n": int(samples.size)}


def bench_codec(repeats: int = 2000) -> dict:
    obs, chunk = observation(256), servo_chunk(16)
    obs_bytes = codec.encode(obs)
    for _ in range(50):
        codec.decode(codec.encode(chunk), ServoChunk)
    results = {
        "chunk16_encode_decode": _summary(
            _time_us(lambda: codec.decode(codec.encode(chunk), ServoChunk), repeats), "us"),
        "obs_2x256_jpeg_encode_decode": _summary(
            _time_us(lambda: codec.decode(codec.encode(obs), Observation), repeats // 4), "us"),
        "obs_bytes": len(obs_bytes),
        "targets": {"chunk16_us": 100, "obs_us": 1000},
    }
    return results


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _peer(listen: str | None, connect: str | None):
    import zenoh

    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("listen/endpoints", json.dumps([listen] if listen else []))
    conf.insert_json5("connect/endpoints", json.dumps([connect] if connect else []))
    return zenoh.open(conf)


def echo_main(endpoint: str, ping: str, pong: str) -> None:
    """Child process of the bus benchmark: republish every ping as a pong."""
    import zenoh

    session = _peer(None, endpoint)
    pub = session.declare_publisher(pong, congestion_control=zenoh.CongestionControl.BLOCK)
    sub = session.declare_subscriber(ping, zenoh.handlers.FifoChannel(16))
    sys.stdout.write("ready\n")
    sys.stdout.flush()
    while True:
        sample = sub.recv()
        if sample.payload.to_bytes() == b"quit":
            break
        pub.put(sample.payload)
    session.close()


def bench_bus(trips: int = 1000) -> dict:
    import zenoh

    endpoint = f"tcp/127.0.0.1:{_free_port()}"
    ping, pong = "selfvla/bench/ping", "selfvla/bench/pong"
    session = _peer(endpoint, None)
    child = subprocess.Popen([sys.executable, "-m", "selfvla.bench", "echo", endpoint, ping, pong],
                             stdout=subprocess.PIPE, text=True)
    try:
        child.stdout.readline()
        pub = session.declare_publisher(ping, congestion_control=zenoh.CongestionControl.BLOCK)
        sub = session.declare_subscriber(pong, zenoh.handlers.FifoChannel(16))
        payload = codec.encode(observation(256))
        deadline = time.monotonic() + 10
        while sub.try_recv() is None and time.monotonic() < deadline:  # until the route is up
            pub.put(payload)
            time.sleep(0.05)
        while sub.try_recv() is not None:
            pass
        samples = np.empty(trips)
        for i in range(trips):
            t0 = time.perf_counter()
            pub.put(payload)
            reply = sub.recv()
            codec.decode(reply.payload.to_bytes(), Observation)
            samples[i] = (time.perf_counter() - t0) * 1e3
        pub.put(b"quit")
    finally:
        try:
            child.wait(timeout=5)
        except subprocess.TimeoutExpired:
            child.kill()
        session.close()
    return {"round_trip_obs": _summary(samples, "ms"), "payload_bytes": len(payload),
            "target_p99_ms": 2.0}


if __name__ == "__main__":
    if sys.argv[1] == "echo":
        echo_main(*sys.argv[2:5])
