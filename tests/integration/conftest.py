"""Fixtures for in-process integration tests: every service on one in-process Zenoh session."""

import time
from contextlib import ExitStack, contextmanager

import pytest
import zenoh

from selfvla.local_cell import local_cell
from services.common.config import load_config
from services.common.session import in_process_config


@pytest.fixture
def cell():
    return load_config(None)


@pytest.fixture
def session():
    s = zenoh.open(in_process_config())
    yield s
    s.close()


@pytest.fixture
def run_services(session, cell):
    """Start service classes in threads on the shared session; stops and closes them after the test."""
    with ExitStack() as stack:
        yield lambda *classes: stack.enter_context(start_all(session, cell, classes))


def start_all(session, cell, classes):
    """Run service classes built for ``cell`` in threads on ``session``; stop and close them afterwards
    (a context manager yielding the services)."""
    return _services_of(local_cell(cell, tuple(classes), session))


@contextmanager
def _services_of(running):
    with running as cell:
        yield cell.services


def wait_until(predicate, timeout=30.0, period=0.01):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(period)
    return predicate()
