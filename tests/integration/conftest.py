"""Fixtures for in-process integration tests: every service on one in-process Zenoh session."""

import time
from contextlib import contextmanager

import pytest
import zenoh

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
    running = []

    def start(*classes):
        services = [cls(session, cell) for cls in classes]
        for svc in services:
            running.append((svc, *svc.start_thread()))
        return services

    yield start
    for svc, thread, stop in running:
        stop.set()
        thread.join(timeout=5)
        svc.close()


@contextmanager
def start_all(session, cell, classes):
    """Run service classes built for ``cell`` in threads; stop and close them afterwards."""
    services = [cls(session, cell) for cls in classes]
    running = [(svc, *svc.start_thread()) for svc in services]
    try:
        yield services
    finally:
        for svc, thread, stop in running:
            stop.set()
            thread.join(timeout=10)
            svc.close()


def wait_until(predicate, timeout=30.0, period=0.01):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(period)
    return predicate()
