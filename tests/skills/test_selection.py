import pytest

from services.skills.selection import SelectionConfig, SelectionError, SkillSelector, TextEncoder, similarity

from .factory import make_skill

CPU = ("Extract (remove) the CPU processor from its LGA socket: unhook the retention lever, lift the "
       "load bracket, pick the CPU out and place it in the tray.")
RAM = ("Remove (extract) the RAM memory module (DIMM stick) from its slot: pull it out vertically and "
       "place it in the tray.")


@pytest.fixture
def selector():
    return SkillSelector({"cpu_extraction": (CPU, "cpu"), "ram_removal": (RAM, "ram")})


@pytest.mark.parametrize("instruction, skill", [
    ("extract the CPU from the socket", "cpu_extraction"),
    ("Remove the CPU.", "cpu_extraction"),
    ("remove the RAM module", "ram_removal"),
    ("pull the memory stick out", "ram_removal"),
])
def test_selects_the_matching_skill(selector, instruction, skill):
    result = selector.select(instruction)
    assert not result.refused and result.skill == skill
    assert result.task == skill[:3]
    assert max(result.scores, key=result.scores.get) == skill


@pytest.mark.parametrize("instruction", ["make coffee", "", "place it in the tray"])
def test_refuses_unrelated_or_ambiguous_instructions(selector, instruction):
    result = selector.select(instruction)
    assert result.refused and result.skill is None
    assert instruction in result.reason or "matches no skill" in result.reason or "ambiguous" in result.reason
    assert set(result.scores) == {"cpu_extraction", "ram_removal"}


def test_encoding_is_deterministic_and_normalised():
    encode = TextEncoder([CPU, RAM])
    a, b = encode("extract the CPU"), encode("extract the CPU")
    assert (a == b).all()
    assert similarity(a, b) == pytest.approx(1.0)
    assert similarity(encode("make coffee"), encode("")) == 0.0


def test_from_library_and_bad_inputs():
    selector = SkillSelector.from_library({"ram_removal": make_skill()})
    assert selector.select("remove the RAM module").skill == "ram_removal"
    with pytest.raises(SelectionError):
        SkillSelector({})
    with pytest.raises(SelectionError):
        SkillSelector({"a": (RAM, "ram")}, SelectionConfig(word_weight=1.5))
