"""A whole cell in this process: every service on one in-process Zenoh session, each in its own thread.

The services are the same classes supervisord runs as processes (they do not care whether they share a
process); recording, evaluation and benchmarks drive and observe them through the bus exactly as they
would a cell of processes, only without the process start-up and the network.
"""

from __future__ import annotations

import contextlib
import threading
from collections.abc import Iterator
from dataclasses import dataclass

import zenoh

from services.common.config import CellConfig
from services.common.logs import terminal_logging
from services.common.service import Service
from services.common.session import in_process_config


def service_classes() -> tuple[type[Service], ...]:
    """The five services, by their public entry points (imported here: each pulls in its own stack)."""
    from services.corrector.service import CorrectorService
    from services.planner.service import PlannerService
    from services.robot_bridge.service import BridgeService
    from services.skills.service import SkillsService
    from services.supervisor.service import SupervisorService

    return BridgeService, SkillsService, SupervisorService, PlannerService, CorrectorService


@dataclass
class LocalCell:
    session: zenoh.Session
    cell: CellConfig
    services: list[Service]

    def service(self, name: str) -> Service:
        return next(s for s in self.services if s.name == name)


@contextlib.contextmanager
def local_cell(cell: CellConfig, classes: tuple[type[Service], ...] | None = None,
               session: zenoh.Session | None = None) -> Iterator[LocalCell]:
    """Start ``classes`` (default: all five services) for ``cell`` on ``session`` (default: a new
    in-process one); stop, join and close them, and the session if it is ours, on the way out."""
    terminal_logging()
    own = session is None
    session = session if session is not None else zenoh.open(in_process_config())
    services: list[Service] = []
    running: list[tuple[Service, threading.Thread, threading.Event]] = []
    try:
        for cls in classes or service_classes():
            services.append(cls(session, cell))
        running = [(svc, *svc.start_thread()) for svc in services]
        yield LocalCell(session, cell, services)
    finally:
        for _, _, stop in running:
            stop.set()
        for _svc, thread, _ in running:
            thread.join(timeout=10)
        for svc in services:
            svc.close()
        if own:
            session.close()
