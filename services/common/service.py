"""The service runtime every SELF-VLA process shares.

A :class:`Service` owns nothing but its wiring: typed subscriptions and queryables whose Zenoh callbacks
only put what arrived in the service's inbox and wake its loop (no decoding, no handler runs in a Zenoh
thread), a liveliness token ``alive/<service>``, a status queryable, counters of received and rejected
messages, and one loop that drains the inbox and calls the service's handlers and ``tick``. The loop
sleeps until a message arrives or its ``idle_wait_s`` runs out, so an idle service costs nothing and a
message is handled as soon as it arrives, not at the next turn of a polling loop. The service classes do
not care whether they share a process or a session with other services.
"""

from __future__ import annotations

import argparse
import logging
import os
import threading
import time
from collections import Counter, deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np
import zenoh

from schemas import codec
from schemas.errors import DecodeError
from schemas.keys import Keys
from schemas.messages import Message, ServiceStatus, StatusQuery
from services.common.config import CellConfig, Frozen, load_config
from services.common.lifetime import die_with_parent, stop_on_signals
from services.common.logs import log_event, setup_logging
from services.common.session import open_session

Handler = Callable[[str, Message], None]
QueryHandler = Callable[[Message], Message]


class RuntimeConfig(Frozen):
    # Longest the loop sleeps when no message is waiting (s): the resolution of ``tick``'s wall-clock
    # timers (a message wakes it at once). The services' timers are 0.5 s and longer; at 5 ms an idle
    # policy service took 3.4% of a core turning its loop, at 50 ms 0.8%.
    idle_wait_s: float = 0.05
    # Capacity of each subscription's inbox; the oldest sample is dropped beyond it.
    channel_capacity: int = 64


@dataclass
class Counters:
    received: int = 0
    rejected_by_reason: Counter = field(default_factory=Counter)
    last_error: str = ""

    @property
    def rejected(self) -> int:
        return sum(self.rejected_by_reason.values())


@dataclass
class _Subscription:
    key: str
    schemas: tuple[type[Message], ...]
    handler: Handler
    subscriber: Any
    inbox: deque  # (key, payload bytes), appended by Zenoh's thread


@dataclass
class _Queryable:
    key: str
    schema: type[Message]
    handler: QueryHandler
    queryable: Any
    counted: bool  # introspection queries do not count as received traffic
    inbox: deque  # queries, appended by Zenoh's thread


def _into(inbox: deque, wake: threading.Event, item: Callable[[Any], Any]) -> Callable[[Any], None]:
    """A Zenoh callback that only files what arrived and wakes the service's loop."""
    def arrived(sample: Any) -> None:
        inbox.append(item(sample))
        wake.set()
    return arrived


def _sample_bytes(sample: Any) -> tuple[str, bytes]:
    return str(sample.key_expr), sample.payload.to_bytes()


class Service:
    """Base of the five services. Subclasses set ``name``, declare wiring in ``__init__`` and may
    override :meth:`tick` (called every loop turn) and :meth:`status_extra`."""

    name: ClassVar[str] = "service"

    def __init__(self, session: zenoh.Session, cell: CellConfig, runtime: RuntimeConfig | None = None):
        self.session = session
        self.cell = cell
        self.keys: Keys = cell.keys
        self.runtime = runtime or RuntimeConfig()
        self.log = logging.getLogger(self.name)
        self.counters = Counters()
        self.started = time.monotonic()
        self._subs: list[_Subscription] = []
        self._queryables: list[_Queryable] = []
        self._publishers: dict[str, Any] = {}
        self._logged_kinds: set[tuple[str, str]] = set()
        self._token: Any = None
        self._liveliness: tuple[Any, deque, Callable[[str, bool], None]] | None = None
        self._wake = threading.Event()  # set by every arrival: the loop's sleep ends
        self.serve(self.keys.service_status(self.name), StatusQuery, self._status_reply, counted=False)

    # --- wiring ----------------------------------------------------------------------------------

    def subscribe(self, key: str, *schemas: type[Message], handler: Handler, capacity: int | None = None) -> None:
        inbox: deque = deque(maxlen=capacity or self.runtime.channel_capacity)
        subscriber = self.session.declare_subscriber(key, _into(inbox, self._wake, _sample_bytes))
        self._subs.append(_Subscription(key, schemas, handler, subscriber, inbox))

    def unsubscribe(self, key: str) -> None:
        """Undeclare every subscription on ``key`` (publishers then see no match, e.g. skip rendering)."""
        for sub in [s for s in self._subs if s.key == key]:
            sub.subscriber.undeclare()
            self._subs.remove(sub)

    def subscribed(self, key: str) -> bool:
        return any(s.key == key for s in self._subs)

    def watch_liveliness(self, key: str, handler: Callable[[str, bool], None]) -> None:
        """Call ``handler(service, alive)`` from the loop for every service (``key``: the cell's
        ``alive/*``) that declares or loses its liveliness token (those already alive first)."""
        inbox: deque = deque()  # every change counts: none is dropped
        change = _into(inbox, self._wake, lambda sample: (str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT))
        sub = self.session.liveliness().declare_subscriber(key, change, history=True)
        self._liveliness = (sub, inbox, handler)

    def drain_liveliness(self) -> int:
        """Hand the liveliness changes waiting in the inbox to the handler; returns how many."""
        if self._liveliness is None:
            return 0
        _sub, inbox, handler = self._liveliness
        handled = 0
        while inbox:
            key, alive = inbox.popleft()
            handled += 1
            self._guarded("liveliness", handler, self.keys.service_of_alive_key(key), alive)
        return handled

    def serve(self, key: str, schema: type[Message], handler: QueryHandler, counted: bool = True) -> None:
        inbox: deque = deque()
        queryable = self.session.declare_queryable(key, _into(inbox, self._wake, lambda query: query))
        self._queryables.append(_Queryable(key, schema, handler, queryable, counted, inbox))

    def publish(self, key: str, message: Message) -> None:
        publisher = self._publishers.get(key)
        if publisher is None:
            publisher = self._publishers[key] = self.session.declare_publisher(key)
        publisher.put(codec.encode(message))

    # --- bad input ---------------------------------------------------------------------------------

    def reject(self, key: str, kind: str, reason: str) -> None:
        """Count and log (once per key and kind) an input that will not be acted on."""
        self.counters.rejected_by_reason[kind] += 1
        self.counters.last_error = f"{key}: {kind}: {reason}"
        if (key, kind) not in self._logged_kinds:
            self._logged_kinds.add((key, kind))
            log_event(self.log, logging.WARNING, "rejected input", key=key, kind=kind, reason=reason)

    # --- loop --------------------------------------------------------------------------------------

    def poll(self) -> int:
        """Drain every channel once; returns the number of messages handled."""
        handled = self.drain_liveliness() + self.drain()
        for q in self._queryables:
            while q.inbox:
                handled += 1
                self._answer(q.inbox.popleft(), q)
        return handled

    def drain(self, keys: frozenset[str] | None = None) -> int:
        """Drain the subscriptions (only those on ``keys``, if given) in their order of declaration."""
        handled = 0
        for sub in self._subs:
            if keys is not None and sub.key not in keys:
                continue
            while sub.inbox:
                handled += 1
                self._dispatch(*sub.inbox.popleft(), sub)
        return handled

    def discard(self, key: str) -> int:
        """Drop what waits unhandled in the inbox of the subscription on ``key`` (e.g. samples of a clock
        that has just been restarted); returns how many."""
        dropped = 0
        for sub in self._subs:
            if sub.key == key:
                dropped += len(sub.inbox)
                sub.inbox.clear()
        return dropped

    def _dispatch(self, key: str, payload: bytes, sub: _Subscription) -> None:
        try:
            message = codec.decode(payload, *sub.schemas)
        except DecodeError as exc:
            self.reject(key, exc.kind, exc.reason)
            return
        self.counters.received += 1
        self._guarded(key, sub.handler, key, message)

    def _answer(self, query: Any, q: _Queryable) -> None:
        key = str(query.key_expr)
        try:
            payload = query.payload.to_bytes() if query.payload is not None else codec.encode(q.schema())
            request = codec.decode(payload, q.schema)
        except DecodeError as exc:
            self.reject(key, exc.kind, exc.reason)
            query.reply_err(f"{exc.kind}: {exc.reason}")
            query.drop()
            return
        except Exception as exc:  # a schema without defaults cannot stand for an empty query
            self.reject(key, "invalid", f"empty query: {exc}")
            query.reply_err("empty query")
            query.drop()
            return
        self.counters.received += q.counted
        reply = self._guarded(key, q.handler, request)
        if reply is not None:
            query.reply(q.key, codec.encode(reply))
        else:
            query.reply_err("internal error, see the service log")
        query.drop()

    def _guarded(self, key: str, fn: Callable, *args):
        """A handler's bug must not take the service down: count it, log it, keep running."""
        try:
            return fn(*args)
        except Exception as exc:
            self.counters.rejected_by_reason["handler_error"] += 1
            self.counters.last_error = f"{key}: {type(exc).__name__}: {exc}"
            self.log.exception("handler failed", extra={"fields": {"key": key}})
            return None

    def tick(self, now: float) -> None:
        """Periodic work of the service; called every loop turn with ``time.monotonic()``."""

    def idle_wait_s(self, now: float) -> float:
        """How long the loop may sleep when no message is waiting, before ``tick`` is due again (s)."""
        return self.runtime.idle_wait_s

    def announce(self) -> None:
        """Declare the liveliness token: the service is wired and about to serve."""
        if self._token is None:
            self._token = self.session.liveliness().declare_token(self.keys.alive(self.name))

    def run(self, stop: threading.Event) -> None:
        self.announce()
        try:
            while not stop.is_set():
                handled = self.poll()
                now = time.monotonic()
                self._guarded("tick", self.tick, now)
                if not handled:
                    wait = self.idle_wait_s(now)
                    if wait > 0.0:
                        self._wake.wait(wait)  # an arrival meanwhile (even during the tick) ends it at once
                    self._wake.clear()  # anything filed before this is handled by the next poll
        finally:
            self.shutdown()

    def shutdown(self) -> None:
        """Release what the loop's thread owns (e.g. GL contexts); runs in that thread as the loop ends."""

    def start_thread(self) -> tuple[threading.Thread, threading.Event]:
        """Run the loop in a thread (for in-process integration tests)."""
        stop = threading.Event()
        thread = threading.Thread(target=self.run, args=(stop,), name=self.name, daemon=True)
        thread.start()
        return thread, stop

    def close(self) -> None:
        if self._liveliness is not None:
            self._liveliness[0].undeclare()
            self._liveliness = None
        for sub in self._subs:
            sub.subscriber.undeclare()
        for q in self._queryables:
            q.queryable.undeclare()
        for pub in self._publishers.values():
            pub.undeclare()
        if self._token is not None:
            self._token.undeclare()
            self._token = None

    # --- status ------------------------------------------------------------------------------------

    def status_extra(self) -> dict[str, Any]:
        return {}

    def status(self) -> ServiceStatus:
        return ServiceStatus(
            service=self.name, uptime_s=time.monotonic() - self.started, received=self.counters.received,
            rejected=self.counters.rejected, rejected_by_reason=dict(self.counters.rejected_by_reason),
            last_error=self.counters.last_error[:1000], extra=self.status_extra())

    def _status_reply(self, _query: Message) -> ServiceStatus:
        return self.status()


def percentiles(values) -> dict[str, float] | None:
    """Count, p50, p90, p99 and max of ``values`` (Nones left out; rounded to 3 decimals), for a status or
    a benchmark; None when there are none."""
    x = np.asarray([v for v in values if v is not None], dtype=float)
    if not x.size:
        return None
    return {"n": int(x.size), "p50": round(float(np.percentile(x, 50)), 3),
            "p90": round(float(np.percentile(x, 90)), 3), "p99": round(float(np.percentile(x, 99)), 3),
            "max": round(float(x.max()), 3)}


def run_main(service_cls: type[Service], argv: list[str] | None = None,
             configure: Callable[[CellConfig], CellConfig] | None = None) -> int:
    """``python -m services.<name> --config FILE``: open the session, run until SIGTERM/SIGINT."""
    parser = argparse.ArgumentParser(prog=f"python -m services.{service_cls.name}")
    parser.add_argument("--config", help="cell config file (YAML); default: built-in single-host sim")
    parser.add_argument("--log-level", default="INFO")
    args = parser.parse_args(argv)
    log = setup_logging(service_cls.name, args.log_level)
    if os.environ.get("SUPERVISOR_ENABLED"):  # supervisord gone (even SIGKILLed): stop (the bridge: the arm)
        die_with_parent()
    cell = load_config(args.config)
    if configure is not None:
        cell = configure(cell)
    stop = stop_on_signals()
    session = open_session(cell, "service")
    try:
        service = service_cls(session, cell)
        log_event(log, logging.INFO, "service started", cell=cell.cell)
        service.run(stop)
        service.close()
    finally:
        session.close()
    log_event(log, logging.INFO, "service stopped")
    return 0
