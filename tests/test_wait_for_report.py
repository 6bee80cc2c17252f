"""`wait_for_report` (demo, eval, record wait on it) asks the supervisor again when a status query goes
unanswered (the supervisor busy in a blocking request, or restarting), and gives up only once it has not
answered for ``unreachable_s``."""

import time

import pytest
import zenoh

from schemas import codec
from schemas.examples import all_examples
from schemas.messages import ControlReply, ControlRequest, EpisodeReport
from selfvla.bus_client import CellUnreachable
from selfvla.ctl import wait_for_report
from services.common.config import load_config
from services.common.session import in_process_config

REPORT = next(m for m in all_examples() if isinstance(m, EpisodeReport))


@pytest.fixture
def bus():
    session = zenoh.open(in_process_config())
    yield session, load_config(None)
    session.close()


def _supervisor(session, cell, unanswered: int):
    """A supervisor's ctl key that leaves the first ``unanswered`` queries without a reply."""
    asked = []

    def on_query(query) -> None:
        asked.append(codec.decode(query.payload.to_bytes(), ControlRequest).command)
        if len(asked) > unanswered:
            query.reply(query.key_expr, codec.encode(ControlReply(ok=True, report=REPORT)))

    return session.declare_queryable(cell.keys.supervisor_ctl, on_query), asked


def test_an_unanswered_status_query_is_asked_again(bus):
    session, cell = bus
    queryable, asked = _supervisor(session, cell, unanswered=2)
    try:
        report = wait_for_report(session, cell, REPORT.episode_id, 30.0, poll_timeout_s=0.2, unreachable_s=10.0)
    finally:
        queryable.undeclare()
    assert report == REPORT and asked == ["status"] * 3


def test_a_supervisor_that_never_answers_gives_up_after_unreachable_s(bus):
    session, cell = bus
    queryable, asked = _supervisor(session, cell, unanswered=10**6)
    start = time.monotonic()
    try:
        with pytest.raises(CellUnreachable, match="did not answer for 1 s"):
            wait_for_report(session, cell, REPORT.episode_id, 60.0, poll_timeout_s=0.2, unreachable_s=1.0)
    finally:
        queryable.undeclare()
    assert 1.0 <= time.monotonic() - start < 30.0 and len(asked) >= 2
