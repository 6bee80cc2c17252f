# Single-host simulated cell: every process on this machine, Zenoh on loopback only.
cell: cell0
profile: sim
zenoh:
  endpoint: tcp/127.0.0.1:7447
  service_file: ../zenoh/single-host-peer.json5
  router_file: ../zenoh/single-host-router.json5
  tool_file: ../zenoh/tool-client.json5
services:
  robot_bridge:
    backend: sim
  supervisor:
    mode_period_s: 0.5
