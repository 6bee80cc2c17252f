"""``selfvla``: bring the cell up and down, run the demo, benchmarks and tools."""

from __future__ import annotations

import argparse
import json
import math
import signal
import sys
from pathlib import Path

from schemas.errors import SelfVlaError
from schemas.messages import KNOCK_OUT_PHASES


def _cmd_up(args) -> int:
    from selfvla import two_host
    from selfvla.procman import CellProcesses

    cell = CellProcesses.for_profile(args.profile, args.config, host=args.host)
    certs = Path(args.certs) if args.certs else two_host.default_certs_dir()
    if args.host == "robot":
        listen = args.listen or f"tls/0.0.0.0:{two_host.DEFAULT_TLS_PORT}"
        cell.config = two_host.robot_host_config(cell.config, cell.run_dir, listen, certs)
    elif args.host == "gpu":
        if not args.connect:
            raise SystemExit("selfvla up --host gpu needs --connect tls/<robot host address>:<port>")
        cell.config = two_host.gpu_host_config(cell.config, cell.run_dir, args.connect, certs)
    elif args.listen or args.connect:
        raise SystemExit("--listen and --connect are for a two-host cell (--host robot | gpu)")
    try:
        cell.up(timeout_s=args.timeout, owned=args.foreground)
        print(f"{args.host} up ({args.profile}); logs in {cell.run_dir / 'logs'}", flush=True)
        if args.host != "cell":
            print(f"this host's tools use: --config {cell.config}", flush=True)
        while args.foreground:  # until Ctrl-C (KeyboardInterrupt) or SIGTERM (SystemExit, see main)
            signal.pause()
    finally:
        if args.foreground:
            cell.down()
    return 0


def _cmd_serve_policy(args) -> int:
    from selfvla.serve_policy import CompactPolicyServer, serve

    server = CompactPolicyServer(args.checkpoint, args.threads, args.stop_probability, args.engine)
    print(f"serving {server.path.name} ({server.metadata['role']}, {server.metadata['hz']:g} Hz) over openpi's "
          f"websocket protocol on ws://{args.host}:{args.port}", flush=True)
    try:
        serve(server, args.host, args.port)
    except KeyboardInterrupt:
        pass
    return 0


def _cmd_certs(args) -> int:
    from selfvla import certs, two_host

    directory = Path(args.dir) if args.dir else two_host.default_certs_dir()
    if args.action == "init":
        print(f"CA: {certs.init_ca(directory, force=args.force)}")
    elif args.action == "issue":
        if not args.name:
            raise SystemExit("selfvla certs issue NAME [--host ADDRESS ...]")
        cert, key = certs.issue(directory, args.name, args.host)
        print(f"{args.name}: {cert} (key {key})")
    else:
        print("\n".join(certs.describe(directory)) or f"no certificates in {directory}")
    return 0


def _cmd_down(args) -> int:
    from selfvla.procman import CellProcesses

    CellProcesses.for_profile(config=args.config).down()
    print("cell down")
    return 0


def _cmd_ps(args) -> int:
    from selfvla.procman import CellProcesses

    print(CellProcesses.for_profile(config=args.config).ps())
    return 0


def _cmd_ctl(args) -> int:
    from selfvla import ctl

    return ctl.run_command(args)


def _cmd_demo(args) -> int:
    from selfvla.demo import run_demo

    return run_demo(args)


def _cmd_bench(args) -> int:
    from selfvla import bench

    if args.what == "sim":
        from selfvla import bench_sim

        result = {"speed": bench_sim.speed(), "drop_monitor": bench_sim.drop_latency()}
    elif args.what == "policy" and args.infer_only:
        from selfvla.bench_policy import infer_only

        result = infer_only(args.checkpoint, args.task, args.iterations, args.seed, args.split)
    elif args.what == "policy":
        from selfvla.bench_policy import approach_probe

        result = approach_probe(args.checkpoint, args.task, args.trials, args.seed, args.split,
                                stop_probability=args.stop_probability, execute_steps=args.execute_steps,
                                cells=args.cells)
    elif args.what == "corrector":
        from selfvla.bench_corrector import corrector_probe

        result = corrector_probe(args.task, args.trials, args.seed, args.corrector, args.corrector_checkpoint,
                                 args.planner, hz=args.hz, split=args.split, cells=args.cells,
                                 knock_out=args.knock_out_phase)
    elif args.what == "estop":
        from selfvla.chaos import bench_estop

        result = bench_estop(args.episodes)
    elif args.what == "loop":
        from selfvla.bench_loop import bench_loop

        result = bench_loop(args.episodes)
    elif args.what == "bus" and args.remote:
        from selfvla.bench_remote import bench_remote

        result = bench_remote()
    else:
        result = {"codec": bench.bench_codec, "bus": bench.bench_bus}[args.what]()
    print(json.dumps({args.what: result}, indent=None if args.json else 2))
    return 0


def _cmd_chaos(args) -> int:
    from selfvla.chaos import run_chaos

    result = run_chaos(tuple(args.processes), tuple(args.moments), args.repeats, args.seed, args.out, args.json)
    print(json.dumps(result["summary"], indent=None if args.json else 2))
    return 0


def _cmd_table(args) -> int:
    from selfvla.table import run_table

    return run_table(args)


def _cmd_eval(args) -> int:
    from selfvla.evaluate import run_eval

    return run_eval(args)


def _cmd_train(args) -> int:
    import shlex
    import sys
    from pathlib import Path

    from vla.compact.model import CropConfig, ModelConfig
    from vla.compact.train import TrainConfig, train

    crops = (CropConfig(camera="wrist", center_x=args.wrist_crop[0], center_y=args.wrist_crop[1],
                        size=args.wrist_crop[2]),) if args.wrist_crop else ()
    model = ModelConfig(chunk_steps=args.chunk_steps, image_size=args.image_size, crops=crops,
                        part_head=args.part_weight > 0)
    config = TrainConfig(steps=args.steps, batch_size=args.batch_size, lr=args.lr, seed=args.seed, threads=args.threads,
                         part_weight=args.part_weight)
    from vla.checkpoints import resolve_checkpoint

    init = resolve_checkpoint(args.init) if args.init else None
    result = train(args.role, [Path(d) for d in args.data], Path(args.out), float(args.hz), model, config,
                   command=shlex.join(["selfvla", *sys.argv[1:]]), init=init,
                   part_views=[Path(d) for d in args.part_views] if args.part_views else None)
    print(json.dumps(result, indent=2))
    return 0


def _cmd_skills_record(args) -> int:
    from selfvla.skills_cli import record, record_freedrive

    if args.source == "ur":
        path = record_freedrive(args.task, args.config, args.robot_ip, args.out)
    else:
        path = record(args.task, args.source, args.out, args.seed)
    print(f"wrote {path}")
    return 0


def _cmd_sim_snapshot(args) -> int:
    from services.robot_bridge.sim.snapshot import snapshot

    snapshot(args.task, args.seed, args.out)
    print(f"wrote {args.out} (wrist | side, {args.task}, seed {args.seed})")
    return 0


def _cmd_record(args) -> int:
    from selfvla.record import RecordConfig, record

    fine_angular_speed = None if args.fine_deg_per_s is None else math.radians(args.fine_deg_per_s)
    config = RecordConfig(noise_m=args.noise_mm / 1000.0, noise_rad=math.radians(args.noise_deg),
                          fine_angular_speed=fine_angular_speed, stop_after=args.stop_after,
                          kick_m=args.kick_mm / 1000.0, kick_rad=math.radians(args.kick_deg),
                          kick_probability=args.kick_probability,
                          failure_kind=args.failure_kind, takeover_checkpoint=args.takeover,
                          takeover_after_s=tuple(args.takeover_after_s), obs_hz=args.obs_hz)
    print(json.dumps(record(args.task, args.episodes, args.out, args.placements, args.failure_share, args.seed, config,
                            cell_config=args.config, attach=args.attach, cells=args.cells)))
    return 0


def _cmd_dataset_build(args) -> int:
    from vla.data.cli import build

    print(json.dumps(build(args.raw, args.out, args.hz, args.kinds), indent=2))
    return 0


def _cmd_dataset_part_views(args) -> int:
    from vla.data.part_views import record_part_views

    print(json.dumps(record_part_views(args.task, args.scenes, args.out, args.seed, args.poses), indent=2))
    return 0


def _cmd_dataset_export(args) -> int:
    from vla.data.cli import export

    print(json.dumps(export(args.data, args.format, args.out), indent=2))
    return 0


def _add_data_commands(sub) -> None:
    rec = sub.add_parser("record", help="record scripted demonstrations in the simulated cell (30 Hz, both cameras)")
    rec.add_argument("--task", choices=["cpu", "ram"], required=True)
    rec.add_argument("--episodes", type=int, required=True, help="episodes 0..N-1 (existing ones are kept)")
    rec.add_argument("--out", required=True, help="recording directory (rerun to resume)")
    rec.add_argument("--placements", choices=["paper8", "random"], default="paper8",
                     help="paper8: the 8 fixed placements; random: the training distribution (never test)")
    rec.add_argument("--failure-share", type=float, default=0.2, help="share of episodes with an induced grasp failure")
    rec.add_argument("--failure-kind", choices=["pickup", "transport", "carry", "mixed"], default="pickup",
                     help="pickup: the grasp fails as the part leaves its seat; transport: the part is knocked out "
                          "of the fingers in the transport and falls onto the board; carry: a failure of the carry "
                          "drawn as `selfvla eval --knock-out` draws it; mixed: pickup and transport in turn")
    rec.add_argument("--seed", type=int, default=0)
    rec.add_argument("--noise-mm", type=float, default=0.0,
                     help="operator's DART-style execution noise, per-step std (mm), fading near the target")
    rec.add_argument("--noise-deg", type=float, default=0.0,
                     help="operator's yaw noise, per-step std (deg), fading near the target like --noise-mm")
    rec.add_argument("--fine-deg-per-s", type=float, default=None,
                     help="operator's angular speed in the last 2 cm (deg/s; default: its full angular speed)")
    rec.add_argument("--kick-mm", type=float, default=0.0,
                     help="operator's occasional sideways kick near the target (mm), corrected afterwards")
    rec.add_argument("--kick-deg", type=float, default=0.0, help="yaw part of a kick (deg)")
    rec.add_argument("--kick-probability", type=float, default=0.0,
                     help="chance of a kick per inference within 2 cm of the target (at most 2 per approach)")
    rec.add_argument("--stop-after", choices=["end", "approach", "correction"], default="end",
                     help="end the episode at the planner's (approach) or the corrector's (correction) stop token")
    rec.add_argument("--takeover", metavar="CHECKPOINT",
                     help="a learned planner (or corrector: the checkpoint's role) drives each approach (each "
                          "correction) first; the operator takes over at its stop token or after "
                          "--takeover-after-s, and only the operator's part is recorded (HG-DAgger)")
    rec.add_argument("--takeover-after-s", type=float, nargs=2, default=(2.0, 12.0), metavar=("MIN", "MAX"),
                     help="range of the takeover time when the learned policy has not stopped (s)")
    rec.add_argument("--resume", action="store_true", help="continue an interrupted run (also the default)")
    rec.add_argument("--config", help="cell config the in-process cell is made from (default: the built-in one)")
    rec.add_argument("--attach", metavar="CELL_CONFIG",
                     help="record from a running cell (its config) instead of bringing one up in this process")
    rec.add_argument("--cells", type=int, default=1, help="record on N independent in-process cells, one process each")
    rec.add_argument("--obs-hz", type=float, default=None,
                     help="the bridge's observation rate while recording (default: the cell's, 30 Hz); "
                          "10 for a recording only 10 Hz datasets are built from (a third of the rendering)")
    rec.set_defaults(fn=_cmd_record)
    ds = sub.add_parser("dataset", help="build and export datasets").add_subparsers(dest="dataset_cmd", required=True)
    b = ds.add_parser("build", help="planner / corrector / e2e datasets at 30 and 10 Hz from recordings")
    b.add_argument("--raw", nargs="+", required=True, help="one or more recording directories")
    b.add_argument("--out", required=True)
    b.add_argument("--hz", type=int, nargs="+", choices=[30, 10], help="rates to build (default both)")
    b.add_argument("--kinds", nargs="+", choices=["planner", "corrector", "e2e"],
                   help="datasets to build (default all)")
    b.set_defaults(fn=_cmd_dataset_build)
    pv = ds.add_parser("part-views", help="frames of the part lying where physics put it, the arm at drawn poses "
                       "around it, for the part head (simulation ground truth, no actions)")
    pv.add_argument("--task", choices=["cpu", "ram"], required=True)
    pv.add_argument("--scenes", type=int, required=True, help="scenes 0..N-1, one episode each (existing ones kept)")
    pv.add_argument("--poses", type=int, default=6, help="arm poses (frames) per scene")
    pv.add_argument("--seed", type=int, default=0)
    pv.add_argument("--out", required=True)
    pv.set_defaults(fn=_cmd_dataset_part_views)
    e = ds.add_parser("export", help="export a built dataset to the LeRobot format, or to RLDS (OpenVLA/OFT)")
    e.add_argument("--data", required=True, help="a built dataset directory, e.g. OUT/planner_30hz")
    e.add_argument("--format", choices=["lerobot-v2.1", "lerobot-v3.0", "rlds"], required=True,
                   help="rlds: TFDS written by tensorflow-datasets in .venv-rlds (made on first use)")
    e.add_argument("--out", required=True)
    e.set_defaults(fn=_cmd_dataset_export)


def _policy_arguments(p: argparse.ArgumentParser) -> None:
    """What `demo` and `eval` share: the policies, the cell they run on, the episode options."""
    p.add_argument("--planner", choices=["torch", "scripted"], default="torch",
                   help="policy backend of the planner and the corrector (torch: the shipped learned checkpoints; "
                        "scripted: the privileged operator, an upper bound)")
    p.add_argument("--hz", type=int, choices=[10, 30], default=10, help="policy rate (picks the checkpoints)")
    p.add_argument("--planner-checkpoint",
                   help="torch: another planner checkpoint (file or shipped name, e.g. planner_paper8_10hz)")
    p.add_argument("--split", choices=["paper8", "train", "test"], default="test",
                   help="placement distribution (test: held out)")
    p.add_argument("--stop-offset-mm", type=float, default=0.0,
                   help="scripted planner stops this far from the pre-grasp pose (tolerance studies)")
    p.add_argument("--knock-out", action="store_true",
                   help="a failure of the carry in every episode (the corrector's recovery): a push of drawn "
                        "direction, speed, stroke and force, or a slip in the lift, at a drawn moment, from the "
                        "episode's seed (services/common/carry_failure.py)")
    p.add_argument("--knock-out-phase", choices=KNOCK_OUT_PHASES, default="any",
                   help="with --knock-out: the carry's phase of the drawn failure; placement: the fixed push out "
                        "past the fingertips 10 cm into the transport (tests, latency benchmarks)")
    p.add_argument("--pacing", choices=["fast", "realtime"], default="fast")
    p.add_argument("--timeout", type=float, default=900.0, help="seconds to wait for each report")
    p.add_argument("--config", help="base cell config (default deploy/config/sim.yaml)")


def build_parser() -> argparse.ArgumentParser:
    from selfvla import ctl

    parser = argparse.ArgumentParser(prog="selfvla", description=__doc__)
    sub = parser.add_subparsers(dest="cmd", required=True)
    up = sub.add_parser("up", help="start every service under supervisord and wait until all are alive")
    up.add_argument("--profile", choices=["sim", "ur"], default="sim")
    up.add_argument("--config", help="cell config file (overrides the profile's)")
    up.add_argument("--timeout", type=float, default=60.0)
    up.add_argument("--host", choices=["cell", "robot", "gpu"], default="cell",
                    help="cell: every program on this host; robot: router, bridge, skills, supervisor; gpu: the "
                         "planner and corrector, clients of the robot host (README, Two hosts)")
    up.add_argument("--listen", help="--host robot: the router's TLS endpoint on the cell network "
                    "(default tls/0.0.0.0:7448)")
    up.add_argument("--connect", help="--host gpu: the robot host's TLS endpoint, e.g. tls/10.0.0.2:7448")
    up.add_argument("--certs", help="directory of the cell's CA and certificates (default ./certs)")
    up.add_argument("--foreground", action="store_true",
                    help="stay in the foreground and bring the cell down on Ctrl-C or SIGTERM, or with this "
                         "command however it dies (for a systemd unit, a container or a test)")
    up.set_defaults(fn=_cmd_up)
    sp = sub.add_parser("serve-policy", help="serve a compact VLA checkpoint over openpi's websocket protocol "
                        "(for the openpi backend, or any openpi client)")
    sp.add_argument("--checkpoint", required=True, help="checkpoint file or shipped name, e.g. planner_10hz")
    sp.add_argument("--host", default="127.0.0.1", help="address to listen on (0.0.0.0: every interface)")
    sp.add_argument("--port", type=int, default=8000)
    sp.add_argument("--threads", type=int, default=1)
    sp.add_argument("--stop-probability", type=float, default=0.5)
    sp.add_argument("--engine", choices=["onnxruntime", "torch"], default="onnxruntime")
    sp.set_defaults(fn=_cmd_serve_policy)
    certs = sub.add_parser("certs", help="the certificates of a two-host cell: a CA and one per identity")
    certs.add_argument("action", choices=["init", "issue", "list"])
    certs.add_argument("name", nargs="?", help="issue: the identity (robot, gpu or tool), its common name")
    certs.add_argument("--host", action="append", default=[],
                       help="issue: an address or host name the identity is reached at (repeat; the robot "
                            "host's router needs the address the GPU host connects to)")
    certs.add_argument("--dir", help="where the certificates live (default ./certs)")
    certs.add_argument("--force", action="store_true", help="init: replace an existing CA")
    certs.set_defaults(fn=_cmd_certs)
    for name, fn, text in (("down", _cmd_down, "stop every service and supervisord"),
                           ("ps", _cmd_ps, "list the cell's processes")):
        p = sub.add_parser(name, help=text)
        p.add_argument("--config")
        p.set_defaults(fn=fn)
    ctl_parser = sub.add_parser("ctl", help="the control CLI (same as selfvla-ctl)")
    ctl.build_parser(ctl_parser)
    ctl_parser.set_defaults(fn=_cmd_ctl)
    demo = sub.add_parser("demo", help="the main job: bring the cell up, run one episode, bring it down")
    demo.add_argument("--task", choices=["cpu", "ram"], default="cpu")
    demo.add_argument("--mode", choices=["selfvla", "e2e"], default="selfvla")
    demo.add_argument("--seed", type=int, default=0, help="placement seed")
    _policy_arguments(demo)
    demo.add_argument("--json", action="store_true")
    demo.set_defaults(fn=_cmd_demo)
    ev = sub.add_parser("eval", help="run N episodes on held-out placements and count the stages")
    ev.add_argument("--task", choices=["cpu", "ram"], required=True)
    ev.add_argument("--mode", choices=["selfvla", "e2e"], default="selfvla")
    ev.add_argument("--trials", type=int, default=20)
    ev.add_argument("--seed", type=int, default=0, help="draws the trials' placement seeds")
    ev.add_argument("--cells", type=int, default=1,
                    help="run N independent cells (one supervisord process group each) and deal the trials out")
    _policy_arguments(ev)
    ev.add_argument("--out", help="the evaluation's directory (default runs/eval-<time>/)")
    ev.add_argument("--resume", action="store_true",
                    help="finish the evaluation in --out: run only the trials that have no episode file")
    ev.add_argument("--videos", type=int, default=3,
                    help="successes to film (the first N; every failure is filmed); -1: no videos")
    ev.add_argument("--json", action="store_true")
    ev.set_defaults(fn=_cmd_eval)
    tb = sub.add_parser("table", help="the paper's Table I in simulation: {cpu, ram} x {selfvla, e2e} x {10, 30 Hz}, "
                        "the same held-out placements in every column; table.md, success.png, every episode")
    tb.add_argument("--trials", type=int, default=20, help="episodes per column")
    tb.add_argument("--seed", type=int, default=0, help="draws the placement seeds (the same in every column)")
    tb.add_argument("--cells", type=int, default=1, help="independent cells per rate, each taking the next episode")
    tb.add_argument("--out", help="the table's directory (default runs/table-<time>/)")
    tb.add_argument("--resume", action="store_true", help="finish the table in --out without re-running episodes")
    tb.add_argument("--tasks", nargs="+", choices=["cpu", "ram"], default=["cpu", "ram"])
    tb.add_argument("--modes", nargs="+", choices=["selfvla", "e2e"], default=["selfvla", "e2e"])
    tb.add_argument("--rates", nargs="+", type=int, choices=[10, 30], default=[10, 30])
    tb.add_argument("--with-paper8", action="store_true",
                    help="add SELF-VLA with the planner trained on the paper's 8 fixed placements only")
    tb.add_argument("--videos", type=int, default=3, help="successes filmed per column (every failure is); -1: none")
    tb.add_argument("--split", choices=["paper8", "train", "test"], default="test", help=argparse.SUPPRESS)
    tb.add_argument("--pacing", choices=["fast", "realtime"], default="fast")
    tb.add_argument("--timeout", type=float, default=900.0, help="seconds to wait for each report")
    tb.add_argument("--config", help="base cell config (default deploy/config/sim.yaml)")
    tb.set_defaults(fn=_cmd_table)
    tr = sub.add_parser("train", help="train the compact VLA on a built dataset (CPU, progress bar)")
    tr.add_argument("--role", choices=["planner", "corrector", "e2e"], required=True)
    tr.add_argument("--hz", type=int, choices=[10, 30], required=True)
    tr.add_argument("--data", nargs="+", required=True,
                    help="built dataset directories at that rate (e.g. OUT/planner_10hz)")
    tr.add_argument("--out", required=True, help="checkpoint file (.pt); the loss log goes beside it")
    tr.add_argument("--steps", type=int, default=4000)
    tr.add_argument("--batch-size", type=int, default=64)
    tr.add_argument("--lr", type=float, default=1e-3)
    tr.add_argument("--chunk-steps", type=int, default=4)
    tr.add_argument("--image-size", type=int, default=64)
    tr.add_argument("--wrist-crop", type=float, nargs=3, metavar=("CX", "CY", "SIZE"),
                    help="a third view: the full-resolution wrist-image window of side SIZE around (CX, CY), all "
                         "fractions of the image (e.g. 0.5 0.64 0.42: where the component lies at the pre-grasp pose)")
    tr.add_argument("--part-weight", type=float, default=0.0,
                    help="weight of an auxiliary loss on where the part is relative to the TCP (a training "
                         "target from the recordings' simulation ground truth, truth.npz; never a policy input); "
                         "0: no part head")
    tr.add_argument("--part-views", nargs="+", metavar="DIR",
                    help="part views (selfvla dataset part-views): frames without actions the part head trains on, "
                         "a batch of them beside each batch of the data (needs --part-weight > 0)")
    tr.add_argument("--threads", type=int, default=2)
    tr.add_argument("--seed", type=int, default=0)
    tr.add_argument("--init", metavar="CHECKPOINT",
                    help="go on from this checkpoint (a file, or a shipped name) of the same role and rate: its "
                         "weights, views and normalisation (the image and crop options are then its own)")
    tr.set_defaults(fn=_cmd_train)
    chaos = sub.add_parser("chaos", help="SIGKILL each process of a real cell at drawn moments of episodes; "
                           "time to arm rest, to the report, and the next episode's outcome")
    chaos.add_argument("--processes", nargs="+", default=["planner", "corrector", "skills", "supervisor",
                                                          "robot_bridge", "router"])
    chaos.add_argument("--moments", nargs="+", default=["planner", "pick", "transport", "correction"],
                       help="planner, pick, transport, correction")
    chaos.add_argument("--repeats", type=int, default=3)
    chaos.add_argument("--seed", type=int, default=0)
    chaos.add_argument("--out", help="write every trial and the summary here (JSON), after each trial")
    chaos.add_argument("--json", action="store_true")
    chaos.set_defaults(fn=_cmd_chaos)
    bench = sub.add_parser("bench", help="benchmarks that print numbers")
    bench.add_argument("what", choices=["codec", "bus", "sim", "loop", "policy", "corrector", "estop"])
    bench.add_argument("--remote", action="store_true",
                       help="`bench bus`: observation -> chunk through a two-host cell (two network namespaces on "
                            "this machine, root only) beside openpi's websocket transport over the same link")
    bench.add_argument("--checkpoint", default="planner_10hz",
                       help="`bench policy`: planner checkpoint (file or shipped name)")
    bench.add_argument("--task", choices=["cpu", "ram"], default="ram", help="`bench policy`, `bench corrector`: task")
    bench.add_argument("--trials", type=int, default=10, help="`bench policy`, `bench corrector`: trials")
    bench.add_argument("--seed", type=int, default=0, help="`bench policy`, `bench corrector`: draws the placements")
    bench.add_argument("--split", choices=["paper8", "train", "test"], default="test",
                       help="`bench policy`: placements")
    bench.add_argument("--stop-probability", type=float, default=0.5, help="`bench policy`: stop-token threshold")
    bench.add_argument("--execute-steps", type=int, default=None,
                       help="`bench policy`: steps of each chunk run before the next inference "
                            "(default: the whole chunk)")
    bench.add_argument("--corrector", choices=["torch", "scripted"], default="torch",
                       help="`bench corrector`: the corrector's backend (scripted: the privileged operator's bound)")
    bench.add_argument("--corrector-checkpoint", default=None,
                       help="`bench corrector`: the corrector's checkpoint (default: the shipped one of --hz)")
    bench.add_argument("--planner", choices=["scripted", "torch"], default="scripted",
                       help="`bench corrector`: the planner in front of it")
    bench.add_argument("--hz", type=int, choices=[10, 30], default=10, help="`bench corrector`: policy rate")
    bench.add_argument("--knock-out-phase", choices=KNOCK_OUT_PHASES,
                       default="any", help="`bench corrector`: the carry's phase of the drawn failure (placement: "
                                           "the fixed push out of the fingers in the transport)")
    bench.add_argument("--episodes", type=int, default=4, help="episodes for `bench loop` and `bench estop`")
    bench.add_argument("--cells", type=int, default=1,
                       help="`bench policy`, `bench corrector`: in-process cells in parallel")
    bench.add_argument("--infer-only", action="store_true",
                       help="`bench policy`: time the backend's infer() alone per chunk (p50/p99), each engine, "
                            "one thread, on rendered observations; no cell, no episodes")
    bench.add_argument("--iterations", type=int, default=500, help="`bench policy --infer-only`: timed chunks")
    bench.add_argument("--json", action="store_true")
    bench.set_defaults(fn=_cmd_bench)
    skills = sub.add_parser("skills", help="the skill library").add_subparsers(dest="skills_cmd", required=True)
    rec = skills.add_parser("record", help="turn a recorded pose sequence into a skill file")
    rec.add_argument("--task", choices=["cpu", "ram"], required=True)
    rec.add_argument("--source", default="sim",
                     help="'ur' (freedrive on a real UR5e: teach mode, keys on stdin), 'sim' (the scripted "
                          "operator) or a JSON recording file")
    rec.add_argument("--config", help="--source ur: cell config with robot_bridge.ur (default deploy/config/ur.yaml)")
    rec.add_argument("--robot-ip", help="--source ur: the controller's IP (overrides the config's)")
    rec.add_argument("--seed", type=int, default=0, help="training placement (paper8 index) for --source sim")
    rec.add_argument("--out", help="skill file (default: services/skills/library/<name>.json)")
    rec.set_defaults(fn=_cmd_skills_record)
    sim = sub.add_parser("sim", help="simulated cell tools").add_subparsers(dest="sim_cmd", required=True)
    snap = sim.add_parser("snapshot", help="write both camera images side by side to a PNG")
    snap.add_argument("--task", choices=["cpu", "ram"], default="cpu")
    snap.add_argument("--seed", type=int, default=0)
    snap.add_argument("--out", required=True)
    snap.set_defaults(fn=_cmd_sim_snapshot)
    _add_data_commands(sub)
    return parser


def _exit_on_sigterm(signum, _frame) -> None:
    raise SystemExit(128 + signum)  # unwinds like Ctrl-C: every cell this command started comes down


def main(argv: list[str] | None = None) -> int:
    signal.signal(signal.SIGTERM, _exit_on_sigterm)
    args = build_parser().parse_args(argv)
    try:
        return args.fn(args)
    except SelfVlaError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
