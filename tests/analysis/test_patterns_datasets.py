"""Threshold, Transient and Steady data of a recording (paper 001, section 4.1), on
hand-built recordings with known sample indices."""

from __future__ import annotations

import numpy as np
import pytest

from handlab.models.patterns import PatternError, split_recording


def _recording(n: int = 500, on: int = 60, off: int = 399, channel: int = 2) -> np.ndarray:
    """Relaxed everywhere (0.1 V) except channel ``channel`` at 2 V on samples on..off."""
    x = np.full((n, 6), 0.1)
    x[on:off + 1, channel] = 2.0
    return x


def test_exact_indices_of_the_three_data_sets():
    d = split_recording(_recording(), threshold_v=0.5, transient_samples=25)
    assert (d.onset, d.offset) == (60, 399)
    np.testing.assert_array_equal(d.threshold, np.arange(60, 400))
    np.testing.assert_array_equal(d.transient, np.r_[60:85, 375:400])
    np.testing.assert_array_equal(d.steady, np.arange(85, 375))
    assert len(d.threshold) == len(d.transient) + len(d.steady)


def test_any_channel_counts_and_the_span_is_from_first_to_last_crossing():
    x = _recording(on=100, off=150, channel=0)
    x[300:310, 5] = 0.7            # a second crossing on another channel
    x[200, 3] = 0.5                # exactly at the threshold counts ("less than 0.5 V" is out)
    d = split_recording(x, 0.5, 10)
    assert (d.onset, d.offset) == (100, 309)
    np.testing.assert_array_equal(d.threshold, np.arange(100, 310))
    np.testing.assert_array_equal(d.transient, np.r_[100:110, 300:310])
    np.testing.assert_array_equal(d.steady, np.arange(110, 300))


def test_relaxation_has_no_threshold_data():
    d = split_recording(np.full((500, 6), 0.49), 0.5, 25)
    assert d.onset is None and d.offset is None
    assert d.threshold.size == d.transient.size == d.steady.size == 0


def test_short_threshold_data_is_all_transient():
    d = split_recording(_recording(on=10, off=59), 0.5, 25)     # 50 samples = 2 L
    np.testing.assert_array_equal(d.transient, np.arange(10, 60))
    assert d.steady.size == 0


def test_without_transients_steady_equals_threshold():
    d = split_recording(_recording(on=5, off=9), 0.5, 0)
    np.testing.assert_array_equal(d.steady, np.arange(5, 10))
    assert d.transient.size == 0


def test_other_threshold():
    x = _recording()
    x[30:40, 1] = 1.5
    assert split_recording(x, 1.0, 25).onset == 30
    assert split_recording(x, 1.8, 25).onset == 60


@pytest.mark.parametrize("kwargs, match", [
    ({"x": np.zeros((0, 6))}, r"'x' parameter: expected a non-empty array"),
    ({"x": np.zeros(10)}, r"'x' parameter.*got shape \(10,\)"),
    ({"threshold_v": 0.0}, r"'threshold_v' parameter: expected a positive voltage, but got 0.0"),
    ({"transient_samples": -1}, r"'transient_samples' parameter: expected an integer >= 0, "
                                r"but got -1"),
    ({"transient_samples": 2.5}, r"'transient_samples' parameter.*but got 2.5"),
])
def test_bad_input_is_named(kwargs, match):
    args = {"x": _recording(), "threshold_v": 0.5, "transient_samples": 25, **kwargs}
    with pytest.raises(PatternError, match=match):
        split_recording(**args)
