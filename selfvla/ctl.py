"""``selfvla-ctl``: the supervisor control CLI (also ``selfvla ctl ...``)."""

from __future__ import annotations

import argparse
import json
import sys
import time

from schemas.messages import KNOCK_OUT_PHASES, ControlReply, ControlRequest, EpisodeOptions, EpisodeReport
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
    run.add_argument("--knock-out", action="store_true",
                     help="simulation: a failure of the carry drawn from the episode's seed (as `selfvla eval "
                          "--knock-out`)")
    run.add_argument("--knock-out-phase", choices=KNOCK_OUT_PHASES, default="any",
                     help="with --knock-out: the carry's phase of the drawn failure; placement: the fixed push "
                          "out past the fingertips 10 cm into the transport")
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
    bridge = status["services"].get("robot_bridge", {}).get("extra") or {}
    if bridge:
        fault = f" FAULT={bridge['fault']!r}" if bridge.get("fault") else ""
        print(f"  robot: backend={bridge.get('backend')} pacing={bridge.get('pacing')} "
              f"motion={bridge.get('motion')}{fault}")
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
            if args.command == "run":
                return _run_episode(session, cell, args)
            request = ControlRequest(command=args.command)
            reply = query(session, cell.keys.supervisor_ctl, request, ControlReply, 5.0)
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


def wait_for_report(session, cell, episode_id: str, timeout_s: float, poll_timeout_s: float = 5.0,
                    unreachable_s: float = 30.0) -> EpisodeReport:
    """Poll the supervisor until the episode's report is there. A status query it does not answer (busy
    in a blocking request, restarting under the process manager: it keeps its reports) is asked again;
    only ``unreachable_s`` without an answer gives up."""
    deadline = time.monotonic() + timeout_s
    answered = time.monotonic()
    while time.monotonic() < deadline:
        try:
            status = query(session, cell.keys.supervisor_ctl, ControlRequest(command="status"), ControlReply,
                           poll_timeout_s)
        except CellUnreachable as exc:
            if time.monotonic() - answered > unreachable_s:
                raise CellUnreachable(f"episode {episode_id}: the supervisor did not answer for "
                                      f"{unreachable_s:.0f} s ({exc})") from None
            time.sleep(0.25)
            continue
        answered = time.monotonic()
        if status.report is not None and status.report.episode_id == episode_id:
            return status.report
        time.sleep(0.25)
    raise CellUnreachable(f"episode {episode_id} did not report within {timeout_s:.0f} s")


def start_episode(session, cell, task: str, mode: str = "selfvla", seed: int | None = None,
                  options: EpisodeOptions | dict | None = None, wait_ready_s: float = 0.0) -> ControlReply:
    """Ask the supervisor to run an episode. With ``wait_ready_s``, a refusal that passes by itself
    (services that have not declared their liveliness yet, an arm still stopping from the episode
    before) is asked again until then."""
    request = ControlRequest(command="run", task=task, mode=mode, seed=seed, options=options or {})
    deadline = time.monotonic() + wait_ready_s
    while True:
        reply = query(session, cell.keys.supervisor_ctl, request, ControlReply, 15.0)
        transient = reply.message.startswith("services not alive") or "arm is moving" in reply.message
        if reply.ok or not transient or time.monotonic() > deadline:
            return reply
        time.sleep(0.1)


def run_options(args: argparse.Namespace) -> dict:
    """The episode options of `selfvla-ctl run`: the drawn carry failure of --knock-out [--knock-out-phase]."""
    return {"knock_out": args.knock_out_phase} if args.knock_out else {}


def _run_episode(session, cell, args) -> int:
    options = run_options(args)
    reply = start_episode(session, cell, args.task, args.mode, args.seed, options)
    if not reply.ok:
        print(reply.model_dump_json() if args.json else f"refused: {reply.message}")
        return 1
    report = wait_for_report(session, cell, reply.episode_id, args.timeout)
    if args.json:
        print(json.dumps(report_json(report)))
    else:
        print_report(report)
    return 0 if report.final_success else 1


def report_json(report: EpisodeReport) -> dict:
    return report.model_dump(mode="json")


def print_report(report: EpisodeReport) -> None:
    mark = {True: "yes", False: "no"}
    print(f"episode {report.episode_id}: {report.task} ({report.mode}), planner={report.planner} "
          f"corrector={report.corrector or '-'} seed={report.seed}")
    print(f"  approaching: {mark[report.approaching]}  disassembly: {mark[report.disassembly]}  "
          f"final success: {mark[report.final_success]}  ({report.duration_s:.1f} s)")
    for e in report.timeline:
        end = f"{e.t_end:7.2f}" if e.t_end is not None else "      -"
        print(f"    {e.mode.value:<10} {e.t_start:7.2f} .. {end}  {e.note}")
    print(f"  ended because: {report.ended_because}")


def main(argv: list[str] | None = None) -> int:
    return run_command(build_parser().parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
