"""The 27-pattern numbering of paper 001 (Fig. 3) and every clue of the text it must meet."""

from __future__ import annotations

import itertools

import pytest

from handlab.models.patterns import (BASIC_PATTERNS, EXTENDED_PATTERNS, PATTERNS, RELAXATION,
                             USED_PATTERNS, PatternError, _numbering, pattern_number,
                             pattern_state)

T, I, O = 0, 1, 2          # thumb, index, other three fingers
EXT, FLEX = -1, 1


def test_the_numbering_is_a_bijection_onto_the_27_states():
    assert sorted(PATTERNS) == list(range(1, 28))
    assert sorted(PATTERNS.values()) == sorted(itertools.product((-1, 0, 1), repeat=3))


def test_the_written_table_follows_the_documented_rule():
    assert PATTERNS == _numbering()


def test_pattern_1_is_relaxation():
    # Table 6 has no Threshold value for pattern 1; section 4.1: "(pattern (0, 0, 0))"
    assert RELAXATION == 1
    assert pattern_state(1) == (0, 0, 0)


def test_used_basic_and_extended_patterns():
    assert USED_PATTERNS == (1, 2, 7, 9, 10, 15, 19, 24, 26, 27)
    assert set(BASIC_PATTERNS) == {1, 2, 7, 10, 15, 26, 27}
    assert set(EXTENDED_PATTERNS) == {9, 19, 24}
    assert set(BASIC_PATTERNS) | set(EXTENDED_PATTERNS) == set(USED_PATTERNS)


def test_basic_patterns_move_one_dof_or_all_alike_and_extended_ones_two():
    for p in BASIC_PATTERNS:
        s = pattern_state(p)
        moving = [v for v in s if v != 0]
        assert len(moving) <= 1 or (len(moving) == 3 and len(set(moving)) == 1), p
    for p in EXTENDED_PATTERNS:
        assert sum(v != 0 for v in pattern_state(p)) == 2, p


def test_pattern_2_is_thumb_bending_and_10_index_extension():
    # section 4.4: "crossing information in thumb bending and index finger extension"
    assert pattern_state(2) == (FLEX, 0, 0)
    assert pattern_state(10) == (0, EXT, 0)


def test_7_15_19_24_are_thumb_extension_and_the_other_three_bending_or_extending():
    # "extension of the thumb, and bending and extension of the other three fingers"
    for p in (7, 15, 19, 24):
        s = pattern_state(p)
        assert s[I] == 0, p
        assert s[T] in (0, EXT), p
    assert pattern_state(7) == (EXT, 0, 0)
    assert pattern_state(15) == (0, 0, FLEX)
    assert {pattern_state(19)[O], pattern_state(24)[O]} == {FLEX, EXT}
    assert pattern_state(19)[T] == pattern_state(24)[T] == EXT


def test_9_is_26_without_the_thumb():
    # "all the fingers except the thumb were bending in this pattern"
    s9, s26 = pattern_state(9), pattern_state(26)
    assert s9[T] == 0 and s9[I] == s9[O] == FLEX
    assert s9[1:] == s26[1:]


def test_26_is_all_bending_and_27_all_extension():
    assert pattern_state(26) == (FLEX, FLEX, FLEX)
    assert pattern_state(27) == (EXT, EXT, EXT)


def test_pattern_number_inverts_pattern_state():
    for n, s in PATTERNS.items():
        assert pattern_number(s) == n


@pytest.mark.parametrize("bad", [0, 28, "x", None])
def test_bad_pattern_number_is_named(bad):
    with pytest.raises(PatternError, match=r"'pattern' parameter: expected a pattern number "
                                           r"1\.\.27, but got"):
        pattern_state(bad)


def test_bad_state_is_named():
    with pytest.raises(PatternError, match=r"'state' parameter.*but got \(2, 0, 0\)"):
        pattern_number((2, 0, 0))
