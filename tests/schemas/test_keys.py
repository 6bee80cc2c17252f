import pytest

from schemas.keys import KEY_TABLE, SERVICES, Keys, key_pattern


def _key(keys: Keys, name: str) -> str:
    builder = getattr(keys, name)
    return builder("planner") if callable(builder) else builder


def test_keys_are_rooted_at_cell():
    k = Keys("cellA")
    keys = [_key(k, row.name) for row in KEY_TABLE]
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


def test_table_patterns_are_the_built_keys():
    k = Keys()
    for row in KEY_TABLE:
        pattern = key_pattern(row.name).replace("<service>", "planner")
        assert _key(k, row.name) == f"selfvla/cell0/{pattern}"
