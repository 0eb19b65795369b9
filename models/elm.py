"""Extreme learning machine classifier (paper 003, section III).

An ELM is a single-hidden-layer network whose input weights are drawn at random and never
trained; only the output layer is solved, in closed form:

1. input weights ``W`` (n_features x n_hidden) and biases ``b`` (n_hidden) uniform in [-1, 1];
2. hidden-layer outputs ``H = g(X W + b)`` with the sigmoid ``g(z) = 1 / (1 + exp(-z))``;
3. output weights ``beta = pinv(H) T``, ``T`` the one-hot targets (n_samples x n_classes,
   1 for the sample's class, 0 elsewhere), computed as the minimum-norm least-squares
   solution of ``H beta = T`` (``numpy.linalg.lstsq``, the same matrix without forming
   ``pinv(H)``; singular values below ``max(n_samples, n_hidden) * eps`` times the largest
   are treated as zero);
4. predicted class ``argmax_k (H beta)_k``.

The paper gives no number of hidden nodes (``n_hidden``; choose it by cross-validation) and
uses the plain Moore-Penrose inverse (``alpha=0``, the default). ``alpha > 0`` replaces it by
the ridge solution ``beta = (H^T H + alpha I)^-1 H^T T`` (Huang et al., IEEE TSMC-B 42(2), 2012,
513-529), which is better conditioned when ``n_hidden`` approaches the number of samples.

ELM outputs are least-squares fits of 0/1 targets, not probabilities, so the classifier offers
``decision_function`` (one score per class) and no ``predict_proba``.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from scipy.special import expit
from sklearn.base import BaseEstimator, ClassifierMixin
from sklearn.utils import check_random_state
from sklearn.utils.multiclass import check_classification_targets
from sklearn.utils.validation import check_is_fitted, validate_data

from .checks import check_int, check_nonnegative

__all__ = ["ELMClassifier"]


class ELMClassifier(ClassifierMixin, BaseEstimator):
    """Extreme learning machine: random sigmoid hidden layer, least-squares output layer.

    Parameters
    ----------
    n_hidden : int, default=100
        Number of hidden nodes, >= 1 (not given in paper 003).
    alpha : float, default=0.0
        Ridge term, >= 0; 0 = the paper's ``beta = pinv(H) T``.
    random_state : int, RandomState instance or None, default=None
        Seed of the input weights and biases; fix it for reproducible fits.

    Attributes
    ----------
    classes_ : ndarray, shape (n_classes,)
        Class labels, sorted.
    n_features_in_ : int
        Number of features seen in fit.
    input_weights_ : ndarray, shape (n_features, n_hidden)
        W, uniform in [-1, 1].
    biases_ : ndarray, shape (n_hidden,)
        b, uniform in [-1, 1].
    output_weights_ : ndarray, shape (n_hidden, n_classes)
        beta.

    Examples
    --------
    >>> X = np.array([[0.0, 0.0], [0.1, 0.2], [1.0, 1.0], [0.9, 1.1]])
    >>> y = np.array(["rest", "rest", "fist", "fist"])
    >>> clf = ELMClassifier(n_hidden=10, random_state=0).fit(X, y)
    >>> clf.predict([[0.05, 0.1], [1.0, 0.9]]).tolist()
    ['rest', 'fist']
    """

    def __init__(self, n_hidden: int = 100, alpha: float = 0.0, random_state: Any = None) -> None:
        self.n_hidden = n_hidden
        self.alpha = alpha
        self.random_state = random_state

    def _validated_params(self) -> tuple[int, float]:
        k = check_int("n_hidden", self.n_hidden, minimum=1)
        a = check_nonnegative("alpha", self.alpha, expected="a finite number >= 0")
        return k, a

    def _hidden(self, X: np.ndarray) -> np.ndarray:
        """H = sigmoid(X W + b), shape (n_samples, n_hidden)."""
        return expit(X @ self.input_weights_ + self.biases_)

    def fit(self, X: Any, y: Any) -> ELMClassifier:
        """Draw the hidden layer and solve the output weights.

        Parameters
        ----------
        X : array_like, shape (n_samples, n_features)
            Training features; standardise them first (e.g. ``StandardScaler``): with weights
            in [-1, 1], features of large magnitude saturate the sigmoids.
        y : array_like, shape (n_samples,)
            Class labels.

        Returns
        -------
        self
        """
        n_hidden, alpha = self._validated_params()
        X, y = validate_data(self, X, y, dtype=np.float64)
        check_classification_targets(y)
        self.classes_, y_index = np.unique(y, return_inverse=True)
        targets = np.zeros((X.shape[0], self.classes_.shape[0]))
        targets[np.arange(X.shape[0]), y_index] = 1.0

        rng = check_random_state(self.random_state)
        self.input_weights_ = rng.uniform(-1.0, 1.0, size=(X.shape[1], n_hidden))
        self.biases_ = rng.uniform(-1.0, 1.0, size=n_hidden)
        h = self._hidden(X)
        if alpha == 0.0:
            # pinv(H) T is the minimum-norm least-squares solution of H beta = T; LAPACK's
            # gelsd (lstsq) computes it without forming pinv(H), several times faster.
            rcond = max(h.shape) * np.finfo(np.float64).eps
            self.output_weights_ = np.linalg.lstsq(h, targets, rcond=rcond)[0]
        else:
            gram = h.T @ h
            gram[np.diag_indices_from(gram)] += alpha
            self.output_weights_ = np.linalg.solve(gram, h.T @ targets)
        return self

    def to_state(self) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        """The fitted classifier as data, for :mod:`handlab.models.persist`.

        Returns
        -------
        params : dict
            The constructor parameters and ``n_features_in_``.
        arrays : dict of str to ndarray
            ``classes_``, ``input_weights_``, ``biases_`` and ``output_weights_``.
        """
        check_is_fitted(self)
        params = {**self.get_params(), "n_features_in_": self.n_features_in_}
        arrays = {k: getattr(self, k) for k in ("classes_", "input_weights_", "biases_",
                                                 "output_weights_")}
        return params, arrays

    @classmethod
    def from_state(cls, params: dict[str, Any], arrays: dict[str, np.ndarray]) -> ELMClassifier:
        """The fitted classifier of :meth:`to_state`'s ``(params, arrays)``; it scores and
        predicts exactly as the one that was stored."""
        clf = cls(**{k: params[k] for k in cls().get_params()})
        clf._validated_params()
        clf.n_features_in_ = int(params["n_features_in_"])
        for key in ("classes_", "input_weights_", "biases_", "output_weights_"):
            setattr(clf, key, arrays[key])
        return clf

    def decision_function(self, X: Any) -> np.ndarray:
        """Output-layer scores ``H beta``.

        Parameters
        ----------
        X : array_like, shape (n_samples, n_features)

        Returns
        -------
        ndarray, shape (n_samples, n_classes), or (n_samples,) for two classes
            One least-squares score per class (near 1 for the predicted class, near 0 for the
            others; not probabilities). For two classes, as in scikit-learn, the score of
            ``classes_[1]`` minus that of ``classes_[0]`` (positive = ``classes_[1]``).
        """
        check_is_fitted(self)
        X = validate_data(self, X, dtype=np.float64, reset=False)
        scores = self._hidden(X) @ self.output_weights_
        if scores.shape[1] == 2:
            return scores[:, 1] - scores[:, 0]
        return scores

    def predict(self, X: Any) -> np.ndarray:
        """Class of the largest output score.

        Parameters
        ----------
        X : array_like, shape (n_samples, n_features)

        Returns
        -------
        ndarray, shape (n_samples,)
            Labels from ``classes_``.
        """
        check_is_fitted(self)
        X = validate_data(self, X, dtype=np.float64, reset=False)
        scores = self._hidden(X) @ self.output_weights_
        return self.classes_[np.argmax(scores, axis=1)]
