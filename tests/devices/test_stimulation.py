"""Electrotactile stimulation: the grade table of paper 001 and the caps at the device
boundary, which no request can exceed."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from handlab.devices.safety import StimulationLimits
from handlab.models.errors import ModelError
from handlab.models.esf import GRADES, grade, grade_for_force

anything = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.integers(-10**6, 10**6))


def test_table_1_of_the_paper() -> None:
    assert [(g.frequency_hz, g.duty) for g in GRADES] == [
        (2.0, 0.0046), (10.0, 0.023), (20.0, 0.046), (40.0, 0.092), (80.0, 0.184),
        (120.0, 0.276)]
    assert [grade_for_force(f) for f in (0.0, 0.049, 0.05, 0.3, 0.5, 0.7, 0.85, 3.0)] == [
        1, 1, 2, 3, 4, 5, 6, 6]


@pytest.mark.parametrize("bad", [0, 7, -1, 2.5, True, "3"])
def test_out_of_range_grade_is_a_clear_error(bad: object) -> None:
    with pytest.raises(ModelError, match=r"stimulation grade must be an integer from 1 to 6; "
                                         rf"got {bad!r}"):
        grade(bad)  # type: ignore[arg-type]


def test_negative_force_is_an_error() -> None:
    with pytest.raises(ModelError, match=r"force must be a finite number >= 0; got -0.1"):
        grade_for_force(-0.1)


@settings(max_examples=500, deadline=None)
@given(st.one_of(st.integers(-5, 8), st.none()), anything, anything, anything, anything)
def test_caps_cannot_be_exceeded(channel, frequency, duty, current, voltage) -> None:
    lim = StimulationLimits()
    cmd = lim.clip(channel, frequency, duty, current, voltage)  # type: ignore[arg-type]
    for v in (cmd.frequency_hz, cmd.duty, cmd.current_ma, cmd.voltage_v):
        assert math.isfinite(v) and v >= 0.0
    assert cmd.frequency_hz <= 120.0 and cmd.current_ma <= 8.0 and cmd.voltage_v <= 20.0
    assert cmd.duty <= lim.max_duty
    if not (isinstance(channel, int) and 0 <= channel < lim.n_channels):
        assert (cmd.frequency_hz, cmd.current_ma) == (0.0, 0.0)   # unknown channel: off


def test_every_grade_passes_the_caps_unchanged() -> None:
    lim = StimulationLimits()
    for g in GRADES:
        cmd = lim.clip(0, g.frequency_hz, g.duty, 8.0, 20.0)
        assert (cmd.frequency_hz, cmd.duty, cmd.current_ma, cmd.voltage_v) == (
            g.frequency_hz, g.duty, 8.0, 20.0)


def test_caps_can_only_be_made_stricter() -> None:
    assert StimulationLimits(max_current_ma=4.0).clip(1, 80, 0.1, 6, 10).current_ma == 4.0
    with pytest.raises(ValueError, match=r"stimulation caps may only be stricter than 8 mA, "
                                         r"20 V and 120 Hz; got 10.0 mA"):
        StimulationLimits(max_current_ma=10.0)
