"""Supervised-NMF and NMF+LR decoders: EMG MAV -> movement activations -> 2-D control signal.

Paper 004, sec. IV-B and IV-C, eqs. (5)-(10). Notation of the paper
(samples as columns) and of this module (samples as rows, scikit-learn convention):

===============  ==================  ===========================================
paper            here                meaning
===============  ==================  ===========================================
A (m x T)        ``y`` (T, m)        prompted activation levels a_k(t) in [0, 1]
U (8 x T)        ``X`` (T, 8)        (compensated) MAV of the 8 EMG channels
S (m x 8), >= 0  ``S_`` (m, 8)       synergy / de-mixing matrix, A ~= S U
B (m x m)        ``B_`` (m, m)       linear-regression weights of NMF+LR
B^T S            ``W_`` (m, 8)       precomputed, a_hat' = W u
M (2 x m)        ``mixing_`` (2, m)  ``[[1, 0, -1, 0], [0, 1, 0, -1]]``, y = M a
===============  ==================  ===========================================

Movement order (``n_movements = 4``): ``[DoF1+, DoF2+, DoF1-, DoF2-]``, so that
``y_1 = a_1 - a_3`` and ``y_2 = a_2 - a_4`` (eq. 7). In general ``n_movements = 2 d`` movements
for d degrees of freedom, the d positive directions first, and ``M = [I_d, -I_d]``
(:func:`movement_labels`, :func:`mixing_matrix`).

Supervised NMF (eqs. 4-6)
-------------------------
Both factors' "data" are known in calibration: the prompted activations A and the recorded
MAV U. Only S is unknown, so minimising ``||A - S U||_F`` over ``S >= 0`` is a convex
non-negative least-squares problem that splits into one independent problem per movement
(row of S): ``min ||U^T s_k - a_k||_2, s_k >= 0``. Each is solved exactly with
:func:`scipy.optimize.nnls` (Lawson-Hanson active-set method). Multiplicative updates
(Lee-Seung), the usual NMF solver, would converge to the same optimum only asymptotically,
need a stopping tolerance and a (random) initialisation, and stall at exact zeros; the
active-set method terminates with the exact optimum (checked in the tests through the KKT
conditions) and is deterministic, so the decoders take no ``random_state``.

NMF + LR (eqs. 8-10)
--------------------
With ``Z = S U`` (the NMF activation estimates over the calibration), eq. (9)
``B = (Z Z^T)^-1 Z A^T`` is the least-squares solution of ``Z^T B ~= A^T`` with the offset
A_0 = 0. It is computed with :func:`numpy.linalg.lstsq` on ``Z^T`` (not with an explicit
inverse of the normal matrix, whose condition number is the square of Z's). B may be of
either sign: this is what lets NMF+LR subtract an antagonist's co-activation, which the
non-negative S cannot, so that full-intensity movements reach the range limits (+-1). When
``Z Z^T`` is singular (two movements' activation estimates are proportional, e.g. identical
prompts or identical rows of S) the fit stops with a :class:`~handlab.models.errors.ModelError`
unless a ridge penalty ``alpha > 0`` is given: ``B = (Z Z^T + alpha I)^-1 Z A^T``.
``W = B^T S`` is precomputed, so the per-sample cost equals that of NMF.

Scikit-learn contract
---------------------
Both decoders are scikit-learn regressors: ``__init__`` stores parameters, ``fit(X, y)``
validates and returns ``self``, fitted attributes end in ``_``. Two deliberate departures:
``y`` of ``fit`` is the (T, m) activation matrix while :meth:`predict` returns the (T, d)
control signal ``y = M a_hat`` (eq. 7/10), and :meth:`score` is therefore the R^2 of the
control signal against the prompted one, ``M a``. The estimator checks that feed a 1-D or
one-column target are expected to fail (listed in the tests).
"""

from __future__ import annotations

import logging
import numbers
from typing import Any

import numpy as np
from scipy.optimize import nnls
from sklearn.base import BaseEstimator, RegressorMixin
from sklearn.exceptions import NotFittedError
from sklearn.metrics import r2_score
from sklearn.utils import Tags
from sklearn.utils.validation import check_is_fitted, check_non_negative, validate_data

from .checks import check_nonnegative
from .errors import ModelError

__all__ = [
    "NMFLRDecoder",
    "SupervisedNMFDecoder",
    "activations_from_control",
    "mixing_matrix",
    "movement_labels",
]

logger = logging.getLogger(__name__)

#: Z Z^T counts as singular when its smallest singular value is below this fraction of the
#: largest (Z's condition number above 1e7, the normal matrix's above 1e14).
_SINGULAR_RTOL = 1e-7


# --------------------------------------------------------------------------- helpers


def _check_n_movements(n_movements: Any) -> int:
    if (
        isinstance(n_movements, bool)
        or not isinstance(n_movements, numbers.Integral)
        or n_movements < 2
        or n_movements % 2
    ):
        raise ModelError(
            "n_movements must be an even integer >= 2 (two directions per degree of freedom), "
            f"got {n_movements!r}"
        )
    return int(n_movements)


def movement_labels(n_movements: int = 4) -> tuple[str, ...]:
    """Names of the movements in the order of the columns of ``y`` and rows of ``S_``.

    Parameters
    ----------
    n_movements : int, default=4
        Even, >= 2.

    Returns
    -------
    tuple of str
        ``("DoF1+", "DoF2+", "DoF1-", "DoF2-")`` for 4 movements: the positive directions
        of every DoF first, then the negative ones in the same DoF order.
    """
    m = _check_n_movements(n_movements)
    d = m // 2
    return tuple(f"DoF{j + 1}+" for j in range(d)) + tuple(f"DoF{j + 1}-" for j in range(d))


def mixing_matrix(n_movements: int = 4) -> np.ndarray:
    """M with ``y = M a``: each DoF's control signal is its + activation minus its - one.

    Parameters
    ----------
    n_movements : int, default=4
        Even, >= 2.

    Returns
    -------
    ndarray, shape (n_movements // 2, n_movements)
        ``[I, -I]``; ``[[1, 0, -1, 0], [0, 1, 0, -1]]`` for 4 movements (eq. 7).
    """
    d = _check_n_movements(n_movements) // 2
    return np.hstack([np.eye(d), -np.eye(d)])


def activations_from_control(control: Any) -> np.ndarray:
    """Split a prompted control signal into the activations of the two directions per DoF.

    For a calibration that prompts the cursor position rather than the movements:
    ``a_j+ = max(y_j, 0)``, ``a_j- = max(-y_j, 0)``, so that ``M a = y``.

    Parameters
    ----------
    control : array_like, shape (n_samples, n_dof)
        Prompted control signal, each value in [-1, 1].

    Returns
    -------
    ndarray, shape (n_samples, 2 n_dof)
        Activations in [0, 1], in the order of :func:`movement_labels`.
    """
    y = np.asarray(control, dtype=np.float64)
    if y.ndim != 2 or y.shape[1] < 1:
        raise ModelError(f"control must have shape (n_samples, n_dof), got shape {y.shape}")
    if not np.all(np.isfinite(y)) or np.any(np.abs(y) > 1):
        raise ModelError("control must contain finite values in [-1, 1]")
    return np.hstack([np.maximum(y, 0.0), np.maximum(-y, 0.0)])


def _nnls_rows(X: np.ndarray, Y: np.ndarray, labels: tuple[str, ...]) -> np.ndarray:
    """S >= 0 minimising ||Y - X S^T||_F, one NNLS problem per movement; shape (m, n_ch)."""
    S = np.empty((Y.shape[1], X.shape[1]))
    for k in range(Y.shape[1]):
        try:
            S[k], _ = nnls(X, Y[:, k])
        except RuntimeError as err:  # iteration limit of the active-set method
            raise ModelError(
                f"non-negative least squares did not converge for movement {labels[k]}: {err}"
            ) from err
    return S


# --------------------------------------------------------------------------- base


class _ActivationDecoder(RegressorMixin, BaseEstimator):
    """Shared validation, prediction and scoring; each subclass's ``fit`` computes its
    activation weights (``S_`` or ``W_``) and hands them to ``_finish_fit``."""

    def __sklearn_tags__(self) -> Tags:
        tags = super().__sklearn_tags__()
        tags.input_tags.positive_only = True  # an EMG MAV is non-negative
        tags.target_tags.required = True
        tags.target_tags.multi_output = True
        tags.target_tags.single_output = False  # y is (n_samples, n_movements)
        return tags

    # ----------------------------------------------------------------------- fit
    def _validate_fit_data(self, X: Any, y: Any) -> tuple[np.ndarray, np.ndarray, int]:
        m = _check_n_movements(self.n_movements)
        X, Y = validate_data(
            self, X, y, dtype=np.float64, multi_output=True, y_numeric=True, ensure_min_samples=2
        )
        check_non_negative(X, f"{type(self).__name__}.fit")
        labels = movement_labels(m)
        if Y.ndim != 2 or Y.shape[1] != m:
            raise ModelError(
                f"y must hold the prompted activations, shape (n_samples, {m}) with columns "
                f"{list(labels)}, got shape {Y.shape}; a prompted control signal "
                "(n_samples, n_dof) can be converted with activations_from_control()"
            )
        Y = np.asarray(Y, dtype=np.float64)
        if np.any(Y < 0) or np.any(Y > 1):
            row, col = np.argwhere((Y < 0) | (Y > 1))[0]
            raise ModelError(
                f"y must hold activation levels in [0, 1]; got {float(Y[row, col])!r} for "
                f"movement {labels[col]} at sample {row}"
            )
        never = [labels[k] for k in range(m) if not np.any(Y[:, k] > 0)]
        if never:
            raise ModelError(
                f"movement(s) {never} are never prompted (their column of y is all zero): the "
                "calibration must contain every movement"
            )
        if not np.any(X > 0):
            raise ModelError("X is all zero: the calibration recorded no EMG activity")
        return X, Y, m

    def _fit_nmf(self, X: np.ndarray, Y: np.ndarray, m: int) -> np.ndarray:
        labels = movement_labels(m)
        S = _nnls_rows(X, Y, labels)
        dead = [labels[k] for k in range(m) if not np.any(S[k] > 0)]
        if dead:
            raise ModelError(
                f"supervised NMF found an all-zero synergy for movement(s) {dead}: no "
                "non-negative combination of the channels follows their prompts (check the "
                "electrode placement and the calibration recording)"
            )
        return S

    def _finish_fit(self, X: np.ndarray, Y: np.ndarray, weights: np.ndarray, m: int) -> None:
        self._set_fitted(weights, mixing_matrix(m) @ weights,
                         float(np.sqrt(np.mean((X @ weights.T - Y) ** 2))))

    def _set_fitted(self, weights: np.ndarray, control: np.ndarray,
                    activation_rmse: float) -> None:
        self.mixing_ = mixing_matrix(weights.shape[0])
        self.control_weights_ = control
        self.activation_rmse_ = activation_rmse
        self._control_columns = [tuple(col) for col in control.T.tolist()]
        # the Myo case (8 channels, 2 DoF) of predict_one, written out
        self._control_rows_8x2 = (tuple(tuple(row) for row in control.tolist())
                                  if control.shape == (2, 8) else None)
        self._weights = weights

    # ----------------------------------------------------------------------- stored form
    #: The fitted arrays :meth:`to_state` gives, and the one that maps X to the activations.
    _STATE_ARRAYS: tuple[str, ...] = ("S_",)
    _ACTIVATION_WEIGHTS = "S_"

    def to_state(self) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        """The fitted decoder as data, for :mod:`handlab.models.persist`.

        Returns
        -------
        params : dict
            The constructor parameters, ``n_features_in_`` and ``activation_rmse_``.
        arrays : dict of str to ndarray
            ``S_`` (and ``B_``, ``W_`` for NMF+LR) and ``control_weights_``; ``mixing_``
            follows from ``n_movements``.
        """
        check_is_fitted(self)
        params = {**self.get_params(), "n_features_in_": self.n_features_in_,
                  "activation_rmse_": self.activation_rmse_}
        arrays = {k: getattr(self, k) for k in (*self._STATE_ARRAYS, "control_weights_")}
        return params, arrays

    @classmethod
    def from_state(cls, params: dict[str, Any], arrays: dict[str, np.ndarray]) -> Any:
        """The fitted decoder of :meth:`to_state`'s ``(params, arrays)``; it predicts exactly
        as the one that was stored."""
        dec = cls(**{k: params[k] for k in cls().get_params()})
        _check_n_movements(dec.n_movements)
        for key in cls._STATE_ARRAYS:
            setattr(dec, key, arrays[key])
        dec.n_features_in_ = int(params["n_features_in_"])
        dec._set_fitted(arrays[cls._ACTIVATION_WEIGHTS], arrays["control_weights_"],
                        float(params["activation_rmse_"]))
        return dec

    # ----------------------------------------------------------------------- predict
    def activations(self, X: Any) -> np.ndarray:
        """Estimated activation level of every movement, ``a_hat = W u`` (eq. 6 or 8).

        Parameters
        ----------
        X : array_like, shape (n_samples, n_channels)
            MAV, same unit as in fit.

        Returns
        -------
        ndarray, shape (n_samples, n_movements)
            Columns in the order of :func:`movement_labels`; about [0, 1] on data like the
            calibration, unclipped.
        """
        check_is_fitted(self)
        X = validate_data(self, X, dtype=np.float64, reset=False)
        return X @ self._weights.T

    def predict(self, X: Any) -> np.ndarray:
        """2-D control signal ``y = M a_hat`` (eq. 7 or 10).

        Parameters
        ----------
        X : array_like, shape (n_samples, n_channels)

        Returns
        -------
        ndarray, shape (n_samples, n_movements // 2)
            Column j is DoF j+1, positive in its ``+`` direction; about [-1, 1], unclipped.
        """
        check_is_fitted(self)
        X = validate_data(self, X, dtype=np.float64, reset=False)
        return X @ self.control_weights_.T

    def predict_one(self, u: Any) -> tuple[float, ...]:
        """Control signal for one MAV sample: plain-float dot products for the per-tick path.

        Parameters
        ----------
        u : ndarray or list of float, shape (n_channels,)
            Current (compensated) MAV, e.g. ``PostureCompensator.transform_one(...)``.

        Returns
        -------
        tuple of float
            ``(y_1, y_2)`` for 4 movements; equal to ``predict(u[None])[0]`` to rounding.
            Values are not checked for NaN (NaN in gives NaN out).
        """
        d = self.__dict__
        columns = d.get("_control_columns")
        if columns is None:
            raise NotFittedError(
                f"This {type(self).__name__} instance is not fitted yet. Call 'fit' with "
                "calibration data before using predict_one."
            )
        if type(u) is list:
            values = u
        else:
            values = u.tolist() if type(u) is np.ndarray and u.ndim == 1 else u
            if type(values) is not list:
                arr = np.asarray(u, dtype=np.float64)
                values = arr.tolist() if arr.ndim == 1 else None
        if values is None or len(values) != len(columns):
            raise ModelError(
                f"u must have shape ({len(columns)},) (one MAV per channel), got {np.shape(u)}"
            )
        rows = d.get("_control_rows_8x2")
        if rows is not None:  # 8 channels, 2 DoF: the loop below written out, same sums
            (a0, a1, a2, a3, a4, a5, a6, a7), (b0, b1, b2, b3, b4, b5, b6, b7) = rows
            v0, v1, v2, v3, v4, v5, v6, v7 = values
            return (
                (((((((0.0 + a0 * v0) + a1 * v1) + a2 * v2) + a3 * v3) + a4 * v4) + a5 * v5)
                 + a6 * v6) + a7 * v7,
                (((((((0.0 + b0 * v0) + b1 * v1) + b2 * v2) + b3 * v3) + b4 * v4) + b5 * v5)
                 + b6 * v6) + b7 * v7,
            )
        if len(columns[0]) == 2:  # the paper's 2 DoF: one loop, two accumulators
            y1 = y2 = 0.0
            for (w1, w2), v in zip(columns, values):
                y1 += w1 * v
                y2 += w2 * v
            return (y1, y2)
        out = [0.0] * len(columns[0])
        for col, v in zip(columns, values):
            for j, w in enumerate(col):
                out[j] += w * v
        return tuple(out)

    def score(self, X: Any, y: Any, sample_weight: Any = None) -> float:
        """R^2 of the predicted control signal against the prompted one, ``M a``.

        Parameters
        ----------
        X : array_like, shape (n_samples, n_channels)
        y : array_like, shape (n_samples, n_movements)
            Prompted activations, as in fit.
        sample_weight : array_like of shape (n_samples,), optional

        Returns
        -------
        float
            :func:`sklearn.metrics.r2_score`, uniform average over the DoF.
        """
        check_is_fitted(self)
        Y = np.asarray(y, dtype=np.float64)
        m = self.mixing_.shape[1]
        if Y.ndim != 2 or Y.shape[1] != m:
            raise ModelError(
                f"y must hold the prompted activations, shape (n_samples, {m}), got shape "
                f"{Y.shape}"
            )
        return float(r2_score(Y @ self.mixing_.T, self.predict(X), sample_weight=sample_weight))


# --------------------------------------------------------------------------- decoders


class SupervisedNMFDecoder(_ActivationDecoder):
    """Supervised NMF decoder: ``a_hat = S u``, ``y = M S u`` (paper 004, eqs. 5-7).

    Parameters
    ----------
    n_movements : int, default=4
        m, even: two directions per DoF, in the order ``[DoF1+, DoF2+, DoF1-, DoF2-]``
        (see :func:`movement_labels`).

    Attributes
    ----------
    S_ : ndarray, shape (n_movements, n_channels)
        Non-negative; row k maps the MAV to the activation of movement k. Unit: 1 / unit of X.
    mixing_ : ndarray, shape (n_movements // 2, n_movements)
        M (:func:`mixing_matrix`).
    control_weights_ : ndarray, shape (n_movements // 2, n_channels)
        ``M S``: ``predict(X) = X @ control_weights_.T``.
    activation_rmse_ : float
        Root-mean-square error of the activation estimates over the calibration data.
    n_features_in_ : int

    Notes
    -----
    S is the exact solution of ``min ||A - S U||_F, S >= 0`` by non-negative least squares
    per movement (see the module docstring for why not multiplicative updates). Being
    non-negative, S cannot subtract an antagonist's co-activation: with co-contraction a
    full-intensity movement gives ``|y| < 1``, which NMF+LR (:class:`NMFLRDecoder`) corrects.

    Examples
    --------
    >>> import numpy as np
    >>> w = np.kron(np.eye(4), [[1.0], [0.5]])            # 8 channels, 2 per movement
    >>> a = np.vstack([np.eye(4), np.zeros((1, 4))])      # each movement at full intensity
    >>> dec = SupervisedNMFDecoder().fit(a @ w.T, a)
    >>> np.round(dec.predict(a @ w.T), 6).tolist()
    [[1.0, 0.0], [0.0, 1.0], [-1.0, 0.0], [0.0, -1.0], [0.0, 0.0]]
    """

    def __init__(self, n_movements: int = 4) -> None:
        self.n_movements = n_movements

    def fit(self, X: Any, y: Any) -> SupervisedNMFDecoder:
        """Fit S by non-negative least squares on the calibration data.

        Parameters
        ----------
        X : array_like, shape (n_samples, n_channels)
            Calibration MAV (U^T), >= 0.
        y : array_like, shape (n_samples, n_movements)
            Prompted activations (A^T) in [0, 1], columns as in :func:`movement_labels`.

        Returns
        -------
        self

        Raises
        ------
        ModelError
            Bad n_movements, y of the wrong shape or outside [0, 1], a movement never
            prompted, X all zero, or an all-zero row of S.
        """
        X, Y, m = self._validate_fit_data(X, y)
        S = self._fit_nmf(X, Y, m)
        self.S_ = S
        self._finish_fit(X, Y, S, m)
        return self


class NMFLRDecoder(_ActivationDecoder):
    """NMF + linear regression: ``a_hat' = B^T S u``, ``y = M B^T S u`` (paper 004, eqs. 8-10).

    Parameters
    ----------
    n_movements : int, default=4
        m, even, order ``[DoF1+, DoF2+, DoF1-, DoF2-]`` (see :func:`movement_labels`).
    alpha : float, default=0.0
        Ridge penalty added to the diagonal of ``S U U^T S^T`` in eq. (9), >= 0, in the unit
        of that matrix (activation^2 x samples: the activation estimates are about [0, 1], so
        ``alpha`` compares with the number of active calibration samples). 0 reproduces the
        paper and refuses a singular matrix; a small ``alpha`` (e.g. 1e-3) makes the fit
        well defined when two movements cannot be told apart.

    Attributes
    ----------
    S_ : ndarray, shape (n_movements, n_channels)
        Non-negative NMF stage, as in :class:`SupervisedNMFDecoder`.
    B_ : ndarray, shape (n_movements, n_movements)
        Regression weights of eq. (9), any sign, dimensionless.
    W_ : ndarray, shape (n_movements, n_channels)
        ``B_.T @ S_``: ``activations(X) = X @ W_.T``.
    mixing_ : ndarray, shape (n_movements // 2, n_movements)
    control_weights_ : ndarray, shape (n_movements // 2, n_channels)
        ``M B^T S``.
    activation_rmse_ : float
        Root-mean-square error of the activation estimates over the calibration data.
    n_features_in_ : int
    """

    _STATE_ARRAYS = ("S_", "B_", "W_")
    _ACTIVATION_WEIGHTS = "W_"

    def __init__(self, n_movements: int = 4, alpha: float = 0.0) -> None:
        self.n_movements = n_movements
        self.alpha = alpha

    def fit(self, X: Any, y: Any) -> NMFLRDecoder:
        """Fit S (supervised NMF), then B by least squares (eq. 9), then W = B^T S.

        Parameters
        ----------
        X : array_like, shape (n_samples, n_channels)
            Calibration MAV (U^T), >= 0.
        y : array_like, shape (n_samples, n_movements)
            Prompted activations (A^T) in [0, 1].

        Returns
        -------
        self

        Raises
        ------
        ModelError
            As :meth:`SupervisedNMFDecoder.fit`, a negative or non-finite ``alpha``, or (with
            ``alpha=0``) a singular ``S U U^T S^T``.
        """
        alpha = self.alpha
        check_nonnegative("alpha", alpha, expected="a finite number >= 0")
        X, Y, m = self._validate_fit_data(X, y)
        S = self._fit_nmf(X, Y, m)
        Z = X @ S.T  # (T, m): (S U)^T, the NMF activation estimates
        sv = np.linalg.svd(Z, compute_uv=False)  # min(T, m) values, largest first
        if alpha == 0 and (len(sv) < m or sv[-1] <= _SINGULAR_RTOL * sv[0]):
            cond = sv[0] / sv[-1] if len(sv) == m and sv[-1] > 0 else np.inf
            raise ModelError(
                f"S U U^T S^T is singular (condition number of S U = {cond:.3g}): the NMF "
                "activation estimates of some movements are proportional (or there are "
                f"fewer than {m} calibration samples), so eq. (9) has no unique "
                "solution; pass alpha > 0 (ridge, e.g. alpha=1e-3) or record a calibration in "
                "which every movement is prompted on its own"
            )
        if alpha > 0:
            Z_fit = np.vstack([Z, np.sqrt(alpha) * np.eye(m)])
            Y_fit = np.vstack([Y, np.zeros((m, m))])
        else:
            Z_fit, Y_fit = Z, Y
        B, *_ = np.linalg.lstsq(Z_fit, Y_fit, rcond=None)  # (m, m): Z B ~= Y
        W = B.T @ S
        self.S_ = S
        self.B_ = B
        self.W_ = W
        self._finish_fit(X, Y, W, m)
        return self


def _benchmark(n_calls: int = 20000, repeats: int = 7) -> float:
    """Cost in microseconds of :meth:`NMFLRDecoder.predict_one`, 8 channels, ndarray in."""
    import timeit

    rng = np.random.default_rng(0)
    w = np.kron(np.eye(4), [[1.0], [0.6]]) + 0.05
    a = rng.random((400, 4)) * (rng.random((400, 4)) < 0.3)
    dec = NMFLRDecoder().fit(a @ w.T + 0.01 * rng.random((400, 8)), a)
    u = np.linspace(0.0, 0.3, 8)
    runs = timeit.repeat(lambda: dec.predict_one(u), number=n_calls, repeat=repeats)
    return min(runs) / n_calls * 1e6


if __name__ == "__main__":
    print(f"NMFLRDecoder.predict_one, 8 channels: {_benchmark():.2f} us/call")
