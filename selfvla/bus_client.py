"""What tools (the control CLI, benchmarks, tests) use to talk to a running cell as a Zenoh client."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from typing import TypeVar

import zenoh

from schemas import codec
from schemas.errors import DecodeError, SelfVlaError
from schemas.keys import SERVICES
from schemas.messages import Message, ServiceStatus, StatusQuery
from services.common.config import CellConfig
from services.common.session import open_session

M = TypeVar("M", bound=Message)


class CellUnreachable(SelfVlaError):
    """No answer from the cell."""


@contextmanager
def tool_session(cell: CellConfig) -> Iterator[zenoh.Session]:
    try:
        session = open_session(cell, "tool")
    except zenoh.ZError as exc:
        raise CellUnreachable(f"cannot reach the cell at {cell.zenoh.endpoint}: {exc}") from None
    try:
        yield session
    finally:
        session.close()


def alive_services(session: zenoh.Session, cell: CellConfig, timeout_s: float = 1.0) -> set[str]:
    keys = cell.keys
    alive = set()
    for reply in session.liveliness().get(keys.alive(), timeout=timeout_s):
        if reply.ok is not None:
            alive.add(keys.service_of_alive_key(str(reply.ok.key_expr)))
    return alive


def query(session: zenoh.Session, key: str, request: Message, reply_type: type[M], timeout_s: float) -> M:
    """One request, one typed reply; raises CellUnreachable when nobody answers in time."""
    for reply in session.get(key, payload=codec.encode(request), timeout=timeout_s):
        if reply.ok is not None:
            try:
                return codec.decode(reply.ok.payload.to_bytes(), reply_type)
            except DecodeError as exc:
                raise CellUnreachable(f"bad reply on {key}: {exc}") from None
        raise CellUnreachable(f"{key} answered with an error: {reply.err.payload.to_string()}")
    raise CellUnreachable(f"no answer on {key} within {timeout_s} s")


def cell_status(session: zenoh.Session, cell: CellConfig, timeout_s: float = 2.0) -> dict:
    """Every service: alive (from liveliness, not the process table), counters, last error."""
    alive = alive_services(session, cell)
    services: dict[str, dict] = {}
    for name in SERVICES:
        entry: dict = {"alive": name in alive, "received": None, "rejected": None, "last_error": None}
        if name in alive:
            try:
                st = query(session, cell.keys.service_status(name), StatusQuery(), ServiceStatus, timeout_s)
                entry.update(received=st.received, rejected=st.rejected, last_error=st.last_error,
                             uptime_s=round(st.uptime_s, 2), rejected_by_reason=st.rejected_by_reason,
                             extra=st.extra)
            except CellUnreachable as exc:
                entry["last_error"] = str(exc)
        services[name] = entry
    missing = [n for n, e in services.items() if not e["alive"]]
    return {"cell": cell.cell, "endpoint": cell.zenoh.endpoint, "ok": not missing, "missing": missing,
            "services": services}


def wait_for_services(cell: CellConfig, names: list[str], timeout_s: float) -> list[str]:
    """Wait until every named service's liveliness token is seen; returns the missing ones."""
    import time

    deadline = time.monotonic() + timeout_s
    missing = list(names)
    while time.monotonic() < deadline:
        try:
            with tool_session(cell) as session:
                while time.monotonic() < deadline:
                    missing = [n for n in names if n not in alive_services(session, cell, timeout_s=0.5)]
                    if not missing:
                        return []
                    time.sleep(0.2)
        except CellUnreachable:
            time.sleep(0.5)  # the router is not up yet
    return missing
