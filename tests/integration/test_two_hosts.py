"""The two-host cell as a lab runs it: the robot host and the GPU host are two network namespaces joined by
a veth pair, each brought up with `selfvla up --host robot | gpu --foreground`, linked by mutual TLS with
the router's access control (README, "Two hosts"). Root only; skipped with the reason elsewhere."""

from __future__ import annotations

import json
import time
from pathlib import Path

import pytest

from selfvla import netns
from selfvla.two_host import CONTROL_LEASE_MS
from services.common.config import load_config
from services.robot_bridge.core import CoreConfig

pytestmark = [pytest.mark.xdist_group("two_hosts"),
              pytest.mark.skipif(netns.why_not() is not None, reason=f"two hosts: {netns.why_not()}")]



@pytest.fixture(scope="module")
def cell(tmp_path_factory):
    with netns.two_hosts() as (robot, gpu):
        two = netns.TwoHostCell(tmp_path_factory.mktemp("two-hosts"), robot, gpu)
        try:
            two.up_both()
            yield two
        finally:
            two.down()


def test_an_episode_runs_across_the_link_and_both_hosts_see_the_whole_cell(cell):
    for host, config, endpoint in ((cell.robot, cell.robot_config, "tcp/127.0.0.1:7447"),
                                   (cell.gpu, cell.gpu_config, cell.endpoint)):
        status = cell.ctl(host, config, "status")  # the GPU host's tools present the tool certificate
        assert status["ok"] and status["endpoint"] == endpoint, status
    report = cell.ctl(cell.robot, cell.robot_config, "run", "--task", "ram", "--seed", "3")
    assert report["final_success"], report
    gpu_config = load_config(cell.gpu_config)
    assert gpu_config.zenoh.tls.identity == "gpu" and gpu_config.zenoh.lease_ms == CONTROL_LEASE_MS


def test_only_the_gpu_identity_gets_a_servo_chunk_to_the_bridge(cell):
    def forge(*cert: str) -> dict:
        done = cell.run(cell.gpu, "-m", "tests.integration.two_host_probe", "forge", "--config", str(cell.gpu_config),
                        "--endpoint", cell.endpoint, "--ca", str(cell.certs / "ca.pem"), *cert, timeout=60)
        return json.loads(done.stdout.strip().splitlines()[-1])

    def refused() -> int:
        bridge = cell.ctl(cell.robot, cell.robot_config, "status")["services"]["robot_bridge"]
        return bridge["rejected_by_reason"].get("no_authority", 0)

    def cert_of(directory: Path, name: str) -> tuple[str, ...]:
        return "--cert", str(directory / f"{name}.pem"), "--key", str(directory / f"{name}-key.pem")

    before = refused()
    # A tool's certificate: the link opens (tools read the cell), but its puts on the chunk key are denied.
    assert forge(*cert_of(cell.certs, "tool"))["connected"]
    # No certificate, or one from another CA that says "gpu": the TLS handshake fails.
    assert not forge()["connected"]
    assert not forge(*cert_of(cell.intruder, "gpu"))["connected"]
    assert refused() == before, "a chunk of an unauthorised publisher reached the bridge"
    # The same chunks with the GPU host's certificate reach it (and are refused there: no episode runs),
    # so the probe would have seen them had the router let them through.
    assert forge(*cert_of(cell.certs, "gpu"))["sent"] == 20
    deadline = time.monotonic() + 10.0
    while refused() < before + 20 and time.monotonic() < deadline:
        time.sleep(0.2)
    assert refused() == before + 20
    log = (cell.tmp / "run-robot" / "logs" / "router.log").read_text()
    assert "tls" in log.lower() and ("alert" in log.lower() or "certificate" in log.lower()), log[-2000:]


def test_a_cut_link_stops_the_arm_and_fails_the_episode_and_the_gpu_host_rejoins(cell):
    try:
        done = cell.run(cell.robot, "-m", "tests.integration.two_host_probe", "cut", "--config",
                        str(cell.robot_config), "--cut-netns", cell.gpu.netns, "--cut-device", cell.gpu.device,
                        timeout=180)
        assert done.stdout.strip(), done.stderr[-3000:]
        result = json.loads(done.stdout.strip().splitlines()[-1])
    finally:
        netns.set_link(cell.gpu, up=True)
    assert result["servoing"] and result["mode_at_cut"] == "planner" and result["speed_at_cut"] > 0.05, result
    # No chunk crosses the link any more: the rest of the last one runs out, then the bridge's watchdog stops
    # the arm, on the robot clock. The scripted planner's chunks are 4 steps at 10 Hz.
    core = CoreConfig()
    assert result["rest_after_cut_robot_s"] is not None, result
    assert result["rest_after_cut_robot_s"] <= 0.4 + core.watchdog_s + 0.2, result
    # The lease closes the silent link, the liveliness of both policies goes, the supervisor fails the episode
    # on whichever it sees gone first.
    assert result["planner_lost_after_cut_s"] is not None, result
    assert result["planner_lost_after_cut_s"] <= 3 * CONTROL_LEASE_MS / 1000, result
    assert result["ended_because"] in ("service missing: planner", "service missing: corrector"), result
    assert not result["final_success"]
    # The robot host's own traffic goes on through the router while the dead links close: the robot state
    # keeps coming (100 Hz). A router short of RX workers stopped reading every link for the 10 s of the
    # dead links' SO_LINGER (services/common/router.py).
    assert result["longest_state_gap_after_cut_s"] < 2.0, result
    print("cut:", result)  # the figures (-s shows them)
    # The link back: the GPU host's clients reconnect by themselves, and the next episode runs.
    deadline = time.monotonic() + 60.0
    while not cell.ctl(cell.robot, cell.robot_config, "status")["ok"]:
        assert time.monotonic() < deadline, "the GPU host's services did not come back"
        time.sleep(1.0)
    report = cell.ctl(cell.robot, cell.robot_config, "run", "--task", "ram", "--seed", "4")
    assert report["final_success"], report
