"""Helpers of the episode tests: a cell config in fast pacing, and one episode run through the CLI's
control queries."""

import time

from schemas.messages import ControlReply, ControlRequest, EpisodeReport
from selfvla.bus_client import query
from services.common.config import CellConfig, load_config
from services.corrector.service import CorrectorService
from services.planner.service import PlannerService
from services.robot_bridge.service import BridgeService
from services.skills.service import SkillsService
from services.supervisor.service import SupervisorService

ALL = (BridgeService, SkillsService, SupervisorService, PlannerService, CorrectorService)


def fast_cell(**services) -> CellConfig:
    base = load_config(None)
    sections = {"robot_bridge": {"pacing": "fast"}}
    for name, extra in services.items():
        sections.setdefault(name, {}).update(extra)
    return base.model_copy(update={"services": sections})


def run_episode(session, cell, task, seed, options=None, timeout=600) -> EpisodeReport:
    ctl = cell.keys.supervisor_ctl
    request = ControlRequest(command="run", task=task, seed=seed, options=options or {})
    deadline = time.monotonic() + 60.0
    # Services started a moment ago may not have declared their liveliness yet: the supervisor
    # refuses the run until they have, so ask again until then.
    while not (reply := query(session, ctl, request, ControlReply, 10.0)).ok \
            and reply.message.startswith("services not alive") and time.monotonic() < deadline:
        time.sleep(0.2)
    assert reply.ok, reply.message
    episode = reply.episode_id
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        status = query(session, ctl, ControlRequest(command="status"), ControlReply, 5.0)
        if status.report is not None and status.report.episode_id == episode:
            return status.report
        time.sleep(0.2)
    raise AssertionError(f"episode {episode} did not finish in {timeout} s")
