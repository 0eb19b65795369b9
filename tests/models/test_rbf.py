"""Tests for models.rbf: the RBF network force estimator and the BP network (paper 000)."""

from __future__ import annotations

import doctest
import time

import numpy as np
import pytest
from sklearn.base import clone
from sklearn.exceptions import ConvergenceWarning, NotFittedError
from sklearn.utils.estimator_checks import parametrize_with_checks

import handlab.models.rbf
from handlab.models.errors import ModelError
from handlab.models.rbf import RBFNetworkRegressor, _initial_widths, _loss_and_grad, make_bp_network

SEED = 20240613


def _smooth(X: np.ndarray) -> np.ndarray:
    """The test function y = sin(x1) + 0.5 x2^2."""
    return np.sin(X[:, 0]) + 0.5 * X[:, 1] ** 2


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(SEED)


@pytest.fixture
def smooth_data(rng) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """900 training and 2000 hold-out points, uniform on [-2, 2]^2 (the paper's 900 pairs)."""
    X = rng.uniform(-2.0, 2.0, size=(900, 2))
    X_test = rng.uniform(-2.0, 2.0, size=(2000, 2))
    return X, _smooth(X), X_test, _smooth(X_test)


@pytest.fixture(scope="module")
def fitted() -> tuple[RBFNetworkRegressor, np.ndarray]:
    """A default network (60 nodes) fitted on 8-input EMG-like data, for the per-tick tests."""
    g = np.random.default_rng(SEED + 1)
    X = g.uniform(0.0, 1.0, size=(900, 8))
    y = X @ g.uniform(0.0, 5.0, size=8) + np.sin(3.0 * X[:, 0])
    return RBFNetworkRegressor(random_state=0).fit(X, y), X


def _rmse(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.sqrt(np.mean((a - b) ** 2)))


# --------------------------------------------------------------------------- accuracy


def test_fits_a_smooth_function_to_the_stated_hold_out_rmse(smooth_data):
    # Measured with this seed: hold-out RMSE 0.0207 after 70 full-batch Adam epochs, 0.17 s
    # (y spans [-1.0, 3.0], std 0.99). The bound leaves a factor of 2.
    X, y, X_test, y_test = smooth_data
    start = time.perf_counter()
    net = RBFNetworkRegressor(random_state=0).fit(X, y)
    elapsed = time.perf_counter() - start
    assert net.n_centers_ == 60
    assert _rmse(net.predict(X_test), y_test) < 0.04
    assert net.loss_curve_[-1] < 0.1 * net.loss_curve_[0]  # training improved on the init
    assert len(net.loss_curve_) == net.n_iter_ < net.max_iter  # stopped on tol, converged
    assert elapsed < 10.0


def test_mini_batch_training_also_fits(smooth_data):
    X, y, X_test, y_test = smooth_data
    net = RBFNetworkRegressor(batch_size=64, random_state=0).fit(X, y)
    assert _rmse(net.predict(X_test), y_test) < 0.1  # measured 0.024
    assert net.loss_curve_[-1] < net.loss_curve_[0]


def test_early_stopping_keeps_the_best_validation_epoch(smooth_data):
    X, y, X_test, y_test = smooth_data
    net = RBFNetworkRegressor(early_stopping=True, validation_fraction=0.1, random_state=0)
    net.fit(X, y)
    assert len(net.validation_loss_curve_) == len(net.loss_curve_) == net.n_iter_
    assert net.best_loss_ == min(net.validation_loss_curve_)
    assert _rmse(net.predict(X_test), y_test) < 0.04  # measured 0.022
    assert RBFNetworkRegressor(random_state=0).fit(X, y).validation_loss_curve_ is None


def test_all_parameters_are_trained_from_the_documented_initialisation(smooth_data):
    X, y, _, _ = smooth_data
    with pytest.warns(ConvergenceWarning, match=r"maximum iterations \(1\) reached"):
        start = RBFNetworkRegressor(max_iter=1, learning_rate=1e-12, random_state=0).fit(X, y)
    # Initial widths: mean distance from each centre to its 2 nearest other centres.
    dist = np.linalg.norm(start.centers_[:, None] - start.centers_[None], axis=2)
    np.fill_diagonal(dist, np.inf)
    expected = np.sort(dist, axis=1)[:, :2].mean(axis=1)
    np.testing.assert_allclose(start.widths_, expected, rtol=1e-9)
    np.testing.assert_allclose(_initial_widths(start.centers_), expected, rtol=1e-9)

    trained = RBFNetworkRegressor(random_state=0).fit(X, y)
    assert np.max(np.abs(trained.centers_ - start.centers_)) > 0.01  # P moved
    assert np.max(np.abs(np.log(trained.widths_ / start.widths_))) > 0.01  # delta moved
    assert np.max(np.abs(trained.weights_ - start.weights_)) > 0.01  # w moved
    assert trained.intercept_ != start.intercept_  # b moved


def test_stored_parameters_are_the_network_of_the_paper(fitted):
    # F = sum_i w_i exp(-||E - P_i||^2 / delta_i^2) + b with E = (X - mean_) / scale_.
    net, X = fitted
    E = (X[:50] - net.mean_) / net.scale_
    d2 = ((E[:, None, :] - net.centers_[None]) ** 2).sum(axis=2)
    a = np.exp(-d2 / net.widths_**2)
    np.testing.assert_allclose(net.hidden_activations(X[:50]), a, rtol=1e-10, atol=1e-14)
    np.testing.assert_allclose(net.predict(X[:50]), a @ net.weights_ + net.intercept_,
                               rtol=1e-10)


def test_units_of_input_and_target_do_not_matter(smooth_data):
    # Standardisation inside the estimator: EMG in V or mV, force in N or dN, same network.
    X, y, X_test, _ = smooth_data
    a = RBFNetworkRegressor(random_state=0).fit(X, y)
    b = RBFNetworkRegressor(random_state=0).fit(1000.0 * X + 3.0, 10.0 * y)
    np.testing.assert_allclose(b.predict(1000.0 * X_test + 3.0) / 10.0, a.predict(X_test),
                               rtol=0, atol=1e-8)


# --------------------------------------------------------------------------- gradient


def test_analytic_gradient_matches_central_differences():
    g = np.random.default_rng(3)
    X = g.normal(size=(7, 3))
    y = g.normal(size=7)
    P = g.normal(size=(4, 3))
    delta = g.uniform(0.8, 1.6, size=4)
    w = g.normal(size=4)
    b = 0.3
    loss, gP, gd, gw, gb = _loss_and_grad(X, y, P, delta, w, b)
    r = np.exp(-((X[:, None] - P[None]) ** 2).sum(axis=2) / delta**2) @ w + b - y
    assert loss == pytest.approx(np.mean(r**2), rel=1e-12)

    h = 1e-6
    params = {"P": P, "delta": delta, "w": w}
    analytic = {"P": gP, "delta": gd, "w": gw}

    def f(P_, d_, w_, b_):
        return _loss_and_grad(X, y, P_, d_, w_, b_)[0]

    for name, value in params.items():
        numeric = np.zeros_like(value)
        for idx in np.ndindex(value.shape):
            plus, minus = {k: v.copy() for k, v in params.items()}, {k: v.copy() for k, v in
                                                                    params.items()}
            plus[name][idx] += h
            minus[name][idx] -= h
            numeric[idx] = (f(plus["P"], plus["delta"], plus["w"], b)
                            - f(minus["P"], minus["delta"], minus["w"], b)) / (2 * h)
        np.testing.assert_allclose(analytic[name], numeric, rtol=1e-6, atol=1e-9,
                                   err_msg=f"gradient in {name}")
    numeric_b = (f(P, delta, w, b + h) - f(P, delta, w, b - h)) / (2 * h)
    assert gb == pytest.approx(numeric_b, rel=1e-6, abs=1e-9)


# --------------------------------------------------------------------------- reproducibility


@pytest.mark.parametrize("kw", [{}, {"batch_size": 100}, {"early_stopping": True}])
def test_same_random_state_gives_the_same_fit(smooth_data, kw):
    X, y, X_test, _ = smooth_data
    X, y = X[:300], y[:300]
    a = RBFNetworkRegressor(n_centers=20, random_state=7, **kw).fit(X, y)
    b = clone(a).fit(X, y)
    np.testing.assert_array_equal(a.predict(X_test), b.predict(X_test))
    assert a.loss_curve_ == b.loss_curve_
    c = RBFNetworkRegressor(n_centers=20, random_state=8, **kw).fit(X, y)
    assert not np.array_equal(a.centers_, c.centers_)


# --------------------------------------------------------------------------- per tick


def test_predict_one_equals_predict(fitted):
    net, X = fitted
    one = np.array([net.predict_one(x) for x in X[:200]])
    np.testing.assert_allclose(one, net.predict(X[:200]), rtol=1e-12, atol=1e-12)
    assert isinstance(net.predict_one(X[0]), float)
    assert net.predict_one(X[0].tolist()) == net.predict_one(X[0])


def test_predict_one_is_cheap(fitted):
    # Measured ~10 us per call (60 nodes, 8 inputs) on an idle core; the bound allows a
    # loaded CI machine while still catching an accidental validate_data() per tick (~100 us).
    net, X = fitted
    e = X[0].copy()
    n = 2000
    best = min(_time(lambda: net.predict_one(e), n) for _ in range(5))
    assert best / n < 60e-6


def _time(fn, n: int) -> float:
    start = time.perf_counter()
    for _ in range(n):
        fn()
    return time.perf_counter() - start


def test_predict_one_nan_in_gives_nan_out(fitted):
    net, X = fitted
    e = X[0].copy()
    e[3] = np.nan
    assert np.isnan(net.predict_one(e))


# --------------------------------------------------------------------------- errors


@pytest.mark.parametrize(
    ("kw", "message"),
    [
        ({"n_centers": 0}, r"n_centers must be an integer >= 1, got 0"),
        ({"n_centers": 2.5}, r"n_centers must be an integer >= 1, got 2.5"),
        ({"max_iter": True}, r"max_iter must be an integer >= 1, got True"),
        ({"learning_rate": 0.0}, r"learning_rate must be a number in \(0, inf\), got 0.0"),
        ({"tol": -1e-3}, r"tol must be a number in \[0, inf\), got -0.001"),
        ({"n_iter_no_change": 0}, r"n_iter_no_change must be an integer >= 1, got 0"),
        ({"validation_fraction": 1.0},
         r"validation_fraction must be a number in \(0, 1\), got 1.0"),
        ({"batch_size": "auto"},
         r"batch_size must be None \(full batch\) or an integer >= 1, got 'auto'"),
        ({"batch_size": 0}, r"batch_size must be None \(full batch\) or an integer >= 1, got 0"),
        ({"early_stopping": "yes"}, r"early_stopping must be True or False, got 'yes'"),
    ],
)
def test_bad_parameters_are_refused_at_fit(smooth_data, kw, message):
    X, y, _, _ = smooth_data
    net = RBFNetworkRegressor(**kw)  # __init__ only stores
    with pytest.raises(ModelError, match=message):
        net.fit(X, y)


def test_input_errors(fitted, smooth_data):
    with pytest.raises(NotFittedError, match=r"RBFNetworkRegressor instance is not fitted yet"):
        RBFNetworkRegressor().predict(np.zeros((2, 8)))
    with pytest.raises(NotFittedError, match=r"not fitted yet\. Call 'fit' with calibration"):
        RBFNetworkRegressor().predict_one(np.zeros(8))
    net, X = fitted
    with pytest.raises(ModelError, match=r"e must have shape \(8,\) \(one value per input\), "
                                         r"got shape \(7,\)"):
        net.predict_one(X[0, :7])
    with pytest.raises(ModelError, match=r"got shape \(1, 8\)"):
        net.predict_one(X[:1])
    with pytest.raises(ValueError, match=r"X has 7 features, but RBFNetworkRegressor is "
                                         r"expecting 8 features as input"):
        net.predict(X[:, :7])
    with pytest.raises(ValueError, match=r"Input X contains NaN"):
        RBFNetworkRegressor().fit(np.full((10, 2), np.nan), np.zeros(10))
    with pytest.raises(ValueError, match=r"Found array with 1 sample\(s\)"):
        RBFNetworkRegressor().fit(np.zeros((1, 2)), np.zeros(1))
    with pytest.raises(ModelError, match=r"early_stopping=True needs at least 3 samples"):
        RBFNetworkRegressor(early_stopping=True).fit(np.eye(2), np.zeros(2))


def test_fewer_distinct_samples_than_centres_warns_and_uses_one_node_each(rng):
    X = np.repeat(rng.normal(size=(12, 3)), 5, axis=0)  # 60 rows, 12 distinct
    y = X.sum(axis=1)
    with pytest.warns(UserWarning, match=r"n_centers=60 but the training data hold only 12 "
                                         r"distinct samples; using 12 nodes"):
        net = RBFNetworkRegressor(random_state=0).fit(X, y)
    assert net.n_centers_ == 12 and net.centers_.shape == (12, 3)


@pytest.mark.filterwarnings("ignore::RuntimeWarning")  # overflow on the way to NaN
def test_divergence_is_reported(smooth_data):
    X, y, _, _ = smooth_data
    with pytest.raises(ModelError, match=r"training diverged at epoch \d+ .*lower learning_rate"):
        RBFNetworkRegressor(learning_rate=1e6, max_iter=50, random_state=0).fit(X, y)


# --------------------------------------------------------------------------- BP network


def test_bp_network_is_the_papers_50_10_linear_output_network(smooth_data):
    X, y, X_test, y_test = smooth_data
    bp = make_bp_network(random_state=0)
    assert [name for name, _ in bp.steps] == ["scaler", "mlp"]
    mlp = bp.named_steps["mlp"]
    assert mlp.hidden_layer_sizes == (50, 10)
    assert mlp.random_state == 0
    bp.fit(X[:300], y[:300])
    assert mlp.out_activation_ == "identity"  # linear output, not the paper's softmax
    assert [c.shape for c in mlp.coefs_] == [(2, 50), (50, 10), (10, 1)]
    assert bp.score(X_test, y_test) > 0.9  # measured 0.98 with this seed


def test_bp_network_keywords(smooth_data):
    bp = make_bp_network(random_state=1, alpha=0.01, max_iter=50)
    assert bp.named_steps["mlp"].alpha == 0.01 and bp.named_steps["mlp"].max_iter == 50
    with pytest.raises(ModelError, match=r"make_bp_network: unknown MLPRegressor parameter "
                                         r"'hiden_layer_sizes'\. Did you mean "
                                         r"'hidden_layer_sizes'\?"):
        make_bp_network(hiden_layer_sizes=(20, 20))


# --------------------------------------------------------------------------- contract


def test_docstring_examples():
    result = doctest.testmod(handlab.models.rbf, extraglobs={"np": np})
    assert result.attempted >= 3
    assert result.failed == 0


# Every scikit-learn estimator check passes with the default parameters (60 nodes); none is
# listed as an expected failure. The checks' small data sets (10-50 distinct samples) make the
# fit use fewer nodes, with the UserWarning tested above.
@pytest.mark.filterwarnings("ignore:RBFNetworkRegressor. n_centers=60:UserWarning")
@parametrize_with_checks([RBFNetworkRegressor(random_state=0)])
def test_scikit_learn_estimator_checks(estimator, check):
    check(estimator)
