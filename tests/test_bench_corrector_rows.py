"""`selfvla bench corrector` rows: a part that comes to rest in the tray by itself while the corrector
runs out of time is a final success, not a regrasp."""

from schemas.messages import EpisodeReport, Mode, TimelineEntry
from selfvla.bench_corrector import by_failure, correction_row


def _report(modes: list[Mode], ended_because: str) -> EpisodeReport:
    timeline = [TimelineEntry(mode=m, t_start=float(i), t_end=float(i + 1)) for i, m in enumerate(modes)]
    return EpisodeReport(episode_id="e1", task="ram", mode="selfvla", planner="torch", corrector="torch", seed=1,
                         approaching=True, disassembly=True, final_success=True, duration_s=float(len(modes)),
                         ended_because=ended_because, timeline=timeline, corrector_attempts=1)


def test_a_part_in_the_tray_by_itself_is_recovered_but_not_regrasped():
    by_itself = correction_row(1, _report([Mode.PLANNER, Mode.SKILL, Mode.CORRECTOR, Mode.FAILED],
                                          "corrector time limit: no stop token in 90.0 s"))
    regrasped = correction_row(2, _report([Mode.PLANNER, Mode.SKILL, Mode.CORRECTOR, Mode.SKILL, Mode.DONE],
                                          "skill done: placement path finished"))
    assert by_itself["recovered"] and not by_itself["regrasped"]
    assert regrasped["recovered"] and regrasped["regrasped"]
    assert by_failure([by_itself, regrasped])["fixed"] == {"trials": 2, "dropped": 2, "recovered": 2, "regrasped": 1,
                                                          "gave_up": 0}
