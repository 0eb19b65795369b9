"""Tests for models.assist: assist-as-needed glove force command (paper 000, eqs. 5-7)."""

from __future__ import annotations

import dataclasses
import doctest
import logging
import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import handlab.models.assist
from handlab.models.assist import GRASPS, AssistCommand, AssistController, split_assist
from handlab.models.errors import ModelError

# --------------------------------------------------------------------------- hand-computed


def test_papers_wood_block_palmar():
    # Paper 000: F_ref (wood block) = 14.18 N. With F_EMG = 6 N, by hand:
    # F_assist = 14.18 - 6 = 8.18 N; palmar (eq. 6): thumb 8.18/2 = 4.09, index = middle = 8.18/4
    # = 2.045 N.
    cmd = AssistController(f_ref_n=14.18, f_max_n=20.0).step(6.0)
    assert cmd.f_assist_n == pytest.approx(8.18, abs=1e-12)
    assert cmd.thumb_n == pytest.approx(4.09, abs=1e-12)
    assert cmd.index_n == pytest.approx(2.045, abs=1e-12)
    assert cmd.middle_n == pytest.approx(2.045, abs=1e-12)
    assert cmd.emg_valid is True
    assert cmd.fingers_n == (cmd.thumb_n, cmd.index_n, cmd.middle_n)


def test_papers_wood_block_pincer():
    # Pincer (eq. 7): thumb = index = 8.18/2 = 4.09 N, middle 0.
    cmd = AssistController(14.18, 20.0, grasp="pincer").step(6.0)
    assert (cmd.f_assist_n, cmd.thumb_n, cmd.index_n, cmd.middle_n) == pytest.approx(
        (8.18, 4.09, 4.09, 0.0), abs=1e-12)


@pytest.mark.parametrize(
    ("f_emg", "expected"),
    [
        (0.0, 10.6),  # no effort: the glove supplies the whole reference (screwdriver, 10.6 N)
        (10.6, 0.0),  # the subject supplies it all
        (12.0, 0.0),  # more than needed: clipped at 0, never a negative (pushing) force
        (-3.0, 12.0),  # a negative estimate (unclipped regressor) = no effort; capped at f_max
        (4.6, 6.0),
    ],
)
def test_clipping_to_zero_and_glove_maximum(f_emg, expected):
    cmd = AssistController(f_ref_n=10.6, f_max_n=12.0).step(f_emg)
    assert cmd.f_assist_n == pytest.approx(expected, abs=1e-12)


def test_per_finger_caps_clip_each_finger_and_the_total_is_what_the_fingers_get():
    # F_assist 8.18 N palmar = 4.09 / 2.045 / 2.045; a 3 N cap clips only the thumb.
    cmd = AssistController(14.18, 20.0, per_finger_cap_n=3.0).step(6.0)
    assert cmd.fingers_n == pytest.approx((3.0, 2.045, 2.045), abs=1e-12)
    assert cmd.f_assist_n == pytest.approx(7.09, abs=1e-12)
    # Per-finger triple (thumb, index, middle).
    cmd = AssistController(14.18, 20.0, per_finger_cap_n=(5.0, 2.0, 1.0)).step(6.0)
    assert cmd.fingers_n == pytest.approx((4.09, 2.0, 1.0), abs=1e-12)
    assert cmd.f_assist_n == pytest.approx(7.09, abs=1e-12)
    ctl = AssistController(14.18, 20.0, per_finger_cap_n=[5, 2, 1])
    assert ctl.per_finger_cap_n == (5.0, 2.0, 1.0)


@pytest.mark.parametrize(
    ("grasp", "shares"), [("palmar", (0.5, 0.25, 0.25)), ("pincer", (0.5, 0.5, 0.0))]
)
def test_split_assist(grasp, shares):
    assert split_assist(8.0, grasp) == tuple(8.0 * s for s in shares)
    assert split_assist(0.0, grasp) == (0.0, 0.0, 0.0)
    assert split_assist(8.0) == (4.0, 2.0, 2.0)  # palmar by default, as in the paper's trials
    assert GRASPS == ("palmar", "pincer")


# --------------------------------------------------------------------------- invalid F_EMG


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_emg_gives_the_zero_command(bad, caplog):
    ctl = AssistController(14.18, 20.0)
    with caplog.at_level(logging.WARNING, logger="handlab.models.assist"):
        cmd = ctl.step(bad)
        ctl.step(bad)  # the same dropout continues: counted, not logged again
    assert (cmd.f_assist_n, cmd.thumb_n, cmd.index_n, cmd.middle_n) == (0.0, 0.0, 0.0, 0.0)
    assert cmd.emg_valid is False
    assert ctl.n_invalid == 2
    warnings = [r for r in caplog.records if r.levelno == logging.WARNING]
    assert len(warnings) == 1
    assert "commanding 0 N until a finite estimate arrives" in warnings[0].getMessage()
    # recovery: the next finite estimate gives the normal command again
    assert ctl.step(6.0).f_assist_n == pytest.approx(8.18, abs=1e-12)
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="handlab.models.assist"):
        ctl.step(bad)  # a new dropout is logged again
    assert len(caplog.records) == 1 and ctl.n_invalid == 3
    ctl.reset()
    assert ctl.n_invalid == 0


def test_numpy_scalars_are_accepted():
    np = pytest.importorskip("numpy")
    ctl = AssistController(np.float64(14.18), np.int64(20))
    assert ctl.step(np.float32(6.0)).f_assist_n == pytest.approx(8.18, abs=1e-6)
    assert ctl.step(np.float64("nan")).emg_valid is False


# --------------------------------------------------------------------------- errors


@pytest.mark.parametrize(
    ("kw", "message"),
    [
        ({"f_ref_n": -1.0, "f_max_n": 20.0}, r"f_ref_n must be a finite force >= 0 N, got -1.0"),
        ({"f_ref_n": math.nan, "f_max_n": 20.0}, r"f_ref_n must be a finite force >= 0 N, got nan"),
        ({"f_ref_n": "14", "f_max_n": 20.0}, r"f_ref_n must be a real number of newtons, got '14'"),
        ({"f_ref_n": 14.0, "f_max_n": 0.0}, r"f_max_n must be a finite force > 0 N, got 0.0"),
        ({"f_ref_n": 14.0, "f_max_n": math.inf}, r"f_max_n must be a finite force > 0 N, got inf"),
        ({"f_ref_n": 14.0, "f_max_n": True}, r"f_max_n must be a real number of newtons, got True"),
        ({"f_ref_n": 14.0, "f_max_n": 20.0, "per_finger_cap_n": -1},
         r"per_finger_cap_n must be a finite force >= 0 N, got -1"),
        ({"f_ref_n": 14.0, "f_max_n": 20.0, "per_finger_cap_n": (1.0, 2.0)},
         (r"per_finger_cap_n must be None, one force for every finger or a sequence of 3 "
          r"forces \(thumb, index, middle\) in N, got \(1.0, 2.0\)")),
        ({"f_ref_n": 14.0, "f_max_n": 20.0, "per_finger_cap_n": (1.0, math.nan, 2.0)},
         r"per_finger_cap_n\[1\] \(index\) must be a finite force >= 0 N, got nan"),
        ({"f_ref_n": 14.0, "f_max_n": 20.0, "grasp": "palmer"},
         (r"^Invalid value for the 'grasp' parameter\. Allowed values are 'palmar', 'pincer', "
          r"but got 'palmer' instead\. Did you mean 'palmar'\?$")),
        ({"f_ref_n": 14.0, "f_max_n": 20.0, "grasp": None},
         (r"^Invalid value for the 'grasp' parameter\. Allowed values are 'palmar', 'pincer', "
          r"but got None instead\.$")),
    ],
)
def test_controller_parameter_errors(kw, message):
    with pytest.raises(ModelError, match=message):
        AssistController(**kw)


def test_step_and_split_errors():
    ctl = AssistController(14.18, 20.0)
    with pytest.raises(ModelError, match=r"f_emg_n must be a real number of newtons, got '6'"):
        ctl.step("6")
    with pytest.raises(ModelError, match=r"f_emg_n must be a real number of newtons, got None"):
        ctl.step(None)
    with pytest.raises(ModelError, match=r"f_assist_n must be a finite force >= 0 N, got -1.0"):
        split_assist(-1.0)
    with pytest.raises(ModelError, match=r"f_assist_n must be a finite force >= 0 N, got nan"):
        split_assist(math.nan)
    with pytest.raises(ModelError, match=r"but got 'pinch' instead\. Did you mean 'pincer'\?$"):
        split_assist(1.0, "pinch")
    with pytest.raises(ModelError, match=r"but got 'hook' instead\.$"):
        split_assist(1.0, "hook")


def test_command_is_immutable():
    cmd = AssistController(14.18, 20.0).step(6.0)
    with pytest.raises(dataclasses.FrozenInstanceError):
        cmd.thumb_n = 100.0  # type: ignore[misc]
    assert isinstance(cmd, AssistCommand)


def test_docstring_examples():
    result = doctest.testmod(handlab.models.assist)
    assert result.attempted >= 5
    assert result.failed == 0


# --------------------------------------------------------------------------- properties

_any_force = st.floats(allow_nan=False, allow_infinity=False)  # the whole double range
_ref = st.floats(min_value=0.0, allow_nan=False, allow_infinity=False)
_glove_max = st.floats(min_value=1e-3, max_value=1e3)  # any physical glove, N
_cap = st.floats(min_value=0.0, max_value=1e3)
_caps = st.none() | _cap | st.tuples(_cap, _cap, _cap)


@settings(max_examples=300, deadline=None)
@given(f_ref=_ref, f_emg=_any_force, f_max=_glove_max, caps=_caps, grasp=st.sampled_from(GRASPS))
def test_command_is_never_negative_never_above_the_limits_and_adds_up(
        f_ref, f_emg, f_max, caps, grasp):
    ctl = AssistController(f_ref, f_max, per_finger_cap_n=caps, grasp=grasp)
    cmd = ctl.step(f_emg)
    fingers = cmd.fingers_n
    assert cmd.emg_valid
    assert all(f >= 0.0 for f in fingers) and cmd.f_assist_n >= 0.0
    assert cmd.f_assist_n <= f_max
    if caps is not None:
        for f, c in zip(fingers, ctl.per_finger_cap_n):
            assert f <= c
    assert abs(math.fsum(fingers) - cmd.f_assist_n) <= 1e-12
    if grasp == "pincer":
        assert cmd.middle_n == 0.0


@settings(max_examples=300, deadline=None)
@given(f_ref=_ref, f_emg=_any_force, f_max=_glove_max, grasp=st.sampled_from(GRASPS))
def test_without_caps_the_command_is_eq5_clipped_and_split_by_eq6_or_7(f_ref, f_emg, f_max, grasp):
    cmd = AssistController(f_ref, f_max, grasp=grasp).step(f_emg)
    expected = min(max(f_ref - f_emg, 0.0), f_max)  # F_ref - F_EMG may overflow to inf: fine
    # Exact to the last bit, except in the subnormal range (< 2.2e-308 N) where F/4 rounds.
    assert cmd.f_assist_n == pytest.approx(expected, rel=1e-15, abs=1e-300)
    assert cmd.fingers_n == split_assist(expected, grasp)


@settings(max_examples=200, deadline=None)
@given(f_ref=_ref, a=_any_force, b=_any_force, f_max=_glove_max, caps=_caps,
       grasp=st.sampled_from(GRASPS))
def test_more_effort_never_gets_more_assistance(f_ref, a, b, f_max, caps, grasp):
    ctl = AssistController(f_ref, f_max, per_finger_cap_n=caps, grasp=grasp)
    low, high = sorted((a, b))
    more, less = ctl.step(low), ctl.step(high)
    assert less.f_assist_n <= more.f_assist_n
    assert all(x <= y for x, y in zip(less.fingers_n, more.fingers_n))
