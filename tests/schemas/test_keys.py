import pytest

from schemas.keys import SERVICES, Keys


def test_keys_are_rooted_at_cell():
    k = Keys("cellA")
    keys = [k.robot_state, k.robot_obs, k.cmd_servo, k.cmd_path, k.cmd_gripper, k.cmd_stop, k.event_drop,
            k.skills_invoke, k.skills_status, k.planner_stop, k.corrector_stop, k.supervisor_mode,
            k.supervisor_ctl, k.supervisor_status, k.sim_truth, k.alive("robot_bridge"),
            k.service_status("planner")]
    assert all(key.startswith("selfvla/cellA/") for key in keys)
    assert len(set(keys)) == len(keys)
    assert k.cmd_servo == "selfvla/cellA/robot/cmd/servo"
    assert k.planner_stop == "selfvla/cellA/planner/stop"


def test_alive_round_trip():
    k = Keys()
    for s in SERVICES:
        assert k.service_of_alive_key(k.alive(s)) == s
    with pytest.raises(ValueError):
        k.service_of_alive_key("selfvla/other/alive/x")


@pytest.mark.parametrize("bad", ["", "a/b", "a*", "x y", "$"])
def test_bad_chunks_rejected(bad):
    with pytest.raises(ValueError):
        Keys(bad)
    with pytest.raises(ValueError):
        Keys().alive(bad)
