"""Bad payloads for every key a tool (or any other process) can put to or query on a cell.

The targets come from :data:`schemas.keys.KEY_TABLE`: every ``put`` or ``query`` row that a service
subscribes to or answers, one target per service for ``admin/<service>/status``. Liveliness tokens
(``alive/<service>``) carry no payload and are not fuzzed here.

A payload is drawn by a seeded ``random.Random`` (reproducible: the same seed gives the same bytes) from
one *mutation family*:

- raw bytes: random bytes, a valid encoding truncated (msgpack is prefix-free: never decodes), bits
  flipped, trailing garbage, msgpack that is not a ``[schema, version, body]`` envelope, nesting deeper
  than msgpack's stack, invalid UTF-8, integer map keys, msgpack ext types, oversized (> 16 MB; only on
  request, :func:`oversized`);
- envelope: unknown schema names, wrong versions, another message's schema;
- body: a valid body with one leaf made NaN/inf, huge numbers, a wrong type, a field dropped or added,
  a huge array (at most 20,000 items), a huge string, deep nesting;
- valid-looking (schema-valid) messages: forged ``source``, stale, current or future ``epoch``,
  out-of-workspace poses and servo chunks that leave the workspace, gripper values out of range.

:func:`expected` predicts what each receiving service does with a payload: the ``kind`` its
``codec.decode`` raises (the service counts it in ``rejected_by_reason``), or, for a payload that
decodes, what the key's handler does with it in an idle cell (:data:`VALID_POLICY`). Authentication of
senders is issue 15's job (ACLs): without it a schema-valid message is indistinguishable from the real
sender's, so per key "must be refused" means:

- ``robot/cmd/{servo,path,gripper,drop_monitor}``: any valid command is refused by the bridge
  (``no_authority``: the idle mode names no controller; source and epoch are not even reached, nor the
  workspace and limit checks behind them).
- ``robot/cmd/stop``: refused (``no_authority``) unless its source is ``supervisor``: a stop from the
  supervisor is accepted at any epoch by design and moves nothing (counted in the bridge's ``accepted``).
- ``supervisor/mode``: forged announcements are sent only with an epoch <= the current one (any mode and
  controller): every receiver ignores them (the bridge counts them in its authority's
  ``stale_announcements``, not in ``rejected``). A forged announcement with a *newer* epoch is acted on
  today (it hands control to whoever it names): that is the gap issue 15's ACLs close, not sent here.
- ``planner/stop``, ``corrector/stop``: valid stop tokens of any epoch are ignored by the supervisor's
  state machine outside the planner's and the corrector's mode (idle), counted nowhere.
- ``robot/events/rejected``: the supervisor counts refusals only during an episode: in idle a valid
  event is ignored.
- ``skills/invoke``: any valid invoke is refused by the skill engine (``refused``: skills do not hold
  control in idle) and answered ``accepted=False``.
- ``skills/select``: a valid request is answered (harmless, no state) with the selection: random
  instructions exercise the selector.
- every other key (``supervisor/ctl``, ``sim/reset``, ``sim/perturb``, the status queries and the streams
  the bridge and skills publish: ``robot/state``, ``robot/obs``, ``robot/motion``, ``robot/events/drop``,
  ``skills/status``, ``sim/truth``): only payloads that fail to decode are sent. A valid one would be
  acted on (a run, an estop, a reset, a perturbation, a forged state or ground truth) and is
  indistinguishable from the real sender's without ACLs.

:func:`generate` never returns a payload whose outcome is not allowed by :data:`VALID_POLICY` (it
draws again), so a run can never start an episode, estop the cell, hand out control, or reset the
simulation.
"""

from __future__ import annotations

import copy
import math
import random
import zlib
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import msgpack

from schemas import codec
from schemas import messages as msgs
from schemas.errors import DecodeError
from schemas.examples import all_examples
from schemas.keys import KEY_TABLE, SERVICES, Keys, KeySpec
from schemas.messages import (
    INSTRUCTIONS,
    MAX_CHUNK_STEPS,
    STOP_TOKEN,
    DropMonitorCommand,
    GripperCommand,
    Message,
    Mode,
    ModeAnnouncement,
    PathCommand,
    ServoChunk,
    SkillInvoke,
    SkillSelectRequest,
    StopCommand,
    StopTokenEvent,
)

# What a receiver does with a payload that it does not count as rejected.
ACCEPTED, IGNORED, ANSWERED = "accepted", "ignored", "answered"
NOT_REJECTED = frozenset({ACCEPTED, IGNORED, ANSWERED})

# Per key row: what a schema-valid payload meets in an idle cell (see the module docstring).
#   refused:<kind>  refused by the handler, counted under <kind>
#   stop            accepted from source "supervisor", else refused: no_authority
#   stale           only epochs <= the current one are sent; ignored
#   ignored         ignored by the handler (not counted as rejected)
#   answered        a query answered normally (not counted as rejected)
#   never           valid payloads are never sent
VALID_POLICY: dict[str, str] = {
    "robot_state": "never", "robot_obs": "never", "motion_progress": "never", "event_drop": "never",
    "skills_status": "never", "sim_truth": "never", "sim_perturb": "never", "sim_reset": "never",
    "supervisor_ctl": "never", "service_status": "never",
    "cmd_servo": "refused:no_authority", "cmd_path": "refused:no_authority",
    "cmd_gripper": "refused:no_authority", "cmd_drop_monitor": "refused:no_authority",
    "cmd_stop": "stop", "supervisor_mode": "stale",
    "planner_stop": "ignored", "corrector_stop": "ignored", "event_rejected": "ignored",
    "skills_invoke": "refused:refused", "skills_select": "answered",
}

# Receivers that listen only some of the time: the policies take observations only while they hold
# control, and ground truth only with a backend that needs it (the scripted operator).
CONDITIONAL: dict[str, frozenset[str]] = {
    "robot_obs": frozenset({"planner", "corrector"}),
    "sim_truth": frozenset({"planner", "corrector"}),
    "robot_state": frozenset({"skills"}),  # while the skills hold the arm
}

# Capacity of the smallest subscription channel of a key among its receivers (services/*: subscribe(...,
# capacity=)): a sender must not have more than this in flight or the oldest are dropped uncounted.
CHANNEL_CAPACITY: dict[str, int] = {"robot_state": 4, "sim_truth": 4, "robot_obs": 2}
DEFAULT_CHANNEL_CAPACITY = 64  # services.common.service.RuntimeConfig.channel_capacity
QUERY_CHANNEL_CAPACITY = 32  # Service.serve: FifoChannel(32)


@dataclass(frozen=True)
class Target:
    """One key to fuzz: a key-table row (for ``service_status``: one of its services)."""

    row: KeySpec
    receivers: tuple[str, ...]  # services that decode what is sent on it
    service: str | None = None  # service_status only: whose status queryable

    @property
    def name(self) -> str:
        return f"{self.row.name}:{self.service}" if self.service else self.row.name

    @property
    def kind(self) -> str:
        return self.row.kind  # put or query

    @property
    def schema(self) -> type[Message]:
        return getattr(msgs, self.row.schema)

    @property
    def policy(self) -> str:
        return VALID_POLICY[self.row.name]

    @property
    def conditional(self) -> frozenset[str]:
        return CONDITIONAL.get(self.row.name, frozenset())

    @property
    def capacity(self) -> int:
        if self.kind == "query":
            return QUERY_CHANNEL_CAPACITY
        return CHANNEL_CAPACITY.get(self.row.name, DEFAULT_CHANNEL_CAPACITY)

    def key(self, keys: Keys) -> str:
        if self.service is not None:
            return keys.service_status(self.service)
        return getattr(keys, self.row.name)


def targets(table: tuple[KeySpec, ...] = KEY_TABLE) -> list[Target]:
    """Every put or query key of the table that a service receives; each status queryable apart."""
    out = []
    for row in table:
        receivers = tuple(s for s in row.subscribers if s in SERVICES)
        if row.kind == "liveliness" or not receivers:
            continue
        if row.name == "service_status":
            out += [Target(row, (s,), service=s) for s in receivers]
        else:
            out.append(Target(row, receivers))
    return out


def target(name: str) -> Target:
    for t in targets():
        if t.name == name:
            return t
    raise KeyError(f"no fuzz target {name!r}; targets: {[t.name for t in targets()]}")


@dataclass(frozen=True)
class Context:
    """What the generator must know of the cell: its current epoch (stale announcements stay <= it)."""

    epoch: int = 0


@dataclass(frozen=True)
class Payload:
    data: bytes
    family: str  # the mutation family that made it
    outcome: str  # what each receiver does with it: a DecodeError kind or one of NOT_REJECTED / a refusal kind
    # A command stamped with an epoch newer than the bridge's: held up to future_epoch_hold_s (0.2 s)
    # before it is judged (and counted).
    deferred: bool = False

    @property
    def rejected(self) -> bool:
        return self.outcome not in NOT_REJECTED and not self.crashes

    @property
    def crashes(self) -> bool:
        """It takes a receiving service's loop down (a bug: see the report of tests/fuzz/run.py)."""
        return self.outcome.startswith(CRASH)


class Inadmissible(Exception):
    """A payload the policy of its key does not allow to be sent (a valid run, a newer epoch, ...)."""


CRASH = "crash:"  # outcome prefix: codec.decode raised something else than a DecodeError


def decode_outcome(target: Target, data: bytes) -> str | Message:
    """The DecodeError kind a receiver of ``target`` raises on ``data``, or the decoded message; for any
    other exception ``crash:<type>``: a subscriber's loop does not survive it (Service._dispatch catches
    DecodeError only), a queryable counts it as ``invalid`` (Service._answer catches every exception)."""
    try:
        return codec.decode(data, target.schema)
    except DecodeError as exc:
        return exc.kind
    except Exception as exc:
        return CRASH + type(exc).__name__


def expected(target: Target, data: bytes, ctx: Context) -> str:
    """What every receiver of ``target`` does with ``data`` in an idle cell (raises Inadmissible for a
    payload that must not be sent)."""
    if target.kind == "query" and not data:
        raise Inadmissible("an empty query payload stands for the schema's defaults")
    decoded = decode_outcome(target, data)
    if isinstance(decoded, str):
        if decoded.startswith(CRASH) and target.kind == "query":
            return "invalid"
        return decoded
    policy = target.policy
    if policy.startswith("refused:"):
        return policy.removeprefix("refused:")
    if policy == "stop":
        assert isinstance(decoded, StopCommand)
        return ACCEPTED if decoded.source == "supervisor" else "no_authority"
    if policy == "stale":
        assert isinstance(decoded, ModeAnnouncement)
        if decoded.epoch > ctx.epoch:
            raise Inadmissible(f"announcement epoch {decoded.epoch} > current {ctx.epoch}: would hand out control")
        return IGNORED
    if policy == IGNORED:
        return IGNORED
    if policy == ANSWERED:
        return ANSWERED
    raise Inadmissible(f"valid {type(decoded).__name__} on {target.name}: would be acted on")


# --- valid bodies ----------------------------------------------------------------------------------

SOURCES = ("planner", "corrector", "skills", "supervisor", "robot_bridge", "tool", "selfvla-ctl", "x", "PLANNER",
           "planner.", "a" * 64)
SKILLS = ("cpu_extraction", "ram_removal", "cpu", "ram", "unknown_skill")
_NAME_CHARS = "abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789_.-"
_EXAMPLES: dict[str, Message] = {}


def _examples() -> dict[str, Message]:
    if not _EXAMPLES:
        _EXAMPLES.update({type(m).SCHEMA: m for m in reversed(all_examples())})  # the first of a schema wins
    return _EXAMPLES


def _name(rng: random.Random) -> str:
    return "".join(rng.choice(_NAME_CHARS) for _ in range(rng.randint(1, 64)))


def _text(rng: random.Random, most: int) -> str:
    alphabet = rng.choice(("abc xyz RAM CPU the remove extract module", "\u00e9\u4e2d\U0001f916\u200b\x00\n\t",
                           "".join(map(chr, range(32, 127)))))
    return "".join(rng.choice(alphabet) for _ in range(rng.randint(0, most)))


def _epoch(rng: random.Random, ctx: Context, newer: bool = True) -> int:
    e = ctx.epoch
    choices = [0, e, max(e - 1, 0), rng.randint(0, max(e, 0))]
    if newer:
        choices += [e + 1, e + rng.randint(2, 1000), 2**31, 2**63 - 1]
    return rng.choice(choices)


def _unit(rng: random.Random) -> float:
    return rng.choice((0.0, 1.0, rng.random()))


def _pose(rng: random.Random, outside: bool = False) -> list[float]:
    if outside:  # within the wire's 5 m, outside the bridge's workspace box (0.8 m, z >= 5 mm)
        xyz = [rng.uniform(-0.8, 0.8), rng.uniform(-0.8, 0.8), rng.uniform(0.005, 0.8)]
        axis = rng.randrange(3)
        xyz[axis] = rng.choice((rng.uniform(0.81, 4.99), -rng.uniform(0.81, 4.99))) if axis < 2 else \
            rng.choice((rng.uniform(-4.99, 0.004), rng.uniform(0.81, 4.99)))
    else:
        xyz = [rng.uniform(-0.8, 0.8), rng.uniform(-0.8, 0.8), rng.uniform(0.005, 0.8)]
    rot = [rng.uniform(-1, 1) for _ in range(3)]
    norm = math.sqrt(sum(v * v for v in rot)) or 1.0
    angle = rng.uniform(0, 2 * math.pi - 1e-6)
    return xyz + [v / norm * angle for v in rot]


def _step(rng: random.Random, gripper: float | None = None) -> list[float]:
    t = [rng.uniform(-1, 1) for _ in range(3)]
    r = [rng.uniform(-1, 1) for _ in range(3)]
    tn, rn = math.sqrt(sum(v * v for v in t)) or 1.0, math.sqrt(sum(v * v for v in r)) or 1.0
    ts, rs = rng.uniform(0, 0.0499), rng.uniform(0, 0.499)
    g = gripper if gripper is not None else rng.choice((0.0, 1.0, rng.random(), STOP_TOKEN))
    return [v / tn * ts for v in t] + [v / rn * rs for v in r] + [g]


def valid_message(schema: type[Message], rng: random.Random, ctx: Context) -> Message:
    """A random schema-valid message (forged sender, any epoch) of the schemas a tool may send valid;
    the shipped example of the others."""
    if schema is ServoChunk:
        return ServoChunk(source=rng.choice(SOURCES), epoch=_epoch(rng, ctx), obs_seq=rng.randint(0, 2**32),
                          dt=rng.choice((1e-9, 1.0, rng.uniform(0.002, 1.0))),
                          policy=rng.choice((None, "torch", "scripted", _name(rng))),
                          steps=[_step(rng) for _ in range(rng.randint(1, MAX_CHUNK_STEPS))])
    if schema is PathCommand:
        n = rng.choice((1, 2, rng.randint(1, 16), rng.randint(1, msgs.MAX_PATH_WAYPOINTS)))
        return PathCommand(source=rng.choice(SOURCES), epoch=_epoch(rng, ctx), path_id=_name(rng), waypoints=[
            msgs.PathWaypoint(pose=_pose(rng), speed=rng.uniform(1e-6, 3.0), accel=rng.uniform(1e-6, 15.0),
                              blend=rng.uniform(0, 0.2), gripper=rng.choice((None, _unit(rng))))
            for _ in range(n)])
    if schema is GripperCommand:
        return GripperCommand(source=rng.choice(SOURCES), epoch=_epoch(rng, ctx), position=_unit(rng),
                              speed=_unit(rng), force=_unit(rng))
    if schema is StopCommand:
        return StopCommand(source=rng.choice(SOURCES), epoch=_epoch(rng, ctx), controlled=rng.random() < 0.5,
                           reason=_text(rng, 200))
    if schema is DropMonitorCommand:
        return DropMonitorCommand(source=rng.choice(SOURCES), epoch=_epoch(rng, ctx), armed=rng.random() < 0.5)
    if schema is ModeAnnouncement:
        mode = rng.choice(list(Mode))
        return ModeAnnouncement(
            mode=mode, epoch=_epoch(rng, ctx, newer=False),
            controller=rng.choice((None, msgs.CONTROLLER_OF_MODE.get(mode), *SOURCES[:5])),
            episode_id=rng.choice(("", _name(rng))), task=rng.choice((None, "cpu", "ram")),
            instruction=rng.choice(("", *INSTRUCTIONS.values(), _text(rng, 300))), t=rng.uniform(0, 1e6))
    if schema is StopTokenEvent:
        return StopTokenEvent(source=rng.choice(SOURCES), epoch=_epoch(rng, ctx), obs_seq=rng.randint(0, 2**32),
                              gripper_value=rng.choice((STOP_TOKEN, 254.5, rng.uniform(-1e6, 1e6))),
                              t=rng.uniform(0, 1e6), policy=rng.choice((None, "torch", _name(rng))))
    if schema is SkillInvoke:
        return SkillInvoke(skill=rng.choice(SKILLS), run=rng.choice(("full", "resume")), episode_id=_name(rng),
                           epoch=_epoch(rng, ctx))
    if schema is SkillSelectRequest:
        return SkillSelectRequest(instruction=rng.choice((*INSTRUCTIONS.values(), _text(rng, 300))) or "x")
    return _examples()[schema.SCHEMA]


def body_of(message: Message) -> dict[str, Any]:
    return message.model_dump(mode="python")


def envelope(schema: str, version: Any, body: Any) -> bytes:
    return msgpack.packb([schema, version, body], use_bin_type=True)


def valid_encoding(target: Target, rng: random.Random, ctx: Context) -> bytes:
    return codec.encode(valid_message(target.schema, rng, ctx))


# --- mutations of a body ---------------------------------------------------------------------------

def _paths(obj: Any, path: tuple = ()) -> list[tuple]:
    """Every path (keys and indices) into a body, containers included (the root excluded)."""
    out = []
    items = obj.items() if isinstance(obj, dict) else enumerate(obj) if isinstance(obj, list) else ()
    for k, v in items:
        out.append((*path, k))
        if isinstance(v, dict | list) and len(out) < 2000:
            out += _paths(v, (*path, k))
    return out


def _set(obj: Any, path: tuple, value: Any) -> None:
    for k in path[:-1]:
        obj = obj[k]
    obj[path[-1]] = value


def _get(obj: Any, path: tuple) -> Any:
    for k in path:
        obj = obj[k]
    return obj


def _pick(rng: random.Random, body: dict, want: Callable[[Any], bool] = lambda v: True) -> tuple | None:
    paths = [p for p in _paths(body) if want(_get(body, p))]
    return rng.choice(paths) if paths else None


def _is_number(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool)


NONFINITE = (math.nan, math.inf, -math.inf, -math.nan)
HUGE_NUMBERS = (1e308, -1e308, 1.7976931348623157e308, 5e-324, 2**63 - 1, -(2**63), 2**64 - 1, 2**53 + 1, 1e19)


def _wrong_value(rng: random.Random, old: Any) -> Any:
    pool = ["", "x" * rng.randint(1, 40), b"\x00\xff", None, True, False, 0, -1, 3.5, [], [1, 2, 3], {}, {"a": 1},
            [[0.0] * 7], "nan", "255", "planner", "estop", "1e3"]
    value = rng.choice(pool)
    while type(value) is type(old) and value == old:
        value = rng.choice(pool)
    return value


def _mutate_body(rng: random.Random, target: Target, ctx: Context, how: str) -> bytes:
    schema = target.schema
    body = copy.deepcopy(body_of(valid_message(schema, rng, ctx)))
    if how == "nonfinite":
        path = _pick(rng, body, lambda v: isinstance(v, float))
        value = rng.choice(NONFINITE)
        if path is None:  # no float field (e.g. a status query): add one
            body["nan"] = value
        else:
            _set(body, path, value)
    elif how == "huge_number":
        path = _pick(rng, body, _is_number)
        value = rng.choice(HUGE_NUMBERS)
        if path is None:
            body[rng.choice(("epoch", "seq", "t"))] = value
        else:
            _set(body, path, value)
    elif how == "wrong_type":
        path = _pick(rng, body)
        if path is None:
            body = rng.choice(([], {"": None}, {"x": 1}))
        else:
            _set(body, path, _wrong_value(rng, _get(body, path)))
    elif how == "missing_field":
        path = _pick(rng, body, lambda v: True)
        if path is None:
            return envelope(schema.SCHEMA, schema.VERSION, None)
        parent = _get(body, path[:-1])
        del parent[path[-1]]
    elif how == "extra_field":
        path = _pick(rng, body, lambda v: isinstance(v, dict))
        where = body if path is None or rng.random() < 0.5 else _get(body, path)
        where[rng.choice(("extra", "__class__", "model_config", "SCHEMA", "", "source\x00", "epoch "))] = \
            _wrong_value(rng, None)
    elif how == "huge_array":
        n = rng.choice((MAX_CHUNK_STEPS + 1, msgs.MAX_PATH_WAYPOINTS + 1, rng.randint(65, 20_000)))
        item = rng.choice((0.0, 1, [0.0] * 7, "a", None))
        path = _pick(rng, body, lambda v: isinstance(v, list)) if rng.random() < 0.7 else _pick(rng, body)
        value = [list(item) for _ in range(min(n, 3000))] if isinstance(item, list) else [item] * n
        if path is None:
            body["steps"] = value
        else:
            _set(body, path, value)
    elif how == "huge_string":
        path = _pick(rng, body, lambda v: isinstance(v, str)) or _pick(rng, body)
        value = rng.choice(("a" * rng.randint(65, 100_000), "\U0001f916" * rng.randint(65, 5000), "é" * 301))
        if path is None:
            body["reason"] = value
        else:
            _set(body, path, value)
    elif how == "deep_body":
        depth = rng.randint(2, 900)  # msgpack's own stack limit is 1024
        value: Any = 0.0
        for _ in range(depth):
            value = [value]
        path = _pick(rng, body)
        if path is None:
            body["x"] = value
        else:
            _set(body, path, value)
    else:
        raise ValueError(how)
    return envelope(schema.SCHEMA, schema.VERSION, body)


# --- valid-looking, out of range or forged -------------------------------------------------------

def _semantic(rng: random.Random, target: Target, ctx: Context) -> bytes:
    """A message of the key's own schema that looks like a real sender's: forged source and epoch, and
    (where the schema has them) targets out of the workspace and gripper values out of range (those two
    the schema mostly rejects, the workspace the bridge behind its authority check)."""
    schema = target.schema
    if schema is ServoChunk and rng.random() < 0.5:
        direction = rng.choice(([1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, 0, -1], [0, 0, 1]))
        n = rng.randint(20, MAX_CHUNK_STEPS)  # 64 steps of 4.99 cm: 3.2 m, far out of the workspace
        gripper = rng.choice((0.0, 1.0, -0.01, 1.0001, 254.999, STOP_TOKEN, 256.0, -STOP_TOKEN))
        steps = [[d * 0.0499 for d in direction] + [0.0, 0.0, 0.0, gripper] for _ in range(n)]
        chunk = body_of(valid_message(schema, rng, ctx))
        chunk["steps"] = steps
        return envelope(schema.SCHEMA, schema.VERSION, chunk)
    if schema is PathCommand and rng.random() < 0.5:
        cmd = body_of(valid_message(schema, rng, ctx))
        for wp in cmd["waypoints"]:
            if rng.random() < 0.5:
                wp["pose"] = _pose(rng, outside=True)
            if rng.random() < 0.2:
                wp["gripper"] = rng.choice((1.5, -0.1, STOP_TOKEN, 1.0))
            if rng.random() < 0.2:
                wp["speed"] = rng.choice((3.0, 2.9, 1e-9, 3.0001))
        return envelope(schema.SCHEMA, schema.VERSION, cmd)
    if schema is GripperCommand and rng.random() < 0.5:
        cmd = body_of(valid_message(schema, rng, ctx))
        cmd[rng.choice(("position", "speed", "force"))] = rng.choice((-0.01, 1.01, STOP_TOKEN, 2.0, -1e-12))
        return envelope(schema.SCHEMA, schema.VERSION, cmd)
    return codec.encode(valid_message(schema, rng, ctx))


# --- the families ----------------------------------------------------------------------------------

def _random_bytes(rng: random.Random, n: int) -> bytes:
    return rng.getrandbits(8 * n).to_bytes(n, "little") if n else b""


def _raw(rng: random.Random, target: Target, ctx: Context) -> bytes:
    n = rng.choice((0, 1, 2, 3, rng.randint(1, 64), rng.randint(1, 4096)))
    data = _random_bytes(rng, n)
    if rng.random() < 0.5 or (target.kind == "query" and not data):
        data = bytes([0x93]) + data  # half of them look like a 3-array (and a query's is never empty)
    return data


def _truncated(rng: random.Random, target: Target, ctx: Context) -> bytes:
    data = valid_encoding(target, rng, ctx)
    return data[:rng.randrange(1 if target.kind == "query" else 0, len(data))]  # an empty query is the defaults


def _bitflip(rng: random.Random, target: Target, ctx: Context) -> bytes:
    data = bytearray(valid_encoding(target, rng, ctx))
    for _ in range(rng.randint(1, 4)):
        data[rng.randrange(len(data))] ^= 1 << rng.randrange(8)
    return bytes(data)


def _trailing(rng: random.Random, target: Target, ctx: Context) -> bytes:
    return valid_encoding(target, rng, ctx) + _random_bytes(rng, rng.randint(1, 64))


def _random_object(rng: random.Random, depth: int = 0) -> Any:
    kind = rng.randrange(9 if depth < 3 else 6)
    if kind == 0:
        return None
    if kind == 1:
        return rng.random() < 0.5
    if kind == 2:
        return rng.randint(-(2**63), 2**64 - 1)
    if kind == 3:
        return rng.choice((rng.uniform(-1e9, 1e9), *NONFINITE))
    if kind == 4:
        return _text(rng, 20)
    if kind == 5:
        return _random_bytes(rng, rng.randint(0, 20))
    if kind in (6, 7):
        return [_random_object(rng, depth + 1) for _ in range(rng.randint(0, 5))]
    return {_text(rng, 8): _random_object(rng, depth + 1) for _ in range(rng.randint(0, 5))}


def _not_a_triple(obj: Any) -> Any:
    if isinstance(obj, list) and len(obj) == 3:
        obj.append(None)
    return obj


def _not_envelope(rng: random.Random, target: Target, ctx: Context) -> bytes:
    schema = target.schema
    body = body_of(valid_message(schema, rng, ctx))
    shape = rng.choice((
        lambda: _not_a_triple(_random_object(rng)),
        lambda: [schema.SCHEMA, schema.VERSION],  # two items
        lambda: [schema.SCHEMA, schema.VERSION, body, None],  # four
        lambda: {"schema": schema.SCHEMA, "version": schema.VERSION, "body": body},  # a map
        lambda: [schema.VERSION, schema.SCHEMA, body],  # swapped
        lambda: [schema.SCHEMA.encode(), schema.VERSION, body],  # schema as bytes
        lambda: [schema.SCHEMA, str(schema.VERSION), body],  # version as a string
        lambda: [schema.SCHEMA, float(schema.VERSION), body],  # version as a float
        lambda: [schema.SCHEMA, schema.VERSION, list(body.items())],  # body as pairs
        lambda: [schema.SCHEMA, schema.VERSION, None],
        lambda: body,  # the bare body
    ))
    return msgpack.packb(shape(), use_bin_type=True)


def _deep(rng: random.Random, target: Target, ctx: Context) -> bytes:
    depth = rng.choice((1100, rng.randint(1025, 60_000)))  # deeper than msgpack's stack (1024)
    inner = rng.choice((b"\xc0", b"\x80", codec.encode(valid_message(target.schema, rng, ctx))))
    return rng.choice((b"\x91", b"\x81\xa1k")) * depth + inner


def _bad_utf8(rng: random.Random, target: Target, ctx: Context) -> bytes:
    schema = target.schema
    bad = rng.choice((b"\xff\xfe", b"\xc3\x28", b"\xed\xa0\x80", b"robot.cmd\x80"))
    packed_name = bytes([0xA0 | len(bad)]) + bad  # fixstr with invalid UTF-8
    body = msgpack.packb(body_of(valid_message(schema, rng, ctx)), use_bin_type=True)
    version = msgpack.packb(schema.VERSION)
    if rng.random() < 0.5:
        return b"\x93" + packed_name + version + body
    return b"\x93" + msgpack.packb(schema.SCHEMA) + version + b"\x81" + packed_name + b"\xc0"


def _int_keys(rng: random.Random, target: Target, ctx: Context) -> bytes:
    schema = target.schema
    body = {rng.randint(-5, 5): 1, **{k: v for k, v in body_of(valid_message(schema, rng, ctx)).items()}}
    return msgpack.packb([schema.SCHEMA, schema.VERSION, body], use_bin_type=True, strict_types=False)


def _ext(rng: random.Random, target: Target, ctx: Context) -> bytes:
    schema = target.schema
    body = body_of(valid_message(schema, rng, ctx))
    ext = msgpack.ExtType(rng.randint(0, 127), _random_bytes(rng, rng.randint(0, 16)))
    if rng.random() < 0.3:  # -1: msgpack's timestamp type, with a malformed length
        return b"\x93" + msgpack.packb(schema.SCHEMA) + msgpack.packb(schema.VERSION) + b"\xd5\xff\x00\x00"
    path = _pick(rng, body)
    if path is None:
        body["ext"] = ext
    else:
        _set(body, path, ext)
    return envelope(schema.SCHEMA, schema.VERSION, body)


def _unknown_schema(rng: random.Random, target: Target, ctx: Context) -> bytes:
    schema = target.schema
    name = rng.choice(("", schema.SCHEMA.upper(), schema.SCHEMA + ".v2", schema.SCHEMA.replace(".", "/"),
                       " " + schema.SCHEMA, schema.SCHEMA + "\x00", _text(rng, 40), "robot.cmd.*"))
    if name in codec.REGISTRY:
        name += "?"
    return envelope(name, schema.VERSION, body_of(valid_message(schema, rng, ctx)))


def _wrong_version(rng: random.Random, target: Target, ctx: Context) -> bytes:
    schema = target.schema
    version = rng.choice((0, -1, schema.VERSION + 1, schema.VERSION - 1, 2**32, -(2**63), 2**64 - 1))
    return envelope(schema.SCHEMA, version, body_of(valid_message(schema, rng, ctx)))


def _wrong_schema(rng: random.Random, target: Target, ctx: Context) -> bytes:
    other = rng.choice([m for m in msgs.ALL_MESSAGES if m is not target.schema])
    body = body_of(_examples()[other.SCHEMA]) if rng.random() < 0.5 else \
        body_of(valid_message(target.schema, rng, ctx))
    return envelope(other.SCHEMA, other.VERSION, body)


def _body(how: str) -> Callable[[random.Random, Target, Context], bytes]:
    return lambda rng, target, ctx: _mutate_body(rng, target, ctx, how)


Family = Callable[[random.Random, Target, Context], bytes]
FAMILIES: dict[str, Family] = {
    "random_bytes": _raw, "truncated": _truncated, "bitflip": _bitflip, "trailing_garbage": _trailing,
    "not_envelope": _not_envelope, "deep_nesting": _deep, "bad_utf8": _bad_utf8, "int_map_keys": _int_keys,
    "ext_type": _ext, "unknown_schema": _unknown_schema, "wrong_version": _wrong_version,
    "wrong_schema": _wrong_schema,
    **{f"body_{how}": _body(how) for how in ("nonfinite", "huge_number", "wrong_type", "missing_field",
                                              "extra_field", "huge_array", "huge_string", "deep_body")},
    "forged": _semantic,
}
# Relative weights; "forged" only where valid payloads may be sent (VALID_POLICY other than never).
WEIGHTS: dict[str, float] = {
    "random_bytes": 6, "truncated": 8, "bitflip": 6, "trailing_garbage": 3, "not_envelope": 5, "deep_nesting": 1,
    "bad_utf8": 2, "int_map_keys": 2, "ext_type": 2, "unknown_schema": 3, "wrong_version": 3, "wrong_schema": 4,
    "body_nonfinite": 8, "body_huge_number": 6, "body_wrong_type": 8, "body_missing_field": 4,
    "body_extra_field": 3, "body_huge_array": 3, "body_huge_string": 3, "body_deep_body": 1, "forged": 16,
}
# Families whose payloads never decode, whatever the key.
ALWAYS_MALFORMED = frozenset({"truncated", "trailing_garbage", "not_envelope", "deep_nesting", "bad_utf8",
                              "int_map_keys"})


def families_for(target: Target) -> list[str]:
    return [f for f in FAMILIES if f != "forged" or target.policy != "never"]


def _deferred(target: Target, data: bytes, ctx: Context) -> bool:
    if target.kind != "put" or "robot_bridge" not in target.receivers:
        return False
    decoded = decode_outcome(target, data)
    return isinstance(decoded, Message) and getattr(decoded, "epoch", -1) > ctx.epoch


def make(target: Target, family: str, rng: random.Random, ctx: Context) -> Payload:
    """One payload of ``family`` (drawn again until it is admissible on ``target``)."""
    for _ in range(200):
        data = FAMILIES[family](rng, target, ctx)
        try:
            outcome = expected(target, data, ctx)
        except Inadmissible:
            continue
        return Payload(data, family, outcome, _deferred(target, data, ctx))
    raise RuntimeError(f"{family} found no admissible payload for {target.name}")


def generate(target: Target, rng: random.Random, ctx: Context) -> Payload:
    names = families_for(target)
    family = rng.choices(names, weights=[WEIGHTS[n] for n in names])[0]
    return make(target, family, rng, ctx)


def oversized(target: Target) -> Payload:
    """One payload just over codec.MAX_PAYLOAD_BYTES (a valid envelope around a big byte string)."""
    schema = target.schema
    pad = codec.MAX_PAYLOAD_BYTES - 64
    data = envelope(schema.SCHEMA, schema.VERSION, {"pad": b"\x00" * pad})
    data += b"\x00" * max(0, codec.MAX_PAYLOAD_BYTES + 1 - len(data))
    return Payload(data, "oversized", "oversized")


def seeded_rng(seed: int, target: Target) -> random.Random:
    """The generator of one target: the same seed, the same payloads, whatever other targets run."""
    return random.Random(seed * 1_000_003 + zlib.crc32(target.name.encode()))


def stream(target: Target, count: int, seed: int, ctx: Context, oversized_count: int = 0):
    """``count`` payloads for ``target``: ``oversized_count`` oversized ones first, then drawn ones."""
    rng = seeded_rng(seed, target)
    for i in range(count):
        yield oversized(target) if i < oversized_count else generate(target, rng, ctx)

