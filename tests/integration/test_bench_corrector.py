"""`selfvla bench corrector`: knock-outs on an in-process cell, the corrector's recovery summarised."""

from selfvla.bench_corrector import corrector_probe


def test_the_probe_knocks_the_part_out_and_reports_the_scripted_correctors_recovery():
    result = corrector_probe("ram", trials=1, seed=3, corrector="scripted", progress=False, knock_out="placement")
    (row,) = result["episodes"]
    assert row["dropped"] and result["dropped"] == 1  # the knock-out was seen: a corrector phase
    assert row["recovered"] and row["final_success"] and result["recovered"] == 1  # the privileged operator
    assert row["regrasped"] and result["regrasped"] == 1  # the resumed skill placed it
    assert result["by_failure"]["fixed"] == {"trials": 1, "dropped": 1, "recovered": 1, "regrasped": 1, "gave_up": 0}
    assert row["recover_s"] > 0.0 and row["corrector_attempts"] >= 1
    assert result["recovery_rate"] == 1.0 and result["time_to_recover_s"]["p50"] == row["recover_s"]
    assert result["corrector"] == "scripted" and result["checkpoint"] is None and result["inference_ms"]
