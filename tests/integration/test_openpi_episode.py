"""The planner on `backend: openpi` against `selfvla serve-policy` serving the shipped planner: its chunks
reach the bridge and drive the approach exactly as the same checkpoint does in process (fast pacing does
not depend on how long an answer takes, and both decode the same JPEGs into the same views)."""

import socket
import threading

from selfvla.bench_policy import approach_probe
from selfvla.serve_policy import CompactPolicyServer, serve


def test_the_openpi_backend_against_serve_policy_drives_the_approach_like_the_checkpoint_in_process():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    server, ready, stop = CompactPolicyServer("planner_10hz"), threading.Event(), threading.Event()
    thread = threading.Thread(target=serve, args=(server, "127.0.0.1", port, ready, stop), daemon=True)
    thread.start()
    try:
        assert ready.wait(30)
        remote = approach_probe("planner_10hz", "ram", trials=1, seed=11, progress=False,
                                planner={"backend": "openpi", "openpi": {"port": port}})
    finally:
        stop.set()
        thread.join(timeout=10)
    local = approach_probe("planner_10hz", "ram", trials=1, seed=11, progress=False)
    assert remote["stopped"] == 1 and server.served >= remote["chunks_accepted"] > 0
    assert remote["chunks_accepted"] == local["chunks_accepted"], (remote, local)  # the same approach, chunk by chunk
    assert remote["episodes"][0]["stop_error"] == local["episodes"][0]["stop_error"], (remote, local)
