"""The drop monitor over the whole carry (issue 12): armed from the lift to the release, the descent into
the tray included. Episodes with every service in one process, the simulated cell in fast pacing, the
scripted planner and corrector."""

import threading
import time

from schemas import codec
from schemas.messages import DropEvent, Mode, Perturbation, RobotState, SkillStatus
from services.skills.library import load_skill
from services.skills.service import LIBRARY_DIR

from .conftest import start_all
from .episodes import ALL, fast_cell, run_episode

ABOVE_TRAY, RELEASE = 0, 2  # the RAM skill's absolute waypoints: above the tray, the opening at the bottom


def ram_skill():
    return load_skill(LIBRARY_DIR / "ram_removal.json")


class Watch:
    """What the bus shows of one episode: drop events, and the TCP height with the monitor's state."""

    def __init__(self, session, cell, bridge):
        self.drops: list[DropEvent] = []
        self.samples: list[tuple[float, float, bool, str]] = []  # (t, TCP z, monitor armed, skill segment)
        self.status: SkillStatus | None = None
        self._bridge = bridge
        self._subs = [
            session.declare_subscriber(cell.keys.event_drop, lambda s: self.drops.append(
                codec.decode(bytes(s.payload), DropEvent))),
            session.declare_subscriber(cell.keys.robot_state, self._on_state),
            session.declare_subscriber(cell.keys.skills_status, self._on_status),
        ]

    def _on_state(self, sample) -> None:
        state = codec.decode(bytes(sample.payload), RobotState)
        segment = self.status.segment if self.status is not None else "none"
        self.samples.append((state.t, state.tcp_pose[2], self._bridge.core.monitor.armed, segment))

    def _on_status(self, sample) -> None:
        self.status = codec.decode(bytes(sample.payload), SkillStatus)

    def close(self) -> None:
        for sub in self._subs:
            sub.undeclare()


def test_the_release_in_the_tray_is_no_drop_and_the_descent_is_watched(session):
    skill = ram_skill()
    above_z, release_z = skill.absolute[ABOVE_TRAY].pose[2], skill.absolute[RELEASE].pose[2]
    cell = fast_cell()
    with start_all(session, cell, ALL) as services:
        watch = Watch(session, cell, services[0])
        try:
            report = run_episode(session, cell, "ram", seed=3)
        finally:
            watch.close()
        checks = services[0].status_extra()["drop_monitor_period_ms"]  # `bench sim`'s monitor period
    assert report.final_success, report
    assert checks is not None and checks["n"] > 10  # the armed monitor's checks were timed
    assert watch.drops == []  # the part pressed on the tray floor and the release: no drop
    placing = [s for s in watch.samples if s[3] == "place"]
    bottom = min(range(len(placing)), key=lambda i: placing[i][1])  # the release; then the arm goes up
    in_descent = [armed for _, z, armed, _ in placing[:bottom] if release_z + 0.005 < z < above_z - 0.02]
    assert in_descent and all(in_descent)  # armed all the way down...
    assert placing[bottom][1] < release_z + 0.002 and not watch.samples[-1][2]  # ...and not after


def test_a_part_lost_in_the_descent_is_a_drop_and_the_corrector_takes_over(session):
    skill = ram_skill()
    above_z, release_z = skill.absolute[ABOVE_TRAY].pose[2], skill.absolute[RELEASE].pose[2]
    cell = fast_cell(supervisor={"max_corrector_attempts": 1})
    with start_all(session, cell, ALL) as services:
        watch = Watch(session, cell, services[0])
        stop = threading.Event()

        def knock_in_the_descent():
            # halfway down from the pose above the tray: the placement segment, past its first waypoint
            halfway = (above_z + release_z) / 2
            while not stop.is_set():
                status, samples = watch.status, watch.samples
                if status is not None and status.segment == "place" and samples and samples[-1][1] < halfway \
                        and status.waypoint_index >= len(skill.relative) + ABOVE_TRAY:
                    session.put(cell.keys.sim_perturb, codec.encode(Perturbation(kind="knock_out", at="now")))
                    return
                time.sleep(0.002)

        knocker = threading.Thread(target=knock_in_the_descent, daemon=True)
        knocker.start()
        try:
            report = run_episode(session, cell, "ram", seed=3)
        finally:
            stop.set()
            knocker.join(timeout=5)
            watch.close()
    assert watch.drops, "no drop event for the part lost in the descent"
    drop = watch.drops[0]
    z_at_drop = min(watch.samples, key=lambda s: abs(s[0] - drop.t))[1]
    assert release_z < z_at_drop < above_z, (drop, z_at_drop)  # seen in the descent, before the release
    modes = [e.mode for e in report.timeline]
    assert modes[:3] == [Mode.PLANNER, Mode.SKILL, Mode.CORRECTOR], report
    assert "dropped" in report.timeline[1].note or report.corrector_attempts == 1, report
