"""``selfvla bench bus --remote``: observation -> chunk through a two-host cell, beside openpi's own
websocket transport over the same link, in the same run.

The robot host and the GPU host are two network namespaces joined by a veth pair on this machine
(selfvla/netns.py; root only), the cell linked by mutual TLS with the router's access control as
`selfvla up --host robot | gpu` sets it up. The planner on the GPU host is the ``zero`` backend (it
answers at once), so the bridge's own observation -> chunk figure (its status) is the round trip of the
cell's bus across the link: the bridge's encoding and publishing of both images, the router, TLS, the
policy service's decoding and answer. openpi's client and server (``.venv-openpi``) then do their round
trip between the same two namespaces with a payload of the same size.
"""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from schemas.errors import SelfVlaError
from selfvla import netns
from selfvla.bench_loop import OBS_HZ, openpi_python

OPENPI_PORT = 8765


def _measure_in_robot_host(config: str, seconds: float) -> dict:
    """Run on the robot host: a planner phase for ``seconds``, then the bridge's obs -> chunk figures."""
    from schemas.messages import ControlReply, ControlRequest, ServiceStatus, StatusQuery
    from selfvla.bus_client import query, tool_session
    from selfvla.ctl import start_episode
    from services.common.config import load_config

    cell = load_config(config)
    with tool_session(cell) as session:
        reply = start_episode(session, cell, "ram", seed=3, wait_ready_s=60.0)
        if not reply.ok:
            raise SelfVlaError(f"episode refused: {reply.message}")
        time.sleep(seconds)
        extra = query(session, cell.keys.service_status("robot_bridge"), StatusQuery(), ServiceStatus, 5.0).extra
        query(session, cell.keys.supervisor_ctl, ControlRequest(command="abort"), ControlReply, 5.0)
    return {"obs_to_chunk_ms": extra["obs_to_chunk_ms"], "obs_seq": extra["obs_seq"]}


def bench_remote(seconds: float = 20.0, trips: int = 1000) -> dict:
    reason = netns.why_not()
    if reason is not None:
        raise SelfVlaError(f"bench bus --remote makes two hosts of network namespaces: {reason}")
    overrides = {"services": {"robot_bridge": {"pacing": "realtime"},
                              "planner": {"backend": "zero", "runtime": {"execute_steps": 1}},  # asked at 10 Hz
                              "supervisor": {"planner_backend": "zero", "planner_time_limit_s": seconds + 60}}}
    openpi = openpi_python()
    script = Path(__file__).with_name("openpi_transport.py")
    with tempfile.TemporaryDirectory(prefix="selfvla-remote-") as tmp, netns.two_hosts("b") as (robot, gpu):
        cell = netns.TwoHostCell(Path(tmp), robot, gpu, cell="benchremote", overrides=overrides)
        try:
            print("bench bus --remote: bringing up the robot host and the GPU host", file=sys.stderr, flush=True)
            cell.up_both()
            print(f"bench bus --remote: the zero planner across the link for {seconds:.0f} s", file=sys.stderr,
                  flush=True)
            done = cell.run(robot, "-m", "selfvla.bench_remote", "--inside", str(cell.robot_config), str(seconds),
                            timeout=seconds + 180)
            if done.returncode != 0:
                raise SelfVlaError(f"the measurement on the robot host failed: {done.stderr[-1500:]}")
            bus = json.loads(done.stdout.strip().splitlines()[-1])
        finally:
            cell.down()
        print("bench bus --remote: openpi's websocket transport over the same link", file=sys.stderr, flush=True)
        server = subprocess.Popen(gpu.command(str(openpi), str(script), "--serve", str(OPENPI_PORT),
                                              "--host", gpu.address),
                                  stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        openpi_ms: dict[str, dict] = {}
        # back to back, and paced like the cell's observations (selfvla/bench_loop.py says why both)
        yardsticks = (("openpi_websocket_round_trip_ms", "p99_ratio", trips, 0.0),
                      ("openpi_websocket_round_trip_paced_ms", "p99_ratio_paced", 300, 1.0 / OBS_HZ))
        try:
            for name, _ratio, n, period in yardsticks:
                ref = subprocess.run(robot.command(str(openpi), str(script), "--connect", str(OPENPI_PORT), "--host",
                                                   gpu.address, "--trips", str(n), "--period-s", str(period)),
                                     capture_output=True, text=True, timeout=600)
                if ref.returncode != 0:
                    raise SelfVlaError(f"openpi's transport failed: {ref.stderr[-1500:]}")
                openpi_ms[name] = json.loads(ref.stdout.strip().splitlines()[-1])
        finally:
            server.terminate()
            server.wait(timeout=10)
    zero = bus["obs_to_chunk_ms"]
    ratios = {ratio: round(zero["p99"] / openpi_ms[name]["p99"], 2) for name, ratio, _n, _p in yardsticks if zero}
    return {"link": "veth between two network namespaces, mutual TLS, router access control",
            "two_host_obs_to_chunk_ms": zero, **openpi_ms, **ratios}


if __name__ == "__main__":
    if len(sys.argv) == 4 and sys.argv[1] == "--inside":
        print(json.dumps(_measure_in_robot_host(sys.argv[2], float(sys.argv[3]))))
        sys.exit(0)
    sys.exit("python -m selfvla.bench_remote is run by `selfvla bench bus --remote`")
