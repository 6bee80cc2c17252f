"""Helpers of the episode tests: a cell config in fast pacing, and one episode run through the CLI's
control queries."""

from schemas.messages import EpisodeReport
from selfvla.ctl import start_episode, wait_for_report
from selfvla.local_cell import service_classes
from services.common.config import CellConfig, load_config

ALL = service_classes()


def fast_cell(**services) -> CellConfig:
    base = load_config(None)
    sections = {"robot_bridge": {"pacing": "fast"}}
    for name, extra in services.items():
        sections.setdefault(name, {}).update(extra)
    return base.model_copy(update={"services": sections})


def run_episode(session, cell, task, seed, options=None, timeout=600) -> EpisodeReport:
    """One episode through the control queries, as the CLI runs it; its report."""
    reply = start_episode(session, cell, task, "selfvla", seed, options, wait_ready_s=60.0)
    assert reply.ok, reply.message
    return wait_for_report(session, cell, reply.episode_id, timeout)
