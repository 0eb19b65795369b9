"""Tests for models.regression: supervised NMF and NMF+LR decoders (paper 004, eqs. 5-10)."""

from __future__ import annotations

import doctest
import math

import numpy as np
import pytest
from sklearn.base import clone
from sklearn.exceptions import NotFittedError
from sklearn.utils.estimator_checks import check_estimator, parametrize_with_checks

import handlab.models.regression
from handlab.models.errors import ModelError
from handlab.models.regression import (
    NMFLRDecoder,
    SupervisedNMFDecoder,
    activations_from_control,
    mixing_matrix,
    movement_labels,
)

DECODERS = (SupervisedNMFDecoder, NMFLRDecoder)

# True synergies, 8 channels x 4 movements [DoF1+, DoF2+, DoF1-, DoF2-]: each movement drives
# its own pair of channels (2k, 2k+1), so a non-negative S with S W = I exists.
LOADINGS = np.array([[0.8, 0.4], [0.6, 0.9], [0.5, 0.7], [1.0, 0.3]])
W_TRUE = np.zeros((8, 4))
for _k in range(4):
    W_TRUE[2 * _k : 2 * _k + 2, _k] = LOADINGS[_k]
# Antagonist of each movement: the other direction of the same DoF (k <-> k + 2)
ANTAGONIST = np.array([[0, 0, 1, 0], [0, 0, 0, 1], [1, 0, 0, 0], [0, 1, 0, 0]], dtype=float)
FULL = np.eye(4)  # one full-intensity sample of each movement
FULL_Y = np.array([[1.0, 0.0], [0.0, 1.0], [-1.0, 0.0], [0.0, -1.0]])  # M @ FULL.T, by hand


def _prompts(repetitions: int = 3, ramp: int = 25, hold: int = 50, rest: int = 50) -> np.ndarray:
    """Screen-guided calibration: each movement in turn ramps 0 -> 1, holds, ramps down, rests."""
    up = np.linspace(0.0, 1.0, ramp, endpoint=False)
    profile = np.concatenate([np.zeros(rest), up, np.ones(hold), up[::-1]])
    blocks = []
    for k in range(4):
        for _ in range(repetitions):
            a = np.zeros((len(profile), 4))
            a[:, k] = profile
            blocks.append(a)
    return np.vstack(blocks)  # (1800, 4) with the defaults


def _emg(a: np.ndarray, rng: np.random.Generator | None, noise: float = 0.01,
         coactivation: float = 0.0) -> np.ndarray:
    """MAV U^T = (A + beta A P) W^T + |noise|: the antagonist co-activates in proportion."""
    drive = a + coactivation * a @ ANTAGONIST
    u = drive @ W_TRUE.T
    if rng is not None:
        u = u + noise * np.abs(rng.standard_normal(u.shape))
    return u


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(20240613)


@pytest.fixture
def calibration() -> tuple[np.ndarray, np.ndarray]:
    a = _prompts()
    return _emg(a, None), a


# --------------------------------------------------------------------------- helpers


def test_movement_order_and_mixing_matrix():
    assert movement_labels() == ("DoF1+", "DoF2+", "DoF1-", "DoF2-")
    np.testing.assert_array_equal(mixing_matrix(), [[1, 0, -1, 0], [0, 1, 0, -1]])  # eq. (7)
    assert movement_labels(2) == ("DoF1+", "DoF1-")
    np.testing.assert_array_equal(mixing_matrix(6)[2], [0, 0, 1, 0, 0, -1])


@pytest.mark.parametrize("bad", [3, 0, True, 4.0, "4"])
def test_n_movements_must_be_even(bad):
    with pytest.raises(ModelError, match=r"n_movements must be an even integer >= 2 \(two "
                                         rf"directions per degree of freedom\), got {bad!r}"):
        mixing_matrix(bad)


def test_activations_from_control_by_hand():
    a = activations_from_control([[0.5, -0.25], [-1.0, 0.0]])
    np.testing.assert_array_equal(a, [[0.5, 0.0, 0.0, 0.25], [0.0, 0.0, 1.0, 0.0]])
    np.testing.assert_array_equal(a @ mixing_matrix().T, [[0.5, -0.25], [-1.0, 0.0]])
    with pytest.raises(ModelError, match=r"control must have shape \(n_samples, n_dof\), got shape \(2,\)"):
        activations_from_control([0.5, 0.2])
    with pytest.raises(ModelError, match=r"control must contain finite values in \[-1, 1\]"):
        activations_from_control([[1.5, 0.0]])


# --------------------------------------------------------------------------- supervised NMF


def test_nmf_recovers_the_inverse_of_the_synergies(calibration):
    x, a = calibration
    dec = SupervisedNMFDecoder().fit(x, a)
    assert dec.S_.shape == (4, 8) and np.all(dec.S_ >= 0)
    np.testing.assert_allclose(dec.S_ @ W_TRUE, np.eye(4), atol=1e-9)
    np.testing.assert_allclose(dec.activations(x), a, atol=1e-9)
    np.testing.assert_allclose(dec.predict(FULL @ W_TRUE.T), FULL_Y, atol=1e-9)
    assert dec.activation_rmse_ < 1e-9
    np.testing.assert_array_equal(dec.mixing_, mixing_matrix())
    np.testing.assert_allclose(dec.control_weights_, mixing_matrix() @ dec.S_)


def test_nmf_with_noise_recovers_synergies_up_to_scale(rng):
    a = _prompts()
    dec = SupervisedNMFDecoder().fit(_emg(a, rng, noise=0.02), a)
    sw = dec.S_ @ W_TRUE
    scale = np.diag(sw)
    np.testing.assert_allclose(scale, 1.0, atol=0.05)  # rest noise shrinks S a little
    off = sw - np.diag(scale)
    assert np.abs(off).max() < 0.05 * scale.min()


def test_nmf_solution_satisfies_the_kkt_conditions(rng):
    # NNLS optimality, independent of the solver: s >= 0, gradient g = X^T (X s - y) >= 0
    # where s = 0 and g = 0 where s > 0.
    a = _prompts()
    x = _emg(a, rng, noise=0.05, coactivation=0.3)
    dec = SupervisedNMFDecoder().fit(x, a)
    for k in range(4):
        s = dec.S_[k]
        g = x.T @ (x @ s - a[:, k])
        tol = 1e-8 * np.linalg.norm(x.T @ a[:, k])
        assert np.all(s >= 0)
        assert np.all(g[s == 0] >= -tol)
        np.testing.assert_allclose(g[s > 0], 0.0, atol=tol)


# --------------------------------------------------------------------------- NMF + LR


def test_nmf_lr_is_eq_9_of_the_paper(rng):
    a = _prompts()
    x = _emg(a, rng, noise=0.03, coactivation=0.4)
    dec = NMFLRDecoder().fit(x, a)
    # eq. (9) written literally with an explicit inverse, in the paper's orientation
    S, U, A = dec.S_, x.T, a.T
    b_paper = np.linalg.inv(S @ U @ U.T @ S.T) @ S @ U @ A.T
    np.testing.assert_allclose(dec.B_, b_paper, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(dec.W_, dec.B_.T @ dec.S_)
    np.testing.assert_allclose(dec.activations(x), x @ dec.W_.T)  # eq. (8), A_0 = 0
    np.testing.assert_allclose(dec.predict(x), x @ (mixing_matrix() @ dec.B_.T @ dec.S_).T)  # eq. (10)
    # the NMF stage is the same as the plain decoder's
    np.testing.assert_array_equal(dec.S_, SupervisedNMFDecoder().fit(x, a).S_)


def test_nmf_lr_without_coactivation_keeps_b_identity(calibration):
    x, a = calibration
    dec = NMFLRDecoder().fit(x, a)
    np.testing.assert_allclose(dec.B_, np.eye(4), atol=1e-9)
    np.testing.assert_allclose(dec.W_, dec.S_, atol=1e-9)


def test_coactivation_nmf_cannot_reach_the_range_limits_nmf_lr_can(rng):
    # The paper's motivation (sec. IV-C): the antagonist co-activates with beta = 0.5 of the
    # agonist's intensity. S >= 0 cannot subtract it. By hand (noise-free, equal prompts per
    # movement): row k of S uses only movement k's channels, scaled by g = 1 / (1 + beta^2),
    # so a full DoF1+ movement gives a_hat = g [1, 0, beta, 0] and
    # y_1 = g (1 - beta) = 0.5 / 1.25 = 0.4. B, of either sign, undoes the mixing: y_1 = 1.
    beta = 0.5
    a = _prompts()
    x = _emg(a, rng, noise=0.01, coactivation=beta)
    nmf, lr = SupervisedNMFDecoder().fit(x, a), NMFLRDecoder().fit(x, a)
    full_emg = _emg(FULL, None, coactivation=beta)
    y_nmf, y_lr = nmf.predict(full_emg), lr.predict(full_emg)
    expected_nmf = (1 - beta) / (1 + beta**2)
    np.testing.assert_allclose(y_nmf, FULL_Y * expected_nmf, atol=0.02)
    assert np.all(np.abs(y_nmf[FULL_Y != 0]) < 0.45)  # well below the range limit 1
    np.testing.assert_allclose(y_lr, FULL_Y, atol=0.03)  # close to +-1
    assert np.all(np.abs(y_lr[FULL_Y != 0]) > 0.97)
    assert np.any(lr.B_ < -0.1)  # a negative weight does the subtraction
    # lower activation error, on the calibration and on a new recording
    assert lr.activation_rmse_ < 0.5 * nmf.activation_rmse_
    x_new = _emg(a, np.random.default_rng(99), noise=0.01, coactivation=beta)
    err_nmf = np.sqrt(np.mean((nmf.activations(x_new) - a) ** 2))
    err_lr = np.sqrt(np.mean((lr.activations(x_new) - a) ** 2))
    assert err_lr < 0.5 * err_nmf
    assert lr.score(x_new, a) > nmf.score(x_new, a)


def test_singular_b_is_refused_unless_ridge(rng):
    # DoF1- prompted exactly like DoF1+: the two NMF estimates are identical, Z Z^T singular
    a = _prompts()
    a[:, 2] = a[:, 0]
    x = _emg(a, rng, noise=0.01)
    SupervisedNMFDecoder().fit(x, a)  # plain NMF has nothing to invert
    with pytest.raises(ModelError, match=r"S U U\^T S\^T is singular \(condition number of S U = "
                                         r".*\): .* pass alpha > 0 \(ridge, e\.g\. alpha=1e-3\)"):
        NMFLRDecoder().fit(x, a)
    dec = NMFLRDecoder(alpha=1e-3).fit(x, a)
    assert np.all(np.isfinite(dec.B_))
    # the ridge solution by hand: (Z^T Z + alpha I)^-1 Z^T A
    z = x @ dec.S_.T
    np.testing.assert_allclose(dec.B_, np.linalg.solve(z.T @ z + 1e-3 * np.eye(4), z.T @ a),
                               rtol=1e-7, atol=1e-10)


def test_fewer_samples_than_movements_is_singular():
    a = np.array([[1.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 1.0]])
    x = a @ W_TRUE.T
    with pytest.raises(ModelError, match=r"singular \(condition number of S U = inf\): .* fewer "
                                         r"than 4 calibration samples"):
        NMFLRDecoder().fit(x, a)
    assert np.all(np.isfinite(NMFLRDecoder(alpha=1e-3).fit(x, a).B_))


@pytest.mark.parametrize("alpha", [-1.0, math.nan, math.inf, True, "0.1"])
def test_alpha_must_be_non_negative(calibration, alpha):
    x, a = calibration
    with pytest.raises(ModelError, match=rf"alpha must be a finite number >= 0, got {alpha!r}"):
        NMFLRDecoder(alpha=alpha).fit(x, a)


# --------------------------------------------------------------------------- per tick


@pytest.mark.parametrize("cls", DECODERS)
def test_predict_one_equals_predict(cls, rng):
    a = _prompts()
    dec = cls().fit(_emg(a, rng, noise=0.02, coactivation=0.3), a)
    u = rng.uniform(0.0, 1.2, (20, 8))
    expected = dec.predict(u)
    for row, exp in zip(u, expected):
        out = dec.predict_one(row)
        assert isinstance(out, tuple) and len(out) == 2 and all(type(v) is float for v in out)
        np.testing.assert_allclose(out, exp, rtol=1e-12, atol=1e-12)
        assert dec.predict_one(row.tolist()) == out  # the list that transform_one returns
    assert dec.predict_one(tuple(u[0])) == dec.predict_one(u[0])


def _predict_one_by_loop(dec, u) -> tuple[float, ...]:
    """predict_one's arithmetic written plainly: per DoF, 0.0 plus each channel's product in
    channel order."""
    out = [0.0] * dec.control_weights_.shape[0]
    for w_col, v in zip(dec.control_weights_.T.tolist(), np.asarray(u, dtype=float).tolist()):
        for j, w in enumerate(w_col):
            out[j] += w * v
    return tuple(out)


@pytest.mark.parametrize("cls", DECODERS)
def test_predict_one_of_8_channels_and_2_dof_sums_as_the_loop(cls, rng):
    a = _prompts()
    dec = cls().fit(_emg(a, rng, noise=0.02, coactivation=0.3), a)
    assert dec._control_rows_8x2 is not None           # the written-out path
    rows = [rng.uniform(0.0, 1.2, 8), rng.uniform(0.0, 1e-300, 8), rng.uniform(0.0, 1e300, 8),
            np.zeros(8), -np.zeros(8), np.array([0.0, np.nan, 1, 2, 3, 4, 5, 6]),
            np.array([np.inf, 0, 0, 0, 0, 0, 0, 1.0]), *rng.standard_normal((200, 8))]
    for u in rows:
        want = _predict_one_by_loop(dec, u)
        for given in (u, u.tolist(), tuple(u)):
            got = dec.predict_one(given)
            assert type(got) is tuple and all(type(v) is float for v in got)
            assert np.array(got).tobytes() == np.array(want).tobytes()   # bit for bit, NaN too
    other = cls.from_state(*dec.to_state())
    assert other.predict_one(rows[0]) == dec.predict_one(rows[0])


@pytest.mark.parametrize("n_movements", [2, 6])
def test_other_numbers_of_dof(n_movements, rng):
    d = n_movements // 2
    w = np.kron(np.eye(n_movements), [[1.0], [0.5]])  # 2 channels per movement
    a = np.vstack([np.eye(n_movements), rng.uniform(0, 1, (30, n_movements)) ** 3])
    for cls in DECODERS:
        dec = cls(n_movements=n_movements).fit(a @ w.T, a)
        out = dec.predict(a @ w.T)
        assert out.shape == (len(a), d)
        np.testing.assert_allclose(out[:n_movements], mixing_matrix(n_movements).T, atol=1e-8)
        np.testing.assert_allclose(dec.predict_one((a @ w.T)[5]), out[5], atol=1e-12)
        assert dec.predict_one((a @ w.T)[5]) == _predict_one_by_loop(dec, (a @ w.T)[5])


# --------------------------------------------------------------------------- errors


@pytest.mark.parametrize("cls", DECODERS)
def test_y_must_be_the_activation_matrix(cls, calibration):
    x, a = calibration
    with pytest.raises(ModelError, match=r"y must hold the prompted activations, shape \(n_samples, 4\) "
                                         r"with columns \['DoF1\+', 'DoF2\+', 'DoF1-', 'DoF2-'\], got "
                                         r"shape \(1800, 2\); .* activations_from_control\(\)"):
        cls().fit(x, a @ mixing_matrix().T)
    with pytest.raises(ModelError, match=r"got shape \(1800,\)"):
        cls().fit(x, a[:, 0])
    bad = a.copy()
    bad[3, 1] = 1.5
    with pytest.raises(ModelError, match=r"y must hold activation levels in \[0, 1\]; got 1.5 for "
                                         r"movement DoF2\+ at sample 3"):
        cls().fit(x, bad)
    never = a.copy()
    never[:, 3] = 0.0
    with pytest.raises(ModelError, match=r"movement\(s\) \['DoF2-'\] are never prompted"):
        cls().fit(x, never)


@pytest.mark.parametrize("cls", DECODERS)
def test_x_errors(cls, calibration):
    x, a = calibration
    with pytest.raises(ValueError, match=f"Negative values in data passed to {cls.__name__}.fit"):
        cls().fit(-x, a)
    with pytest.raises(ModelError, match="X is all zero: the calibration recorded no EMG activity"):
        cls().fit(np.zeros_like(x), a)
    with pytest.raises(ValueError, match=r"Found array with 1 sample\(s\)"):
        cls().fit(x[:1], a[:1])
    with pytest.raises(ModelError, match=r"n_movements must be an even integer >= 2 .* got 3"):
        cls(n_movements=3).fit(x, a)


@pytest.mark.parametrize("cls", DECODERS)
def test_dead_synergy_is_reported(cls, calibration):
    x, a = calibration
    x = x.copy()
    x[:, 6:] = 0.0  # the electrodes of DoF2- recorded nothing
    with pytest.raises(ModelError, match=r"supervised NMF found an all-zero synergy for "
                                         r"movement\(s\) \['DoF2-'\]"):
        cls().fit(x, a)


@pytest.mark.parametrize("cls", DECODERS)
def test_not_fitted_and_shape_errors(cls, calibration):
    x, a = calibration
    with pytest.raises(NotFittedError):
        cls().predict(x)
    with pytest.raises(NotFittedError, match=rf"This {cls.__name__} instance is not fitted yet"):
        cls().predict_one(x[0])
    dec = cls().fit(x, a)
    with pytest.raises(ModelError, match=r"u must have shape \(8,\) \(one MAV per channel\), got \(7,\)"):
        dec.predict_one(x[0, :7])
    with pytest.raises(ModelError, match=r"got \(1, 8\)"):
        dec.predict_one(x[:1])
    with pytest.raises(ValueError, match=f"X has 7 features, but {cls.__name__} is expecting 8"):
        dec.predict(x[:, :7])
    with pytest.raises(ModelError, match=r"y must hold the prompted activations, shape \(n_samples, 4\), "
                                         r"got shape \(1800, 2\)"):
        dec.score(x, a[:, :2])
    assert dec.score(x, a) == pytest.approx(1.0, abs=1e-12)


@pytest.mark.parametrize("cls", DECODERS)
def test_clone_and_params(cls):
    dec = cls(n_movements=2)
    assert clone(dec).get_params() == dec.get_params()
    assert "random_state" not in dec.get_params()  # NNLS and lstsq are deterministic


def test_docstring_examples_run():
    result = doctest.testmod(handlab.models.regression, optionflags=doctest.NORMALIZE_WHITESPACE)
    assert result.attempted >= 2 and result.failed == 0


# --------------------------------------------------------------------------- scikit-learn checks

# The decoders are fitted on the (n_samples, 4) prompted-activation matrix and predict the
# (n_samples, 2) control signal. Every check that fits on the generic 1-D, (n, 1) or (n, 5)
# target of the check suite therefore stops at the (correct) ModelError about y's shape.
_Y_SHAPE = "fit needs y = prompted activations of shape (n_samples, 4); the check passes another target"
_FIT_CHECKS = (
    "check_fit_score_takes_y", "check_estimators_overwrite_params",
    "check_dont_overwrite_parameters", "check_estimators_fit_returns_self",
    "check_readonly_memmap_input", "check_n_features_in_after_fitting", "check_estimators_dtypes",
    "check_dtype_object", "check_pipeline_consistency", "check_estimators_nan_inf",
    "check_estimators_pickle", "check_f_contiguous_array_estimator", "check_regressors_train",
    "check_regressor_data_not_an_array", "check_regressor_multioutput",
    "check_regressors_no_decision_function", "check_regressors_int",
    "check_methods_sample_order_invariance", "check_methods_subset_invariance",
    "check_fit2d_1feature", "check_dict_unchanged", "check_fit_idempotent",
    "check_fit_check_is_fitted", "check_n_features_in", "check_fit2d_predict1d",
)
# With a valid activation matrix (the adapters below) only the checks that compare the shape of
# predict with the shape of y remain: predict returns the 2-D control signal, not y.
_PREDICT_SHAPE = "predict returns the (n_samples, 2) control signal y = M a, not the shape of the fitted target"
_ADAPTED_FAILURES = {"check_regressors_train": _PREDICT_SHAPE,
                     "check_regressor_multioutput": _PREDICT_SHAPE}


def _activations_for_checks(y) -> np.ndarray:
    """Turn a check-suite target into a valid (n, 4) activation matrix in [0, 1].

    Targets the decoders must refuse (None, NaN, complex, empty) are passed on unchanged.
    """
    if y is None or (isinstance(y, np.ndarray) and np.iscomplexobj(y)):
        return y
    try:
        arr = np.asarray(y, dtype=np.float64)
    except (TypeError, ValueError):
        return y
    if arr.ndim not in (1, 2) or len(arr) == 0 or not np.all(np.isfinite(arr)):
        return y
    y = arr
    first = y.reshape(len(y), -1)[:, 0]
    span = first.max() - first.min()
    a = (first - first.min()) / span if span > 0 else np.full(len(first), 0.5)
    return np.column_stack([a, 1.0 - a, a**2, (1.0 - a) ** 2])


class _AdaptedNMF(SupervisedNMFDecoder):
    """SupervisedNMFDecoder fed the check suite's targets as activation matrices."""

    def fit(self, X, y):
        return super().fit(X, _activations_for_checks(y))

    def score(self, X, y, sample_weight=None):
        return super().score(X, _activations_for_checks(y), sample_weight)


class _AdaptedNMFLR(NMFLRDecoder):
    """NMFLRDecoder fed the check suite's targets; the ridge covers collinear check targets."""

    def fit(self, X, y):
        return super().fit(X, _activations_for_checks(y))

    def score(self, X, y, sample_weight=None):
        return super().score(X, _activations_for_checks(y), sample_weight)


@pytest.mark.parametrize("cls", DECODERS)
@pytest.mark.filterwarnings("ignore::sklearn.exceptions.SkipTestWarning")
def test_scikit_learn_checks_fail_only_on_the_target_shape(cls):
    # The unadapted decoders: every check passes except those listed in _FIT_CHECKS, and each
    # of those fails on the ModelError about y's shape, nothing else. (check_estimator rather
    # than parametrize_with_checks: pytest's formatting of 50 expected-failure tracebacks
    # through scikit-learn's source costs ~20 s.)
    expected = {name: _Y_SHAPE for name in _FIT_CHECKS}
    results = check_estimator(cls(), expected_failed_checks=expected, on_fail=None)
    seen = set()
    for result in results:
        name = result["check_name"].split("(")[0]
        exc = result["exception"]
        if name in expected:
            assert result["status"] == "xfail", f"{name} passed: remove it from _FIT_CHECKS"
            cause = exc if isinstance(exc, ModelError) else exc.__cause__ or exc.__context__
            assert isinstance(cause, ModelError), f"{name}: {exc!r}"
            assert "y must hold the prompted activations, shape (n_samples, 4)" in str(cause)
            seen.add(name)
        else:
            assert result["status"] in ("passed", "skipped"), f"{name}: {exc!r}"
    assert seen == set(expected)


@parametrize_with_checks(
    [_AdaptedNMF(), _AdaptedNMFLR(alpha=1e-6)],
    expected_failed_checks=lambda estimator: dict(_ADAPTED_FAILURES),
)
def test_scikit_learn_estimator_checks(estimator, check):
    check(estimator)
