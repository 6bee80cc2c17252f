"""Every key expression of the cell, rooted at ``selfvla/<cell>/`` (docs/architecture.md, "The key table").

This is the only place that spells a key; services and tools ask a :class:`Keys` for them.
:data:`KEY_TABLE` says, as data, what travels on each key, who sends it and who receives it;
``python -m schemas.keys --markdown`` prints it as the table in docs/architecture.md, and
tests/schemas/test_key_table.py checks it against what the services declare and publish.
"""

from __future__ import annotations

import argparse
import re
from dataclasses import dataclass
from typing import Literal

SERVICES = ("robot_bridge", "skills", "planner", "corrector", "supervisor")
ROOT = "selfvla"
_CHUNK = re.compile(r"^[A-Za-z0-9_\-]+$")


@dataclass(frozen=True)
class Keys:
    cell: str = "cell0"

    def __post_init__(self) -> None:
        if not _CHUNK.match(self.cell):
            raise ValueError(f"cell id {self.cell!r} must be one key chunk of [A-Za-z0-9_-]")

    @property
    def root(self) -> str:  # the prefix of every key of the cell, ``selfvla/<cell>/``
        return self._k("")

    def _k(self, *parts: str) -> str:
        return "/".join((ROOT, self.cell, *parts))

    # robot bridge
    @property
    def robot_state(self) -> str: return self._k("robot", "state")
    @property
    def robot_obs(self) -> str: return self._k("robot", "obs")
    @property
    def cmd_servo(self) -> str: return self._k("robot", "cmd", "servo")
    @property
    def cmd_path(self) -> str: return self._k("robot", "cmd", "path")
    @property
    def cmd_gripper(self) -> str: return self._k("robot", "cmd", "gripper")
    @property
    def cmd_stop(self) -> str: return self._k("robot", "cmd", "stop")
    @property
    def cmd_drop_monitor(self) -> str: return self._k("robot", "cmd", "drop_monitor")
    @property
    def cmd_all(self) -> str: return self._k("robot", "cmd", "*")
    @property
    def motion_progress(self) -> str: return self._k("robot", "motion")
    @property
    def event_drop(self) -> str: return self._k("robot", "events", "drop")
    @property
    def event_rejected(self) -> str: return self._k("robot", "events", "rejected")

    # skills
    @property
    def skills_invoke(self) -> str: return self._k("skills", "invoke")
    @property
    def skills_select(self) -> str: return self._k("skills", "select")
    @property
    def skills_status(self) -> str: return self._k("skills", "status")

    # policies
    def policy_stop(self, role: str) -> str:
        return self._k(_chunk(role), "stop")

    @property
    def planner_stop(self) -> str: return self.policy_stop("planner")
    @property
    def corrector_stop(self) -> str: return self.policy_stop("corrector")

    # supervisor
    @property
    def supervisor_mode(self) -> str: return self._k("supervisor", "mode")
    @property
    def supervisor_ctl(self) -> str: return self._k("supervisor", "ctl")
    @property
    def supervisor_status(self) -> str: return self._k("supervisor", "status")

    # simulation only (privileged)
    @property
    def sim_truth(self) -> str: return self._k("sim", "truth")
    @property
    def sim_perturb(self) -> str: return self._k("sim", "perturb")
    @property
    def sim_reset(self) -> str: return self._k("sim", "reset")

    # liveliness and introspection
    def alive(self, service: str = "*") -> str:
        return self._k("alive", service if service == "*" else _chunk(service))

    def service_status(self, service: str = "*") -> str:
        return self._k("admin", service if service == "*" else _chunk(service), "status")

    def service_of_alive_key(self, key: str) -> str:
        prefix = self._k("alive") + "/"
        if not key.startswith(prefix):
            raise ValueError(f"{key!r} is not a liveliness key of cell {self.cell}")
        return key[len(prefix):]


def _chunk(name: str) -> str:
    if not _CHUNK.match(name):
        raise ValueError(f"{name!r} is not a valid key chunk")
    return name


# --- the key table -------------------------------------------------------------------------------

KeyKind = Literal["put", "query", "liveliness"]
TOOLS = "tools"  # the command line and the tools that attach to a cell (selfvla-ctl, demo, eval, bench, record)


@dataclass(frozen=True)
class KeySpec:
    """One row of the key table.

    ``publishers`` and ``subscribers`` follow Zenoh's routing: for ``put`` the publishers and the
    subscribers; for ``query`` those who ask (``get``) and those who answer (the queryable); for
    ``liveliness`` those who declare the token and those who watch it (liveliness subscriber or get).
    Names are :data:`SERVICES` or :data:`TOOLS`.
    """

    name: str  # the Keys property (or method) that builds the key
    kind: KeyKind
    schema: str | None  # message class in schemas.messages: the payload (put) or the request (query)
    publishers: tuple[str, ...]
    subscribers: tuple[str, ...]
    what: str  # one line: what the key carries
    reply: str | None = None  # query only: the message class of the answer


_ALL = SERVICES
KEY_TABLE: tuple[KeySpec, ...] = (
    # robot bridge
    KeySpec("robot_state", "put", "RobotState", ("robot_bridge",), ("skills", "supervisor", TOOLS),
            "joints, TCP pose, gripper width and command, object flag, motion state, epoch; 100 Hz; the "
            "skill engine follows it only while it holds the arm"),
    KeySpec("robot_obs", "put", "Observation", ("robot_bridge",), ("planner", "corrector", TOOLS),
            "state + JPEG images of both cameras, 30 Hz; rendered only while someone subscribes "
            "(a policy while it holds control, the recorder)"),
    KeySpec("cmd_servo", "put", "ServoChunk", ("planner", "corrector"), ("robot_bridge", TOOLS),
            "action chunk, per step [dx dy dz drx dry drz g], its dt, the obs seq it answers, source, epoch"),
    KeySpec("cmd_path", "put", "PathCommand", ("skills",), ("robot_bridge", TOOLS),
            "one path segment: waypoints with speed, acceleration, blend radius, gripper action; source, epoch"),
    KeySpec("cmd_gripper", "put", "GripperCommand", (), ("robot_bridge", TOOLS),
            "gripper move (no service sends one: skills put gripper actions on path waypoints)"),
    KeySpec("cmd_stop", "put", "StopCommand", ("skills", "supervisor"), ("robot_bridge", TOOLS),
            "controlled or immediate stop; accepted from the supervisor at any epoch"),
    KeySpec("cmd_drop_monitor", "put", "DropMonitorCommand", ("skills",), ("robot_bridge", TOOLS),
            "arm or disarm the bridge's 50 Hz drop monitor (the carry, lift to release)"),
    KeySpec("motion_progress", "put", "MotionProgress", ("robot_bridge",), ("skills",),
            "progress of the current path: last waypoint reached, running/done/rejected/stopped"),
    KeySpec("event_drop", "put", "DropEvent", ("robot_bridge",), ("skills", TOOLS),
            "the drop monitor saw the held part leave the fingers"),
    KeySpec("event_rejected", "put", "CommandRejected", ("robot_bridge",), ("supervisor", TOOLS),
            "a motion command was refused (authority, limits, workspace), with the reason; counted in "
            "the episode's report"),
    # skills
    KeySpec("skills_invoke", "query", "SkillInvoke", ("supervisor",), ("skills",),
            "run skill k (full, or resume from its placement waypoints) under an epoch", "SkillInvokeReply"),
    KeySpec("skills_select", "query", "SkillSelectRequest", ("supervisor",), ("skills",),
            "instruction -> skill k = argmax_k psi_k(f_l(l)), with the scores", "SkillSelection"),
    KeySpec("skills_status", "put", "SkillStatus", ("skills",), ("supervisor", TOOLS),
            "progress of a skill run: running, grasp_ok, done, failed (with the failure kind)"),
    # policies
    KeySpec("planner_stop", "put", "StopTokenEvent", ("planner",), ("supervisor", TOOLS),
            "the planner emitted the stop token (gripper value >= threshold)"),
    KeySpec("corrector_stop", "put", "StopTokenEvent", ("corrector",), ("supervisor", TOOLS),
            "the corrector emitted the stop token (regrasped)"),
    # supervisor
    KeySpec("supervisor_mode", "put", "ModeAnnouncement", ("supervisor",),
            ("robot_bridge", "skills", "planner", "corrector", TOOLS),
            "mode, epoch and controller (control authority), episode, task, instruction; on change and every 0.5 s"),
    KeySpec("supervisor_ctl", "query", "ControlRequest", (TOOLS,), ("supervisor",),
            "run / abort / estop / reset / status; the reply carries the last episode report", "ControlReply"),
    KeySpec("supervisor_status", "put", "EpisodeReport", ("supervisor",), (TOOLS,),
            "the report of each finished episode"),
    # simulation only (privileged)
    KeySpec("sim_truth", "put", "GroundTruth", ("robot_bridge",), ("supervisor", "planner", "corrector", TOOLS),
            "simulation ground truth, 10 Hz: for reports and the scripted backend (the policies subscribe "
            "only with a backend that needs it)"),
    KeySpec("sim_perturb", "put", "Perturbation", ("supervisor",), ("robot_bridge",),
            "a failure of the carry (drawn, or the fixed knock-out), or make a grasp fail (episode options of a run "
            "request)"),
    KeySpec("sim_reset", "query", "SimReset", ("supervisor",), ("robot_bridge",),
            "a fresh simulated episode: task, placement split, seed", "ControlReply"),
    # liveliness and introspection
    KeySpec("alive", "liveliness", None, _ALL, ("supervisor", "robot_bridge", TOOLS),
            "one token per service: crash and partition detection (the bridge stops the arm when the "
            "controller's or the supervisor's goes)"),
    KeySpec("service_status", "query", "StatusQuery", (TOOLS,), _ALL,
            "counters, last error and service-specific status of one service", "ServiceStatus"),
)

# Key builders of :class:`Keys` that name no key on the wire: ``cmd_all`` labels the bridge's counter
# of setpoints lost to the joint limits; ``policy_stop`` builds planner_stop and corrector_stop; ``root``
# is the prefix of them all.
NOT_ON_THE_WIRE = frozenset({"cmd_all", "policy_stop", "service_of_alive_key", "root"})
_PATTERNS = {"alive": "alive/<service>", "service_status": "admin/<service>/status"}


def key_pattern(name: str) -> str:
    """The key of table row ``name`` below ``selfvla/<cell>/``."""
    if name in _PATTERNS:
        return _PATTERNS[name]
    keys = Keys()
    return getattr(keys, name).removeprefix(keys._k() + "/")


def key_table_markdown(table: tuple[KeySpec, ...] = KEY_TABLE) -> str:
    """The key table as a markdown table (what docs/architecture.md shows between its markers)."""
    def names(who: tuple[str, ...]) -> str:
        return ", ".join(who) if who else "nobody"

    def schema(row: KeySpec) -> str:
        if row.schema is None:
            return "(token)"
        return f"`{row.schema}` -> `{row.reply}`" if row.reply else f"`{row.schema}`"

    lines = ["| key | `Keys.` | kind | message | from | to | what |", "|---|---|---|---|---|---|---|"]
    lines += [f"| `{key_pattern(r.name)}` | `{r.name}` | {r.kind} | {schema(r)} | {names(r.publishers)} | "
              f"{names(r.subscribers)} | {r.what} |" for r in table]
    return "\n".join(lines) + "\n"


def _main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m schemas.keys", description="the cell's key table")
    parser.add_argument("--markdown", action="store_true", help="print the key table as markdown")
    args = parser.parse_args(argv)
    if not args.markdown:
        parser.print_help()
        return 2
    print(key_table_markdown(), end="")
    return 0


if __name__ == "__main__":
    raise SystemExit(_main())
