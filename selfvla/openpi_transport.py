"""The yardstick of `selfvla bench loop`: the round trip of openpi's own websocket transport
(``openpi-client``'s ``WebsocketClientPolicy`` against ``openpi-server``'s ``WebsocketPolicyServer``)
with a policy that computes nothing, on the same machine, with an observation of the same size as the
cell's (two JPEG images and the state).

It runs in a venv of its own (openpi-client pins numpy<2): `selfvla bench loop` creates
``.venv-openpi`` and runs ``python selfvla/openpi_transport.py --jpeg-bytes N N --trips T`` there; it
prints one JSON line. It imports nothing of this project.
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import subprocess
import sys
import time


def serve(port: int, host: str = "127.0.0.1") -> None:
    import numpy as np
    from openpi_server import WebsocketPolicyServer

    class ZeroPolicy:
        def infer(self, obs: dict) -> dict:
            return {"actions": np.zeros((4, 7))}

    WebsocketPolicyServer(ZeroPolicy(), host=host, port=port).serve_forever()


def measure(port: int, jpeg_bytes: list[int], trips: int, host: str = "127.0.0.1", period_s: float = 0.0) -> dict:
    import numpy as np
    from openpi_client.websocket_client_policy import WebsocketClientPolicy

    rng = np.random.default_rng(0)
    obs = {"images": [rng.integers(0, 256, n, dtype=np.uint8).tobytes() for n in jpeg_bytes],
           "state": np.zeros(21), "prompt": "Remove the RAM module and place it in the tray."}
    deadline = time.monotonic() + 30
    while True:  # the server process may still be starting
        try:
            client = WebsocketClientPolicy(host=host, port=port)
            break
        except Exception:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.1)
    for _ in range(50):
        client.infer(obs)  # warm up
    samples = []
    for _ in range(trips):
        if period_s:
            time.sleep(period_s)  # paced like a policy's observations: each trip starts from idle
        t0 = time.perf_counter()
        client.infer(obs)
        samples.append((time.perf_counter() - t0) * 1e3)
    x = np.sort(np.asarray(samples))
    return {"n": len(x), "p50": round(float(np.percentile(x, 50)), 3), "p99": round(float(np.percentile(x, 99)), 3),
            "max": round(float(x[-1]), 3), "payload_bytes": int(sum(jpeg_bytes) + 21 * 8), "period_s": period_s}


def main() -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("--jpeg-bytes", type=int, nargs="+", default=[15000, 15000])
    parser.add_argument("--trips", type=int, default=1000)
    parser.add_argument("--period-s", type=float, default=0.0,
                        help="sleep this long before each trip (0: back to back)")
    parser.add_argument("--serve", type=int, help=argparse.SUPPRESS)
    parser.add_argument("--host", default="127.0.0.1",
                        help="with --serve: the address to listen on; with --connect: the server's address")
    parser.add_argument("--connect", type=int, metavar="PORT",
                        help="measure against a server already running at --host:PORT (another host)")
    args = parser.parse_args()
    if args.serve:
        serve(args.serve, args.host)
        return 0
    if args.connect:
        print(json.dumps(measure(args.connect, args.jpeg_bytes, args.trips, args.host, args.period_s)))
        return 0
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    server = subprocess.Popen([sys.executable, os.path.abspath(__file__), "--serve", str(port)],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        print(json.dumps(measure(port, args.jpeg_bytes, args.trips, period_s=args.period_s)))
    finally:
        server.terminate()
        server.wait(timeout=10)
    return 0


if __name__ == "__main__":
    sys.exit(main())
