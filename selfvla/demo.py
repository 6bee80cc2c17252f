"""``selfvla demo``: the main job. Bring the simulated cell up under the process manager, run one
SELF-VLA episode, print its report, bring everything down."""

from __future__ import annotations

import json

from selfvla.bus_client import tool_session
from selfvla.ctl import print_report, report_json, start_episode, wait_for_report
from selfvla.procman import CellProcesses
from services.common.config import default_config_path, load_config, write_derived_config


def demo_overrides(args) -> dict:
    policy = {"backend": args.planner}
    planner = dict(policy, scripted={"stop_offset_mm": args.stop_offset_mm})
    return {"services": {
        "robot_bridge": {"pacing": args.pacing},
        "planner": planner,
        "corrector": dict(policy),
        "supervisor": {"planner_backend": args.planner, "corrector_backend": args.planner, "sim_split": args.split},
    }}


def run_demo(args) -> int:
    base = args.config or default_config_path("sim")
    procs = CellProcesses.for_profile("sim")
    config = write_derived_config(base, demo_overrides(args), procs.run_dir / "demo-cell.yaml")
    procs = CellProcesses.for_profile("sim", str(config))
    if not args.json:
        print(f"bringing the cell up ({args.planner} planner, {args.pacing} pacing) ...")
    procs.up()
    try:
        cell = load_config(config)
        with tool_session(cell) as session:
            options = {"knock_out": "placement"} if args.knock_out else {}
            reply = start_episode(session, cell, args.task, args.mode, args.seed, options)
            if not reply.ok:
                print(json.dumps({"ok": False, "error": reply.message}) if args.json else f"refused: {reply.message}")
                return 1
            report = wait_for_report(session, cell, reply.episode_id, args.timeout)
        print(json.dumps(report_json(report))) if args.json else print_report(report)
        return 0 if report.final_success else 1
    finally:
        procs.down()
