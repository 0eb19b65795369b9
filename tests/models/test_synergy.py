"""Tests for models.synergy.SynergyDecoder (paper 002, eqs. 3-4)."""

from __future__ import annotations

import doctest
import re
import warnings

import numpy as np
import pytest
from sklearn.base import clone
from sklearn.exceptions import ConvergenceWarning, NotFittedError
from sklearn.utils.estimator_checks import parametrize_with_checks

import handlab.models.synergy
from handlab.models.errors import ModelError
from handlab.models.synergy import SynergyDecoder

# Rows: channel 0 = flexor (FDS), channel 1 = extensor (EDC). Column 0 is the flexor synergy
# (0.9 on the flexor channel), column 1 the extensor synergy.
S_TRUE = np.array([[0.9, 0.2], [0.1, 0.8]])
NORMS = np.linalg.norm(S_TRUE, axis=0)  # sqrt(0.82), sqrt(0.68)
# inv(S_TRUE) by hand: det = 0.72 - 0.02 = 0.7
INV_S_TRUE = np.array([[0.8, -0.2], [-0.1, 0.9]]) / 0.7


def _drives(n: int = 600) -> np.ndarray:
    """Two open/close cycles: U (2, n), row 0 = u_f (closing), row 1 = u_e (opening)."""
    t = np.linspace(0, 4 * np.pi, n)
    u_f = np.clip(np.sin(t), 0, None) * 1.5
    u_e = np.clip(-np.sin(t), 0, None) * 0.8
    rest = 0.05 * (1 + np.cos(3 * t))  # co-contraction at rest
    return np.vstack([u_f + rest, u_e + rest])


@pytest.fixture
def calibration() -> tuple[np.ndarray, np.ndarray]:
    u = _drives()
    return (S_TRUE @ u).T, u  # X (n, 2), U (2, n)


# NMF run to convergence, so that the hand-computed values can be checked tightly; with the
# default tol=1e-6 the same fits agree with them to about 1e-4.
CONVERGED = {"tol": 1e-10, "max_iter": 5000, "random_state": 0}


def _expected_sigma(u: np.ndarray, closing: str = "flexor", low: float = -0.5, high: float = 0.5):
    """sigma_input by hand: drives in units of unit-norm synergies, then min/max scaling."""
    u_f, u_e = NORMS[0] * u[0], NORMS[1] * u[1]
    d = u_f - u_e if closing == "flexor" else u_e - u_f
    return low + (high - low) * (d - d.min()) / (d.max() - d.min())


@pytest.mark.parametrize("params", [CONVERGED, {"random_state": 0}], ids=["converged", "default"])
def test_recovers_synergies_and_pseudo_inverse(calibration, params):
    x, _ = calibration
    atol = 1e-6 if params is CONVERGED else 1e-3
    dec = SynergyDecoder(**params).fit(x)
    f, e = dec.flexor_index_, dec.extensor_index_
    assert {f, e} == {0, 1}
    np.testing.assert_allclose(dec.synergies_[:, f], S_TRUE[:, 0] / NORMS[0], atol=atol)
    np.testing.assert_allclose(dec.synergies_[:, e], S_TRUE[:, 1] / NORMS[1], atol=atol)
    # pinv(S_M) = diag(norms) inv(S_TRUE), rows in the decoder's synergy order
    np.testing.assert_allclose(dec.pinv_[f], NORMS[0] * INV_S_TRUE[0], atol=10 * atol)
    np.testing.assert_allclose(dec.pinv_[e], NORMS[1] * INV_S_TRUE[1], atol=10 * atol)
    np.testing.assert_allclose(dec.pinv_ @ dec.synergies_, np.eye(2), atol=1e-12)
    assert dec.reconstruction_err_ < 1e-3 * np.linalg.norm(x)


def test_plain_nmf_would_not_recover_crosstalk_synergies(calibration):
    # Why the fit tightens the cone: scikit-learn's NMF alone reconstructs the data just as
    # well with a nearly single-channel extensor synergy (NMF is not unique here).
    from sklearn.decomposition import NMF

    x, _ = calibration
    nmf = NMF(2, init="nndsvda", tol=1e-10, max_iter=5000, random_state=0)
    w = nmf.fit_transform(x)
    assert np.linalg.norm(x - w @ nmf.components_) < 1e-6 * np.linalg.norm(x)
    h = nmf.components_ / np.linalg.norm(nmf.components_, axis=1, keepdims=True)
    extensor_like = h[np.argmax(h[:, 1])]
    assert abs(extensor_like[0] - S_TRUE[0, 1] / NORMS[1]) > 0.1


def test_transform_returns_the_true_drives_in_unit_norm_units(calibration):
    x, u = calibration
    dec = SynergyDecoder(**CONVERGED).fit(x)
    drives = dec.transform(x)
    assert drives.shape == (x.shape[0], 2)
    np.testing.assert_allclose(drives[:, dec.flexor_index_], NORMS[0] * u[0], atol=1e-6)
    np.testing.assert_allclose(drives[:, dec.extensor_index_], NORMS[1] * u[1], atol=1e-6)


@pytest.mark.parametrize("closing", ["flexor", "extensor"])
@pytest.mark.parametrize("sigma_range", [(-0.5, 0.5), (0.0, 1.0)])
def test_sigma_input_by_hand_spans_sigma_range(calibration, closing, sigma_range):
    x, u = calibration
    dec = SynergyDecoder(closing=closing, sigma_range=sigma_range, **CONVERGED).fit(x)
    sigma = dec.sigma_input(x)
    assert sigma.shape == (x.shape[0],)
    # the span is exact on the calibration data by construction
    assert sigma.min() == pytest.approx(sigma_range[0], abs=1e-12)
    assert sigma.max() == pytest.approx(sigma_range[1], abs=1e-12)
    np.testing.assert_allclose(sigma, _expected_sigma(u, closing, *sigma_range), atol=1e-6)
    # eq. (4) with the fitted constants
    drives = dec.transform(x)
    d = drives[:, dec.flexor_index_] - drives[:, dec.extensor_index_]
    d = d if closing == "flexor" else -d
    np.testing.assert_allclose(sigma, dec.c_scale_ * (d + dec.c_offset_), atol=1e-12)
    assert dec.c_scale_ > 0


def test_sign_convention_flexion_closes_by_default(calibration):
    x, u = calibration
    d = NORMS[0] * u[0] - NORMS[1] * u[1]  # u_f - u_e by hand
    flexion, extension = np.argmax(d), np.argmin(d)  # strongest closing / opening
    assert u[0, flexion] > 10 * u[1, flexion] and u[1, extension] > 10 * u[0, extension]
    default = SynergyDecoder(**CONVERGED).fit(x)
    printed = SynergyDecoder(closing="extensor", **CONVERGED).fit(x)
    assert default.sigma_input(x)[flexion] == pytest.approx(0.5, abs=1e-6)
    assert default.sigma_input(x)[extension] == pytest.approx(-0.5, abs=1e-6)
    assert printed.sigma_input(x)[flexion] == pytest.approx(-0.5, abs=1e-6)
    # the paper's printed sign, u_e - u_f, is the mirror image on a symmetric range
    np.testing.assert_allclose(printed.sigma_input(x), -default.sigma_input(x), atol=1e-9)


def test_identification_follows_the_channel_parameters(calibration):
    x, _ = calibration
    a = SynergyDecoder(random_state=0).fit(x)
    b = SynergyDecoder(flexor_channel=1, extensor_channel=0, random_state=0).fit(x[:, ::-1])
    np.testing.assert_allclose(b.sigma_input(x[:, ::-1]), a.sigma_input(x), atol=1e-6)


def test_sigma_does_not_depend_on_the_envelope_scale(calibration):
    x, _ = calibration
    a = SynergyDecoder(random_state=0).fit(x)
    b = SynergyDecoder(random_state=0).fit(3.0 * x)
    np.testing.assert_allclose(b.sigma_input(3.0 * x), a.sigma_input(x), atol=1e-9)
    assert b.c_scale_ == pytest.approx(a.c_scale_ / 3.0, rel=1e-9)


def test_sigma_input_one_matches_the_batch_path(calibration):
    x, _ = calibration
    dec = SynergyDecoder(random_state=0).fit(x)
    batch = dec.sigma_input(x[::37])
    one = [dec.sigma_input_one(row) for row in x[::37]]
    assert all(isinstance(v, float) for v in one)
    np.testing.assert_allclose(one, batch, rtol=0, atol=1e-12)
    w_f, w_e = dec.pinv_[dec.flexor_index_], dec.pinv_[dec.extensor_index_]
    np.testing.assert_allclose(dec.sigma_weights_, dec.c_scale_ * (w_f - w_e), rtol=0, atol=1e-12)
    assert dec.sigma_bias_ == pytest.approx(dec.c_scale_ * dec.c_offset_, abs=1e-12)


def test_three_channels_three_synergies_extra_drive_is_ignored():
    s = np.array([[0.9, 0.2, 0.1], [0.1, 0.8, 0.1], [0.1, 0.1, 0.9]])
    u = _drives()
    third = 0.5 * (1 + np.sin(np.linspace(0, 9, u.shape[1]) ** 2))
    x = (s @ np.vstack([u, third])).T
    dec = SynergyDecoder(n_synergies=3, max_iter=2000, random_state=0).fit(x)
    assert dec.synergies_.shape == (3, 3)
    # NMF alone (no cone tightening for 3 synergies): only the dominant channels are sure
    assert np.argmax(dec.synergies_[:, dec.flexor_index_]) == 0
    assert np.argmax(dec.synergies_[:, dec.extensor_index_]) == 1
    sigma = dec.sigma_input(x)
    assert (sigma.min(), sigma.max()) == (pytest.approx(-0.5), pytest.approx(0.5))


def test_noisy_emg_through_the_paper_chain_gives_the_right_sign():
    # Simulated calibration: two 4 s open/close cycles, crosstalk, noise and 50 Hz hum,
    # through notch + high-pass + 200 ms RMS, then the decoder.
    from handlab.models.signal import chain_from_steps

    rng = np.random.default_rng(7)
    fs = 1000.0
    t = np.arange(8000) / fs
    phase = np.sin(2 * np.pi * t / 4)
    mix = np.array([[1.0, 0.25], [0.15, 0.9]])  # channel x muscle (flexor, extensor)
    activation = (mix @ np.vstack([np.clip(phase, 0, None), np.clip(-phase, 0, None)])).T
    emg = activation * rng.standard_normal(activation.shape)
    emg += 0.02 * rng.standard_normal(emg.shape) + 0.3 * np.sin(2 * np.pi * 50 * t)[:, None]
    chain = chain_from_steps(
        [{"kind": "notch", "freq_hz": 50}, {"kind": "highpass", "cutoff_hz": 20},
         {"kind": "rms", "window_s": 0.2}], fs, 2,
    )
    envelope = chain.offline(emg)
    dec = SynergyDecoder(random_state=0).fit(envelope)
    true_synergies = mix / np.linalg.norm(mix, axis=0)
    np.testing.assert_allclose(dec.synergies_[:, dec.flexor_index_], true_synergies[:, 0], atol=0.05)
    np.testing.assert_allclose(dec.synergies_[:, dec.extensor_index_], true_synergies[:, 1], atol=0.05)
    sigma = dec.sigma_input(envelope)
    assert sigma[phase > 0.7].min() > 0.2  # closing
    assert sigma[phase < -0.7].max() < -0.2  # opening


def test_fit_is_reproducible_and_clone_keeps_params(calibration):
    x, _ = calibration
    a = SynergyDecoder(random_state=1, max_iter=300).fit(x)
    b = clone(a).fit(x)
    assert b.get_params() == a.get_params()
    np.testing.assert_array_equal(a.sigma_weights_, b.sigma_weights_)


@pytest.mark.parametrize(
    ("params", "message"),
    [
        ({"n_synergies": 1}, "n_synergies must be an integer >= 2 (u_e and u_f), got 1"),
        ({"n_synergies": 3}, "n_synergies=3 must be <= the number of channels (2)"),
        ({"flexor_channel": 1}, "flexor_channel and extensor_channel must differ, both are 1"),
        ({"extensor_channel": 5}, "extensor_channel=5 is not a column of X, which has 2 channels"),
        ({"flexor_channel": -1}, "flexor_channel must be a non-negative integer, got -1"),
        ({"closing": "flexer"}, "closing must be one of 'flexor', 'extensor', got 'flexer'. Did you mean 'flexor'?"),
        ({"sigma_range": (0.5, -0.5)}, "sigma_range must be finite with low < high, got (0.5, -0.5)"),
        ({"sigma_range": 0.5}, "sigma_range must be a pair of numbers (low, high), got 0.5"),
    ],
)
def test_bad_parameters_are_reported_at_fit(calibration, params, message):
    x, _ = calibration
    with pytest.raises(ModelError, match=re.escape(message)):
        SynergyDecoder(**params).fit(x)


def test_bad_data_is_reported(calibration):
    x, _ = calibration
    with pytest.raises(ValueError, match="Negative values in data passed to SynergyDecoder.fit"):
        SynergyDecoder().fit(x - 1.0)
    with pytest.raises(ModelError, match=re.escape("needs at least 2 channels (flexor and extensor); X has 1 feature(s)")):
        SynergyDecoder().fit(x[:, :1])
    with pytest.raises(ModelError, match=re.escape("at least 2 samples, got n_samples = 1")):
        SynergyDecoder().fit(x[:1])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        with pytest.raises(ModelError, match="the drive difference is constant over the calibration data"):
            SynergyDecoder().fit(np.tile([[0.3, 0.6]], (50, 1)))


def test_unfitted_and_wrong_shape_errors(calibration):
    x, _ = calibration
    with pytest.raises(NotFittedError):
        SynergyDecoder().sigma_input(x)
    with pytest.raises(NotFittedError, match="not fitted yet"):
        SynergyDecoder().sigma_input_one(x[0])
    dec = SynergyDecoder(random_state=0).fit(x)
    with pytest.raises(ModelError, match=re.escape("e must have shape (2,) (one value per channel), got shape (3,)")):
        dec.sigma_input_one(np.ones(3))
    with pytest.raises(ValueError, match="X has 3 features, but SynergyDecoder is expecting 2 features"):
        dec.transform(np.ones((4, 3)))


def test_docstring_example_runs():
    result = doctest.testmod(handlab.models.synergy, optionflags=doctest.ELLIPSIS)
    assert result.attempted >= 5
    assert result.failed == 0


@parametrize_with_checks([SynergyDecoder(random_state=0)])
@pytest.mark.filterwarnings("ignore::sklearn.exceptions.ConvergenceWarning")
def test_scikit_learn_estimator_checks(estimator, check):
    check(estimator)
