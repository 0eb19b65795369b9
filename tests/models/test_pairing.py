"""Tests for models.pairing: EMG RMS / FSR force pairs at the FSR rate (paper 000)."""

from __future__ import annotations

import doctest
import logging
import math

import numpy as np
import pytest

import handlab.models.pairing
from handlab.models.errors import ModelError
from handlab.models.pairing import pair_emg_fsr
from handlab.models.signal import StreamingRMS, rms_offline

EMG_HZ = 200.0  # Myo
FSR_HZ = 2.0  # glove control box
WINDOW = 100  # 0.5 s at 200 Hz


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(20240613)


def _index_emg(n: int, n_channels: int = 8) -> tuple[np.ndarray, np.ndarray]:
    """EMG whose sample k on channel c is k + 1000 c; timestamps k / 200 s."""
    k = np.arange(n)
    return k / EMG_HZ, k[:, None] + 1000.0 * np.arange(n_channels)[None, :]


def _exact_rms(last: int, window: int, offset: int) -> float:
    """RMS of the integers last-window+1+offset .. last+offset, from integer sums (exact)."""
    values = range(last - window + 1 + offset, last + 1 + offset)
    return math.sqrt(sum(v * v for v in values) / window)


# --------------------------------------------------------------------------- exact windows


def test_window_ending_at_each_fsr_sample_is_exact():
    # 10 s of EMG; FSR at 2 Hz from t = 0. The FSR sample j (t = j/2 s) falls exactly on EMG
    # sample 100 j (100 j / 200 and j / 2 are the same double), so its window is EMG samples
    # 100 j - 99 .. 100 j. j = 0 has only 1 EMG sample and is dropped.
    emg_t, emg = _index_emg(2000)
    fsr_t = np.arange(20) / FSR_HZ
    fsr = np.column_stack([np.arange(20.0), 2 * np.arange(20.0), np.ones(20)])
    X, y, t = pair_emg_fsr(emg_t, emg, fsr_t, fsr, window=WINDOW)
    assert X.shape == (19, 8)
    np.testing.assert_array_equal(t, fsr_t[1:])
    np.testing.assert_array_equal(y, 3 * np.arange(1.0, 20.0) + 1)  # thumb + index + middle
    expected = np.array([[_exact_rms(100 * j, WINDOW, 1000 * c) for c in range(8)]
                         for j in range(1, 20)])
    np.testing.assert_allclose(X, expected, rtol=1e-14, atol=0)


def test_a_sample_at_the_fsr_time_is_included_a_later_one_is_not():
    emg_t, emg = _index_emg(400, n_channels=1)
    on_sample = 101 / EMG_HZ  # exactly EMG sample 101's timestamp
    between = 0.5 + 0.5 / EMG_HZ  # 0.5025 s: after sample 100 (0.5 s), before 101 (0.505 s)
    just_before = np.nextafter(on_sample, 0.0)  # one ulp before sample 101
    X, _, _ = pair_emg_fsr(emg_t, emg, np.array([between, just_before, on_sample]),
                           np.zeros(3), window=WINDOW)
    assert X[0, 0] == pytest.approx(_exact_rms(100, WINDOW, 0), rel=1e-14)  # ends at 100
    assert X[1, 0] == pytest.approx(_exact_rms(100, WINDOW, 0), rel=1e-14)  # ends at 100
    assert X[2, 0] == pytest.approx(_exact_rms(101, WINDOW, 0), rel=1e-14)  # includes 101


def test_first_complete_window_is_kept_the_one_before_is_dropped():
    emg_t, emg = _index_emg(400, n_channels=1)
    fsr_t = np.array([98, 99, 100]) / EMG_HZ  # windows ending at samples 98, 99, 100
    X, y, t = pair_emg_fsr(emg_t, emg, fsr_t, np.array([1.0, 2.0, 3.0]), window=WINDOW)
    np.testing.assert_array_equal(t, fsr_t[1:])  # 98 has 99 samples: incomplete
    np.testing.assert_array_equal(y, [2.0, 3.0])  # 1-D FSR = total force, passed through
    assert X[0, 0] == pytest.approx(_exact_rms(99, WINDOW, 0), rel=1e-14)  # samples 0..99


def test_equals_the_projects_rms_at_the_window_end(rng):
    # Same numbers as rms_offline / StreamingRMS read at the last EMG sample <= each FSR time,
    # with jittered, non-aligned clocks.
    n = 6000
    emg_t = np.cumsum(rng.uniform(0.004, 0.006, n))
    emg = rng.normal(0.0, 0.2, size=(n, 8))
    fsr_t = np.sort(rng.uniform(0.0, emg_t[-1] + 1.0, 60))
    X, _, t = pair_emg_fsr(emg_t, emg, fsr_t, rng.uniform(0, 5, (60, 3)), window=WINDOW)
    last = np.searchsorted(emg_t, t, side="right") - 1
    np.testing.assert_allclose(X, rms_offline(emg, WINDOW)[last], rtol=1e-10)
    stream = StreamingRMS(WINDOW, 8)
    streamed = np.vstack([stream.process(block) for block in np.array_split(emg, 37)])
    np.testing.assert_allclose(X, streamed[last], rtol=1e-10)


# --------------------------------------------------------------------------- paper's case


@pytest.mark.parametrize(
    ("fsr_start_s", "n_pairs"),
    [
        # Both streams start at t = 0: the FSR sample at 0 s has 1 EMG sample, the next one
        # (0.5 s, EMG sample 100) already has 101: only the first pair is lost.
        (0.0, 999),
        # FSR clock 0.25 s late: the first FSR sample has EMG samples 0..50 (51), dropped.
        (0.25, 999),
        # FSR sample 0 at 0.495 s = EMG sample 99: exactly 100 samples, complete: all 1000.
        (99 / EMG_HZ, 1000),
    ],
)
def test_papers_calibration_500_s_gives_1000_pairs_minus_the_incomplete_first(
        rng, fsr_start_s, n_pairs):
    n_emg = int(500 * EMG_HZ)  # 100 000 samples
    emg_t = np.arange(n_emg) / EMG_HZ
    emg = rng.normal(0.0, 0.3, size=(n_emg, 8))
    fsr_t = fsr_start_s + np.arange(int(500 * FSR_HZ)) / FSR_HZ  # 1000 FSR samples
    fsr = rng.uniform(0.0, 20.0, size=(fsr_t.size, 3))
    X, y, t = pair_emg_fsr(emg_t, emg, fsr_t, fsr, window=WINDOW)
    assert X.shape == (n_pairs, 8) and y.shape == t.shape == (n_pairs,)
    np.testing.assert_array_equal(t, fsr_t[fsr_t.size - n_pairs:])
    np.testing.assert_allclose(y, fsr[fsr_t.size - n_pairs:].sum(axis=1), rtol=1e-15)
    assert np.all((X > 0.2) & (X < 0.4))  # RMS of N(0, 0.3) over 100 samples


# --------------------------------------------------------------------------- lag, duplicates


def test_max_lag_drops_pairs_after_the_emg_stopped(caplog):
    emg_t, emg = _index_emg(1000, n_channels=2)  # EMG ends at 4.995 s
    fsr_t = np.arange(20) / FSR_HZ  # FSR runs to 9.5 s
    X, _, t = pair_emg_fsr(emg_t, emg, fsr_t, np.ones(20), window=WINDOW)
    assert t.tolist() == (np.arange(1, 20) / 2).tolist()  # stale pairs kept by default
    np.testing.assert_array_equal(X[-1], X[-5])  # all reuse the last window
    with caplog.at_level(logging.INFO, logger="handlab.models.pairing"):
        X, _, t = pair_emg_fsr(emg_t, emg, fsr_t, np.ones(20), window=WINDOW,
                               max_lag_s=2 / EMG_HZ)
    # 5.0 s is kept (5 ms after the last EMG sample at 4.995 s), 5.5 s and later are not.
    assert t.tolist() == (np.arange(1, 11) / 2).tolist()
    assert "10 of 20 FSR samples kept (1 before the first complete 100-sample EMG window, 9 " \
           "more than max_lag_s=0.01 after the newest EMG sample)" in caplog.text


def test_repeated_timestamps_are_allowed():
    # BLE packets can carry two EMG samples with one timestamp: the window still ends at the
    # last sample at or before the FSR time.
    emg_t = np.repeat(np.arange(100) / 100.0, 2)  # 200 samples, pairs share a time
    emg = np.arange(200.0)[:, None]
    X, _, _ = pair_emg_fsr(emg_t, emg, np.array([0.5]), np.array([1.0]), window=4)
    assert X[0, 0] == pytest.approx(math.sqrt((98**2 + 99**2 + 100**2 + 101**2) / 4))


def test_empty_results_have_the_right_shapes():
    emg_t, emg = _index_emg(50)
    X, y, t = pair_emg_fsr(emg_t, emg, np.array([0.1]), np.array([[1.0, 2.0, 3.0]]))
    assert X.shape == (0, 8) and y.shape == (0,) and t.shape == (0,)


# --------------------------------------------------------------------------- errors


def test_input_errors():
    emg_t, emg = _index_emg(300, n_channels=2)
    fsr_t = np.array([1.0, 1.5])
    fsr = np.ones((2, 3))
    unsorted = emg_t.copy()
    unsorted[[10, 11]] = unsorted[[11, 10]]
    with pytest.raises(ModelError, match=r"emg_t_s must be sorted in time \(non-decreasing\); "
                                         r"emg_t_s\[11\] = 0\.05 s comes after "
                                         r"emg_t_s\[10\] = 0\.055 s"):
        pair_emg_fsr(unsorted, emg, fsr_t, fsr)
    with pytest.raises(ModelError, match=r"fsr_t_s must be sorted in time"):
        pair_emg_fsr(emg_t, emg, fsr_t[::-1], fsr)
    with pytest.raises(ModelError, match=r"fsr_t_s must be finite; fsr_t_s\[1\] = nan"):
        pair_emg_fsr(emg_t, emg, np.array([1.0, np.nan]), fsr)
    with pytest.raises(ModelError, match=r"emg_t_s must have shape \(n_samples,\), got shape "
                                         r"\(300, 1\)"):
        pair_emg_fsr(emg_t[:, None], emg, fsr_t, fsr)
    with pytest.raises(ModelError, match=r"emg must have shape \(n_samples, n_channels\) with "
                                         r"n_samples = len\(emg_t_s\) = 300, got shape \(299, 2\)"):
        pair_emg_fsr(emg_t, emg[:-1], fsr_t, fsr)
    with pytest.raises(ModelError, match=r"emg must have shape \(n_samples, n_channels\)"):
        pair_emg_fsr(emg_t, emg[:, 0], fsr_t, fsr)
    bad = emg.copy()
    bad[7, 1] = np.inf
    with pytest.raises(ModelError, match=r"emg must be finite; emg\[7, 1\] = inf"):
        pair_emg_fsr(emg_t, bad, fsr_t, fsr)
    with pytest.raises(ModelError, match=r"fsr must have shape \(n_samples,\) or "
                                         r"\(n_samples, n_channels\) with n_samples = "
                                         r"len\(fsr_t_s\) = 2, got shape \(2, 3, 1\)"):
        pair_emg_fsr(emg_t, emg, fsr_t, fsr[..., None])
    with pytest.raises(ModelError, match=r"fsr must be finite; fsr\[0, 2\] = nan"):
        pair_emg_fsr(emg_t, emg, fsr_t, np.array([[1.0, 1.0, np.nan], [1.0, 1.0, 1.0]]))
    with pytest.raises(ModelError, match=r"window must be an integer >= 1, got 0"):
        pair_emg_fsr(emg_t, emg, fsr_t, fsr, window=0)
    with pytest.raises(ModelError, match=r"window must be an integer >= 1, got 2.5"):
        pair_emg_fsr(emg_t, emg, fsr_t, fsr, window=2.5)
    with pytest.raises(ModelError, match=r"max_lag_s must be None or a finite number >= 0 s, "
                                         r"got -1"):
        pair_emg_fsr(emg_t, emg, fsr_t, fsr, max_lag_s=-1)


def test_docstring_examples():
    result = doctest.testmod(handlab.models.pairing, extraglobs={"np": np})
    assert result.attempted >= 5
    assert result.failed == 0
