"""``selfvla-ctl``: the supervisor control CLI (also ``selfvla ctl ...``)."""

from __future__ import annotations

import argparse
import json
import sys

from schemas.messages import ControlReply, ControlRequest
from selfvla.bus_client import CellUnreachable, cell_status, query, tool_session
from services.common.config import load_config


def build_parser(parser: argparse.ArgumentParser | None = None) -> argparse.ArgumentParser:
    parser = parser or argparse.ArgumentParser(prog="selfvla-ctl", description=__doc__)
    parser.add_argument("--config", help="cell config file (default: deploy/config/sim.yaml)")
    sub = parser.add_subparsers(dest="command", required=True)
    status = sub.add_parser("status", help="services alive, counters, mode")
    status.add_argument("--json", action="store_true")
    run = sub.add_parser("run", help="run one episode and wait for its report")
    run.add_argument("--task", choices=["cpu", "ram"], required=True)
    run.add_argument("--mode", choices=["selfvla", "e2e"], default="selfvla")
    run.add_argument("--seed", type=int)
    run.add_argument("--json", action="store_true")
    run.add_argument("--timeout", type=float, default=600.0, help="seconds to wait for the report")
    for name, text in (("abort", "controlled stop, episode failed"),
                       ("estop", "immediate stop; motion refused until reset"), ("reset", "leave estop")):
        p = sub.add_parser(name, help=text)
        p.add_argument("--json", action="store_true")
    return parser


def _print_status(status: dict) -> None:
    print(f"cell {status['cell']} at {status['endpoint']}")
    for name, e in status["services"].items():
        state = "alive" if e["alive"] else "DEAD"
        counters = f"received={e['received']} rejected={e['rejected']}" if e["alive"] else ""
        err = f" last_error={e['last_error']!r}" if e.get("last_error") else ""
        print(f"  {name:<13} {state:<6} {counters}{err}")
    sup = status["services"].get("supervisor", {}).get("extra") or {}
    if sup:
        print(f"  mode={sup.get('mode')} epoch={sup.get('epoch')}")
    if status["missing"]:
        print(f"missing: {', '.join(status['missing'])}")


def run_command(args: argparse.Namespace) -> int:
    cell = load_config(args.config)
    try:
        with tool_session(cell) as session:
            if args.command == "status":
                status = cell_status(session, cell)
                print(json.dumps(status)) if args.json else _print_status(status)
                return 0 if status["ok"] else 1
            request = ControlRequest(command=args.command, task=getattr(args, "task", None),
                                     mode=getattr(args, "mode", "selfvla"), seed=getattr(args, "seed", None))
            timeout = getattr(args, "timeout", 5.0)
            reply = query(session, cell.keys.supervisor_ctl, request, ControlReply, timeout)
    except CellUnreachable as exc:
        print(json.dumps({"ok": False, "error": str(exc)}) if getattr(args, "json", False) else f"error: {exc}",
              file=sys.stdout if getattr(args, "json", False) else sys.stderr)
        return 2
    if args.json:
        print(reply.model_dump_json())
    else:
        print(("ok: " if reply.ok else "refused: ") + reply.message)
        if reply.report is not None:
            print(reply.report.model_dump_json(indent=2))
    return 0 if reply.ok else 1


def main(argv: list[str] | None = None) -> int:
    return run_command(build_parser().parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
