"""``selfvla demo``: bring the simulated cell up, show it working, bring it down."""

from __future__ import annotations

import json

from selfvla.bus_client import cell_status, tool_session
from selfvla.ctl import _print_status
from selfvla.procman import CellProcesses
from services.common.config import load_config


def run_demo(args) -> int:
    procs = CellProcesses.for_profile("sim", args.config)
    procs.up()
    try:
        cell = load_config(procs.config)
        with tool_session(cell) as session:
            status = cell_status(session, cell)
        print(json.dumps(status)) if args.json else _print_status(status)
        return 0 if status["ok"] else 1
    finally:
        procs.down()
