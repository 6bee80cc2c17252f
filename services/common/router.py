"""The cell's Zenoh router: a Python session in router mode (no zenohd binary needed).

On a single host it is the one fixed loopback endpoint where services, the control CLI and a user's
own tools meet; on a multi-host cell it runs on the robot host and every service is its client.
"""

from __future__ import annotations

import argparse
import logging
import os
import sys

import zenoh

from services.common.config import load_config
from services.common.lifetime import die_with_parent, stop_on_signals, wait_for_stop
from services.common.logs import log_event, setup_logging
from services.common.session import zenoh_config

# Zenoh closes a link whose lease ran out on a worker of its RX runtime (2 threads by default), and its
# TCP and TLS links set SO_LINGER to 10 s (compiled in): a dead link with data still queued blocks that
# worker in close(2) for 10 s. The GPU host's two clients die together when their link is cut, so both
# workers blocked and the router read nothing from any link, the robot host's own included, for 10 s.
# Enough workers that the dead links of every remote client can linger while the others run.
ROUTER_RUNTIME = "(rx: (worker_threads: 8))"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m services.common.router")
    parser.add_argument("--config", help="cell config file (YAML)")
    args = parser.parse_args(argv)
    log = setup_logging("router")
    if os.environ.get("SUPERVISOR_ENABLED"):  # run by supervisord: stop with it
        die_with_parent()
    cell = load_config(args.config)
    stop = stop_on_signals()
    # Zenoh's own warnings (a refused TLS handshake, a closed link) go to this log too: RUST_LOG overrides.
    zenoh.init_log_from_env_or("warn")
    os.environ.setdefault("ZENOH_RUNTIME", ROUTER_RUNTIME)  # read when the first session starts its runtimes
    session = zenoh.open(zenoh_config(cell, "router"))
    log_event(log, logging.INFO, "router listening", endpoint=cell.zenoh.endpoint, zid=str(session.zid()))
    wait_for_stop(stop)
    session.close()
    log_event(log, logging.INFO, "router stopped")
    return 0


if __name__ == "__main__":
    sys.exit(main())
