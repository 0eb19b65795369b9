"""Tests for models.elm.ELMClassifier (paper 003, PROTOCOLS.md section 6a)."""

from __future__ import annotations

import doctest

import numpy as np
import pytest
from scipy.special import expit
from sklearn.base import clone
from sklearn.exceptions import NotFittedError
from sklearn.model_selection import cross_val_score
from sklearn.pipeline import make_pipeline
from sklearn.preprocessing import StandardScaler
from sklearn.utils.estimator_checks import parametrize_with_checks

import handlab.models.elm
from handlab.models.elm import ELMClassifier
from handlab.models.errors import ModelError


@pytest.fixture
def blobs() -> tuple[np.ndarray, np.ndarray]:
    """Three well separated clusters of 30 points in 4-D, labels 'relaxed', 'fist', 'pinch'."""
    rng = np.random.default_rng(42)
    centres = np.array([[0, 0, 0, 0], [3, 3, 0, 0], [0, 0, 3, 3]], dtype=float)
    x = np.concatenate([c + 0.3 * rng.normal(size=(30, 4)) for c in centres])
    y = np.repeat(np.array(["relaxed", "fist", "pinch"]), 30)
    return x, y


def test_fits_separable_problem_perfectly(blobs):
    x, y = blobs
    clf = ELMClassifier(n_hidden=40, random_state=0).fit(x, y)
    assert clf.score(x, y) == 1.0
    assert clf.classes_.tolist() == ["fist", "pinch", "relaxed"]
    assert clf.n_features_in_ == 4
    rng = np.random.default_rng(7)  # fresh points from the same clusters
    fresh = np.array([[3, 3, 0, 0], [0, 0, 3, 3], [0, 0, 0, 0]]) + 0.3 * rng.normal(size=(3, 4))
    assert clf.predict(fresh).tolist() == ["fist", "pinch", "relaxed"]


def test_fit_is_the_papers_algorithm(blobs):
    x, y = blobs
    clf = ELMClassifier(n_hidden=25, random_state=3).fit(x, y)
    w, b = clf.input_weights_, clf.biases_
    assert w.shape == (4, 25) and b.shape == (25,)
    assert w.min() >= -1 and w.max() <= 1 and b.min() >= -1 and b.max() <= 1
    rng = np.random.RandomState(3)  # the documented draw: W first, then b
    np.testing.assert_array_equal(w, rng.uniform(-1, 1, size=(4, 25)))
    np.testing.assert_array_equal(b, rng.uniform(-1, 1, size=25))
    h = 1.0 / (1.0 + np.exp(-(x @ w + b)))
    t = (y[:, None] == clf.classes_[None, :]).astype(float)  # one-hot targets
    beta = np.linalg.pinv(h) @ t
    np.testing.assert_allclose(clf.output_weights_, beta, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(clf.decision_function(x), h @ beta, rtol=1e-10, atol=1e-12)
    assert clf.predict(x).tolist() == clf.classes_[np.argmax(h @ beta, axis=1)].tolist()


def test_ridge_term(blobs):
    x, y = blobs
    alpha = 0.5
    clf = ELMClassifier(n_hidden=25, alpha=alpha, random_state=3).fit(x, y)
    h = expit(x @ clf.input_weights_ + clf.biases_)
    t = (y[:, None] == clf.classes_[None, :]).astype(float)
    beta = np.linalg.solve(h.T @ h + alpha * np.eye(25), h.T @ t)
    np.testing.assert_allclose(clf.output_weights_, beta, rtol=1e-10)
    # a tiny ridge term changes the solution little when H has full column rank
    tiny = ELMClassifier(n_hidden=25, alpha=1e-10, random_state=3).fit(x, y)
    plain = ELMClassifier(n_hidden=25, random_state=3).fit(x, y)
    np.testing.assert_allclose(tiny.decision_function(x), plain.decision_function(x), atol=1e-4)


def test_reproducible_with_random_state(blobs):
    x, y = blobs
    a = ELMClassifier(n_hidden=30, random_state=11).fit(x, y)
    b = clone(a).fit(x, y)
    np.testing.assert_array_equal(a.input_weights_, b.input_weights_)
    np.testing.assert_array_equal(a.decision_function(x), b.decision_function(x))
    seeded = ELMClassifier(n_hidden=30, random_state=np.random.RandomState(11)).fit(x, y)
    np.testing.assert_array_equal(seeded.input_weights_, a.input_weights_)


def test_differs_with_another_seed(blobs):
    x, y = blobs
    a = ELMClassifier(n_hidden=30, random_state=11).fit(x, y)
    b = ELMClassifier(n_hidden=30, random_state=12).fit(x, y)
    assert not np.allclose(a.input_weights_, b.input_weights_)
    assert not np.allclose(a.decision_function(x), b.decision_function(x))


def test_binary_decision_function_is_one_column(blobs):
    x, y = blobs
    keep = y != "pinch"
    clf = ELMClassifier(n_hidden=20, random_state=0).fit(x[keep], y[keep])
    d = clf.decision_function(x[keep])
    assert d.shape == (keep.sum(),)
    assert clf.predict(x[keep]).tolist() == np.where(d > 0, clf.classes_[1],
                                                     clf.classes_[0]).tolist()


def test_in_a_pipeline_with_cross_validation(blobs):
    x, y = blobs
    pipe = make_pipeline(StandardScaler(), ELMClassifier(n_hidden=30, random_state=0))
    assert cross_val_score(pipe, x, y, cv=3).min() == 1.0


@pytest.mark.parametrize("params, match", [
    ({"n_hidden": 0}, r"n_hidden must be an integer >= 1, got 0"),
    ({"n_hidden": 10.0}, r"n_hidden must be an integer >= 1, got 10.0"),
    ({"n_hidden": True}, r"n_hidden must be an integer >= 1, got True"),
    ({"alpha": -1.0}, r"alpha must be a finite number >= 0, got -1.0"),
    ({"alpha": float("nan")}, r"alpha must be a finite number >= 0, got nan"),
    ({"alpha": "0"}, r"alpha must be a finite number >= 0, got '0'"),
])
def test_parameter_errors(blobs, params, match):
    x, y = blobs
    with pytest.raises(ModelError, match=match):
        ELMClassifier(**params).fit(x, y)


def test_input_errors(blobs):
    x, y = blobs
    with pytest.raises(NotFittedError, match=r"ELMClassifier instance is not fitted yet"):
        ELMClassifier().predict(x)
    clf = ELMClassifier(n_hidden=10, random_state=0).fit(x, y)
    with pytest.raises(ValueError, match=r"X has 3 features, but ELMClassifier is expecting 4"):
        clf.predict(x[:, :3])
    with pytest.raises(ValueError, match=r"Unknown label type"):
        ELMClassifier().fit(x, np.linspace(0, 1, x.shape[0]))
    with pytest.raises(ValueError, match=r"Input X contains NaN"):
        ELMClassifier().fit(np.full_like(x, np.nan), y)


def test_docstring_examples():
    result = doctest.testmod(handlab.models.elm, extraglobs={"np": np})
    assert result.attempted >= 1
    assert result.failed == 0


# Every scikit-learn estimator check passes; none needs to be marked as an expected failure.
@parametrize_with_checks([ELMClassifier(random_state=0)])
def test_scikit_learn_estimator_checks(estimator, check):
    check(estimator)
