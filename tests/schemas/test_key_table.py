"""The key table (schemas.keys.KEY_TABLE) is the truth about the wiring: the design document shows it as
generated, its messages exist, and every service declares, publishes and asks for exactly the keys it
lists for that service.

A service's wiring is read in two ways, and the union is compared with the table:
- declared: each service class is built on a Zenoh session that records every declaration (subscriber,
  publisher, queryable, liveliness token and subscriber, get); the policies are also handed control
  once, because they subscribe to observations only while they hold it;
- sent at run time: the modules defining the service's classes (its MRO) are scanned for calls such as
  ``self.publish(self.keys.X, ..)`` or ``self.request(self.keys.X, ..)`` (a publisher is declared on first
  publication only, a request made only when needed).
"""

from __future__ import annotations

import ast
import inspect
import time
from pathlib import Path

import pytest
import zenoh

from schemas import codec, messages
from schemas.keys import KEY_TABLE, NOT_ON_THE_WIRE, SERVICES, TOOLS, Keys, key_table_markdown
from schemas.messages import Message, Mode, ModeAnnouncement
from services.common.config import load_config
from services.common.service import Service
from services.common.session import in_process_config

DOC = Path(__file__).resolve().parents[2] / "docs" / "architecture.md"
BEGIN, END = "<!-- key-table:begin -->", "<!-- key-table:end -->"
ROWS = {row.name: row for row in KEY_TABLE}

# What a call with a key as its first argument does with it: (kind, side); side "pub" is the table's
# publishers (put, get, token), "sub" its subscribers (subscriber, queryable, liveliness watcher).
CALLS = {"publish": ("put", "pub"), "declare_publisher": ("put", "pub"), "subscribe": ("put", "sub"),
         "declare_subscriber": ("put", "sub"), "serve": ("query", "sub"), "declare_queryable": ("query", "sub"),
         "request": ("query", "pub"), "get": ("query", "pub"), "declare_token": ("liveliness", "pub")}


# --- the table itself --------------------------------------------------------------------------------


def test_the_document_shows_the_generated_table():
    text = DOC.read_text()
    assert text.count(BEGIN) == 1 and text.count(END) == 1, f"{DOC} needs one {BEGIN} ... {END} block"
    shown = text.split(BEGIN, 1)[1].split(END, 1)[0].strip()
    assert shown == key_table_markdown().strip(), \
        "docs/architecture.md's key table is stale: paste the output of `python -m schemas.keys --markdown`"


def test_rows_name_real_messages_and_known_parties():
    assert len(ROWS) == len(KEY_TABLE), "one row per key"
    for row in KEY_TABLE:
        for name in (row.schema, row.reply):
            if name is not None:
                cls = getattr(messages, name, None)
                assert isinstance(cls, type) and issubclass(cls, Message), f"{row.name}: no message {name}"
        assert (row.schema is None) == (row.kind == "liveliness"), row.name
        assert (row.reply is not None) == (row.kind == "query"), row.name
        assert set(row.publishers) | set(row.subscribers) <= {*SERVICES, TOOLS}, row.name


def test_every_key_the_builder_makes_is_in_the_table():
    builders = {name for name, _ in inspect.getmembers(Keys) if not name.startswith("_")} - {"cell"}
    assert builders - NOT_ON_THE_WIRE == set(ROWS)


# --- the services against the table --------------------------------------------------------------


class _RecordingLiveliness:
    def __init__(self, liveliness, seen: set):
        self._liveliness, self._seen = liveliness, seen

    def declare_token(self, key, *args, **kwargs):
        self._seen.add(("liveliness", "pub", str(key)))
        return self._liveliness.declare_token(key, *args, **kwargs)

    def declare_subscriber(self, key, *args, **kwargs):
        self._seen.add(("liveliness", "sub", str(key)))
        return self._liveliness.declare_subscriber(key, *args, **kwargs)

    def get(self, key, *args, **kwargs):
        self._seen.add(("liveliness", "sub", str(key)))
        return self._liveliness.get(key, *args, **kwargs)


class _RecordingSession:
    """A Zenoh session that notes every key declared or asked on it, and otherwise is the session."""

    def __init__(self, session: zenoh.Session):
        self._session = session
        self.seen: set[tuple[str, str, str]] = set()  # (kind, side, key)

    def __getattr__(self, name):
        attr = getattr(self._session, name)
        if name not in CALLS:
            return attr

        def recorded(key, *args, **kwargs):
            kind, side = CALLS[name]
            self.seen.add((kind, side, str(key)))
            return attr(key, *args, **kwargs)
        return recorded

    def liveliness(self):
        return _RecordingLiveliness(self._session.liveliness(), self.seen)


def _row_of_key(keys: Keys) -> dict[str, str]:
    out = {}
    for name in ROWS:
        if name in ("alive", "service_status"):
            for service in (*SERVICES, "*"):
                out[getattr(keys, name)(service)] = name
        else:
            out[getattr(keys, name)] = name
    return out


def _key_name(node: ast.expr, role: str) -> str | None:
    """``self.keys.X``, ``k.X``, ``keys.X(...)`` -> X (``policy_stop`` -> the role's stop key)."""
    if isinstance(node, ast.Call):
        node = node.func
    if not isinstance(node, ast.Attribute):
        return None
    owner = node.value
    if (isinstance(owner, ast.Attribute) and owner.attr == "keys") or \
            (isinstance(owner, ast.Name) and owner.id in ("k", "keys")):
        return f"{role}_stop" if node.attr == "policy_stop" else node.attr
    return None


def _sent_in_source(service: Service) -> set[tuple[str, str, str]]:
    """(kind, side, row name) of every key call in the modules of the service's classes."""
    role = getattr(service, "role", service.name)
    files = {inspect.getsourcefile(cls) for cls in type(service).__mro__
             if cls.__module__.startswith(("services.", "vla."))}
    found = set()
    for file in files:
        for node in ast.walk(ast.parse(Path(file).read_text())):
            if isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute) and node.func.attr in CALLS \
                    and node.args and (name := _key_name(node.args[0], role)) is not None:
                kind, side = CALLS[node.func.attr]
                found.add(("liveliness" if name == "alive" else kind, side, name))
    return found


def _declared(service: Service, recorder: _RecordingSession, keys: Keys) -> set[tuple[str, str, str]]:
    rows = _row_of_key(keys)
    out = set()
    for kind, side, key in recorder.seen:
        name = rows.get(key, f"<not in the key table: {key}>")
        out.add(("liveliness" if name == "alive" else kind, side, name))
    return out


def _expected(service: str) -> set[tuple[str, str, str]]:
    return ({(r.kind, "pub", r.name) for r in KEY_TABLE if service in r.publishers}
            | {(r.kind, "sub", r.name) for r in KEY_TABLE if service in r.subscribers})


def _hand_control(session, keys: Keys, policies: list[Service]) -> None:
    """Announce each policy's mode in turn and let every policy see it (they subscribe to images then)."""
    for epoch, (mode, role) in enumerate(((Mode.PLANNER, "planner"), (Mode.CORRECTOR, "corrector")), start=1):
        announcement = ModeAnnouncement(mode=mode, epoch=epoch, controller=role, t=0.0)
        session.put(keys.supervisor_mode, codec.encode(announcement))
        deadline = time.monotonic() + 5.0
        while not all(p.mode is not None and p.mode.epoch == epoch for p in policies):
            assert time.monotonic() < deadline, "the policies did not receive the mode announcement"
            for p in policies:
                p.poll()
            time.sleep(0.001)


@pytest.fixture(scope="module")
def wiring():
    """Each service's wiring, (kind, side, row name), from its declarations and its source."""
    from services.corrector.service import CorrectorService
    from services.planner.service import PlannerService
    from services.robot_bridge.service import BridgeService
    from services.skills.service import SkillsService
    from services.supervisor.service import SupervisorService

    cell = load_config(None)
    session = zenoh.open(in_process_config())
    built = []
    try:
        for cls in (BridgeService, SkillsService, SupervisorService, PlannerService, CorrectorService):
            recorder = _RecordingSession(session)
            service = cls(recorder, cell)
            service.announce()
            built.append((service, recorder))
        by_name = {s.name: s for s, _ in built}
        _hand_control(session, cell.keys, [by_name["planner"], by_name["corrector"]])
        yield {s.name: _declared(s, r, cell.keys) | _sent_in_source(s) for s, r in built}
    finally:
        for service, _ in built:
            service.close()
            service.shutdown()
        session.close()


def test_the_table_covers_the_five_services(wiring):
    assert set(wiring) == set(SERVICES)


@pytest.mark.parametrize("service", SERVICES)
def test_a_service_uses_exactly_the_keys_the_table_gives_it(wiring, service):
    actual, expected = wiring[service], _expected(service)
    assert not actual - expected, f"{service} uses keys the table does not give it (kind, side, key): " \
                                  f"{sorted(actual - expected)}"
    assert not expected - actual, f"the table gives {service} keys it does not use (kind, side, key): " \
                                  f"{sorted(expected - actual)}"


def test_the_recorder_listens_only_where_the_table_lets_tools_listen():
    """The bus recorder is a tool: every key it subscribes to lists tools among its receivers."""
    from vla.data.recorder import BusRecorder

    cell = load_config(None)
    session = zenoh.open(in_process_config())
    try:
        recorder = _RecordingSession(session)
        BusRecorder(recorder, cell.keys).close()
    finally:
        session.close()
    rows = _row_of_key(cell.keys)
    heard = {rows.get(key, f"<not in the key table: {key}>") for kind, side, key in recorder.seen if side == "sub"}
    assert heard, "the recorder subscribed to nothing"
    unlisted = sorted(name for name in heard if name not in ROWS or TOOLS not in ROWS[name].subscribers)
    assert not unlisted, f"the recorder listens on keys whose row does not list {TOOLS}: {unlisted}"


def test_the_source_scan_finds_key_uses():
    """The scanner itself: the call forms the services use are recognised, others are not."""
    code = ("self.publish(self.keys.robot_state, m)\nself.publish(k.event_drop, m)\n"
            "self.service.request(self.service.keys.skills_select, m, T)\n"
            "self.publish(self.keys.policy_stop(self.role), m)\nself.reject(self.keys.cmd_all, 'x', 'y')\n")
    calls = [n for n in ast.walk(ast.parse(code)) if isinstance(n, ast.Call) and n.func.attr in CALLS]
    names = {(n.func.attr, _key_name(n.args[0], "planner")) for n in calls}
    assert names == {("publish", "robot_state"), ("publish", "event_drop"), ("request", "skills_select"),
                     ("publish", "planner_stop")}
