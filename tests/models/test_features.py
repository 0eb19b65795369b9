"""Tests for models.features: every feature checked against values computed by hand."""

from __future__ import annotations

import doctest
import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from sklearn.base import clone
from sklearn.exceptions import NotFittedError

import handlab.models.features
from handlab.models.errors import ModelError
from handlab.models.features import (
    DEFAULT_FEATURES,
    FEATURES,
    EMGFeatures,
    ar_coefficients,
    feature_names,
    mean_absolute_value,
    n_windows,
    root_mean_square,
    sliding_windows,
    slope_sign_changes,
    variance,
    waveform_length,
    window_features,
    zero_crossings,
)

# One window of 6 samples, two channels. Channel 0 by hand:
#   x = 3, -1, -2, 4, 4, -0.5
#   |x| = 3, 1, 2, 4, 4, 0.5 -> sum 14.5, MAV = 14.5 / 6
#   x^2 = 9, 1, 4, 16, 16, 0.25 -> sum 46.25, RMS = sqrt(46.25 / 6), VAR = 46.25 / 5
#   diffs = -4, -1, 6, 0, -4.5 -> WL = 15.5
#   sign changes between (3, -1) |4|, (-2, 4) |6|, (4, -0.5) |4.5| -> ZC = 3;
#     with threshold 4.5: 2 (|-4| < 4.5); with threshold 5: 1
#   SSC at k = 1..4: x1 = -1: (-1-3)(-1+2) = -4 no; x2 = -2: (-2+1)(-2-4) = 6 yes (|1|, |6|);
#     x3 = 4: (4+2)(4-4) = 0 no (flat); x4 = 4: (4-4)(4+0.5) = 0 no -> SSC = 1;
#     with threshold 6: still 1 (|6| >= 6); threshold 6.5: 0
# Channel 1: constant 2 -> MAV 2, RMS 2, VAR 24 / 5, WL 0, ZC 0, SSC 0.
CH0 = np.array([3.0, -1.0, -2.0, 4.0, 4.0, -0.5])
CH1 = np.full(6, 2.0)
WIN = np.stack([CH0, CH1], axis=1)[None]  # (1, 6, 2)


def test_mean_absolute_value_by_hand():
    np.testing.assert_allclose(mean_absolute_value(WIN), [[14.5 / 6, 2.0]], rtol=1e-15)


def test_root_mean_square_by_hand():
    np.testing.assert_allclose(root_mean_square(WIN), [[np.sqrt(46.25 / 6), 2.0]], rtol=1e-15)


def test_variance_by_hand():
    np.testing.assert_allclose(variance(WIN), [[46.25 / 5, 24.0 / 5]], rtol=1e-15)


def test_waveform_length_by_hand():
    np.testing.assert_allclose(waveform_length(WIN), [[15.5, 0.0]], rtol=1e-15)


@pytest.mark.parametrize("threshold, expected", [(0.0, 3), (4.0, 3), (4.5, 2), (5.0, 1),
                                                 (6.0, 1), (6.5, 0)])
def test_zero_crossings_by_hand(threshold, expected):
    np.testing.assert_array_equal(zero_crossings(WIN, threshold), [[expected, 0]])


@pytest.mark.parametrize("threshold, expected", [(0.0, 1), (6.0, 1), (6.5, 0)])
def test_slope_sign_changes_by_hand(threshold, expected):
    np.testing.assert_array_equal(slope_sign_changes(WIN, threshold), [[expected, 0]])


def test_slope_sign_change_needs_only_one_side_above_threshold():
    # x = 0, 1, -5: peak at k = 1 with |1 - 0| = 1 and |1 + 5| = 6 -> counted for threshold 6
    w = np.array([0.0, 1.0, -5.0])[None, :, None]
    assert slope_sign_changes(w, 6.0)[0, 0] == 1
    assert slope_sign_changes(w, 6.1)[0, 0] == 0


def test_exact_zero_is_not_a_zero_crossing():
    # Hudgins' x_k x_{k+1} < 0 is strict: 1, 0, -1 passes through 0 without a sign change
    w = np.array([1.0, 0.0, -1.0])[None, :, None]
    assert zero_crossings(w)[0, 0] == 0


def test_ar1_by_hand():
    # x = 1, -1, 1, -1: mean 0, r0 = 4 / 4 = 1, r1 = (-1 - 1 - 1) / 4 = -0.75 -> a1 = -0.75
    w = np.array([1.0, -1.0, 1.0, -1.0])[None, :, None]
    np.testing.assert_allclose(ar_coefficients(w, 1), [[[-0.75]]], rtol=1e-15)


def test_ar2_by_hand():
    # x = 1, 2, 0, -1, -2: mean 0; r0 = 10/5 = 2, r1 = (2 + 0 + 0 + 2)/5 = 0.8,
    # r2 = (0 - 2 + 0)/5 = -0.4; [[2, .8], [.8, 2]] a = [.8, -.4] -> a = (4/7, -3/7)
    w = np.array([1.0, 2.0, 0.0, -1.0, -2.0])[None, :, None]
    np.testing.assert_allclose(ar_coefficients(w, 2)[0, :, 0], [4 / 7, -3 / 7], rtol=1e-13)


def test_ar_mean_is_removed_and_constant_window_gives_zeros():
    w = np.array([1.0, 2.0, 0.0, -1.0, -2.0])[None, :, None]
    np.testing.assert_allclose(ar_coefficients(w + 10.0, 2), ar_coefficients(w, 2), atol=1e-12)
    np.testing.assert_array_equal(ar_coefficients(np.full((2, 8, 3), 7.0), 4), np.zeros((2, 4, 3)))


def test_ar_matches_statsmodels_yule_walker():
    # Reference from outside the project: statsmodels' Yule-Walker, method="mle" (biased ACF)
    yule_walker = pytest.importorskip("statsmodels.regression.linear_model").yule_walker
    rng = np.random.default_rng(3)
    x = rng.normal(size=(60, 3))
    ours = ar_coefficients(x[None], 4)[0]
    for c in range(3):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", FutureWarning)  # its return-type notice
            rho = yule_walker(x[:, c], order=4, method="mle")[0]
        np.testing.assert_allclose(ours[:, c], rho, rtol=1e-10)


# --------------------------------------------------------------------------- windows


def test_sliding_windows_by_hand():
    x = np.arange(14).reshape(7, 2)  # sample k = (2k, 2k + 1)
    w = sliding_windows(x, window=3, step=2)
    assert w.shape == (3, 3, 2)
    np.testing.assert_array_equal(w[:, :, 0], [[0, 2, 4], [4, 6, 8], [8, 10, 12]])
    np.testing.assert_array_equal(w[1, :, 1], [5, 7, 9])
    assert not w.flags.writeable
    assert np.shares_memory(w, x)


@pytest.mark.parametrize("n, window, step, expected", [(1000, 40, 10, 97), (40, 40, 10, 1),
                                                       (39, 40, 10, 0), (0, 5, 1, 0),
                                                       (10, 3, 4, 2)])
def test_n_windows(n, window, step, expected):
    assert n_windows(n, window, step) == expected
    assert sliding_windows(np.zeros((n, 2)), window, step).shape == (expected, window, 2)


@settings(max_examples=40, deadline=None)
@given(x=arrays(np.float64, st.tuples(st.integers(0, 30), st.integers(1, 3)),
                elements=st.floats(-100, 100)),
       window=st.integers(1, 8), step=st.integers(1, 5))
def test_sliding_windows_are_the_slices(x, window, step):
    w = sliding_windows(x, window, step)
    assert w.shape[0] == n_windows(x.shape[0], window, step)
    for k in range(w.shape[0]):
        np.testing.assert_array_equal(w[k], x[k * step: k * step + window])


@pytest.mark.parametrize("kwargs, match", [
    ({"x": np.zeros(5), "window": 2, "step": 1},
     r"x must have shape \(n_samples, n_channels\), got shape \(5,\)"),
    ({"x": np.zeros((5, 1)), "window": 0, "step": 1}, r"window must be an integer >= 1, got 0"),
    ({"x": np.zeros((5, 1)), "window": 2, "step": 1.5}, r"step must be an integer >= 1, got 1.5"),
    ({"x": np.zeros((5, 1)), "window": True, "step": 1},
     r"window must be an integer >= 1, got True"),
])
def test_sliding_windows_errors(kwargs, match):
    with pytest.raises(ModelError, match=match):
        sliding_windows(**kwargs)


# --------------------------------------------------------------------------- combined


def test_window_features_layout_is_feature_major():
    out = window_features(WIN, ("mav", "wl", "zc"), threshold=4.5)
    np.testing.assert_allclose(out, [[14.5 / 6, 2.0, 15.5, 0.0, 2.0, 0.0]], rtol=1e-15)
    assert feature_names(("mav", "wl", "zc"), 2) == ["mav_ch0", "mav_ch1", "wl_ch0", "wl_ch1",
                                                     "zc_ch0", "zc_ch1"]


def test_window_features_ar_blocks():
    names = feature_names(("ar", "mav"), 2, ar_order=2)
    assert names == ["ar1_ch0", "ar1_ch1", "ar2_ch0", "ar2_ch1", "mav_ch0", "mav_ch1"]
    out = window_features(WIN, ("ar", "mav"), ar_order=2)
    a = ar_coefficients(WIN, 2)[0]
    np.testing.assert_allclose(out[0], [a[0, 0], 0.0, a[1, 0], 0.0, 14.5 / 6, 2.0])


@pytest.mark.parametrize("call, match", [
    (lambda: window_features(WIN, ("mav", "wll")),
     (r"unknown feature 'wll' in features; allowed: mav, rms, wl, zc, ssc, var, ar\. "
      r"Did you mean 'wl'\?")),
    (lambda: window_features(WIN, "mav"), r"features must be a sequence of feature names"),
    (lambda: window_features(WIN, ()), r"features must name at least one of"),
    (lambda: window_features(WIN, ("mav", "mav")), r"features lists 'mav' more than once"),
    (lambda: window_features(WIN, ("zc",), threshold=-1.0),
     r"threshold must be a finite number >= 0, got -1.0"),
    (lambda: window_features(WIN[:, :2], ("ssc",)),
     r"needs windows of at least 3 samples, got windows of 2"),
    (lambda: ar_coefficients(WIN, 6), r"ar with ar_order=6 needs windows of at least 7 samples"),
    (lambda: mean_absolute_value(np.zeros((4, 2))),
     r"windows must have shape \(n_windows, window, n_channels\), got shape \(4, 2\)"),
    (lambda: root_mean_square(np.full((1, 2, 1), np.nan)), r"only finite values"),
])
def test_feature_errors(call, match):
    with pytest.raises(ModelError, match=match):
        call()


# --------------------------------------------------------------------------- transformer


@pytest.fixture
def emg() -> np.ndarray:
    return np.random.default_rng(0).normal(scale=20.0, size=(1000, 8))


def test_transformer_equals_functions(emg):
    feats = EMGFeatures(window=40, step=10, features=FEATURES, threshold=4.0).fit(emg)
    out = feats.transform(emg)
    assert out.shape == (97, 8 * (len(FEATURES) - 1 + 4))
    expected = window_features(sliding_windows(emg, 40, 10), FEATURES, 4.0, 4)
    np.testing.assert_array_equal(out, expected)
    assert feats.get_feature_names_out().tolist() == feature_names(FEATURES, 8, 4)
    # window 3 = samples 30..69 by hand
    np.testing.assert_allclose(out[3, :8], np.abs(emg[30:70]).mean(axis=0), rtol=1e-14)


def test_transformer_defaults_and_clone(emg):
    feats = EMGFeatures()
    assert (feats.window, feats.step, feats.features) == (40, 10, DEFAULT_FEATURES)
    assert clone(feats).get_params() == feats.get_params()
    assert feats.fit(emg) is feats
    assert feats.n_features_in_ == 8
    assert feats.fit_transform(emg).shape == (97, 48)


def test_transformer_short_recording_gives_no_rows(emg):
    feats = EMGFeatures().fit(emg)
    assert feats.transform(emg[:39]).shape == (0, 48)


def test_transformer_int16_input(emg):
    raw = np.round(emg).astype(np.int16)
    feats = EMGFeatures().fit(raw)
    np.testing.assert_array_equal(feats.transform(raw), feats.transform(raw.astype(float)))


@pytest.mark.parametrize("params, match", [
    ({"window": 2}, r"window must be >= 3 samples for features .*'ssc'.*, got 2"),
    ({"window": 4, "features": ("ar",), "ar_order": 4},
     r"window must be >= 5 samples for features \('ar',\) with ar_order=4, got 4"),
    ({"step": 0}, r"step must be an integer >= 1, got 0"),
    ({"features": ("mav", "rsm")}, r"unknown feature 'rsm'.*\. Did you mean 'rms'\?"),
    ({"threshold": float("inf")}, r"threshold must be a finite number >= 0, got inf"),
    ({"ar_order": 0, "features": ("ar",)}, r"ar_order must be an integer >= 1, got 0"),
])
def test_transformer_parameter_errors(emg, params, match):
    with pytest.raises(ModelError, match=match):
        EMGFeatures(**params).fit(emg)


def test_transformer_input_errors(emg):
    feats = EMGFeatures().fit(emg)
    with pytest.raises(ModelError, match=r"X has 7 channels, but EMGFeatures was fitted with 8"):
        feats.transform(emg[:, :7])
    with pytest.raises(ModelError, match=r"X must have shape \(n_samples, n_channels\), got "
                                         r"shape \(1000,\)"):
        feats.transform(emg[:, 0])
    bad = emg.copy()
    bad[5, 2] = np.nan
    with pytest.raises(ModelError, match=r"X must contain only finite values"):
        feats.transform(bad)
    with pytest.raises(NotFittedError):
        EMGFeatures().transform(emg)


def test_docstring_examples():
    result = doctest.testmod(handlab.models.features, extraglobs={"np": np})
    assert result.attempted >= 3
    assert result.failed == 0
