"""The carry's failures drawn from the episode's seed: one distribution for the evaluation, the recorder
and the benchmarks (the supervisor draws, the simulated cell applies)."""

import numpy as np
import pytest

from services.common.carry_failure import AT_M, FORCE_N, FRICTION_SCALE, SPEED_M_S, STROKE_M, draw_carry_failure


def test_the_same_seed_and_phase_give_the_same_failure_and_other_seeds_others():
    assert draw_carry_failure(7, "any") == draw_carry_failure(7, "any")
    assert len({draw_carry_failure(s, "transport").model_dump_json() for s in range(20)}) == 20


@pytest.mark.parametrize("phase", ["lift", "transport", "descent"])
def test_a_phase_draws_within_its_ranges(phase):
    failures = [draw_carry_failure(s, phase) for s in range(200)]
    assert {f.phase for f in failures} == {phase}
    lo, hi = AT_M[phase]
    assert all(lo <= f.at_m <= hi for f in failures)
    pushes = [f for f in failures if f.kind == "push"]
    for f in pushes:
        assert abs(np.linalg.norm(f.direction) - 1.0) < 1e-9
        assert SPEED_M_S[0] <= f.speed_m_s <= SPEED_M_S[1] and STROKE_M[0] <= f.stroke_m <= STROKE_M[1]
        assert FORCE_N[0] <= f.force_n <= FORCE_N[1]
    # directions over the whole sphere: every octant of the tool frame
    assert len({tuple(np.sign(f.direction)) for f in pushes}) == 8
    slips = [f for f in failures if f.kind == "slip"]
    assert all(FRICTION_SCALE[0] <= f.friction_scale <= FRICTION_SCALE[1] for f in slips)
    if phase == "lift":
        assert 60 < len(slips) < 140  # the lift's failures: pushes and slips
    else:
        assert not slips  # a loss of grip is the lift's


def test_any_phase_draws_all_three():
    phases = [draw_carry_failure(s, "any").phase for s in range(300)]
    assert all(80 < phases.count(p) < 120 for p in ("lift", "transport", "descent"))
