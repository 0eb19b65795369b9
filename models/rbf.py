"""Gaussian RBF network regressor and the paper's BP network (paper 000).

The force estimator of the soft-glove study maps the 8-channel EMG RMS ``E`` to the total
fingertip force ``F_EMG`` (newtons) with one hidden layer of ``N = 60`` Gaussian nodes
(paper eqs. 3-4)::

    a_i   = exp(-||E - P_i||^2 / delta_i^2)          i = 1..N
    F_EMG = sum_i w_i a_i + b

and trains *all* of ``P``, ``delta``, ``w`` and ``b`` by back-propagation.
:class:`RBFNetworkRegressor` does exactly that:

- **Standardisation.** Inputs are standardised inside the estimator (``mean_``, ``scale_``), so
  ``P`` and ``delta`` live in standard units and one learning rate suits any EMG unit. The
  target is standardised too during training (``y_mean_``, ``y_scale_``); ``weights_`` and
  ``intercept_`` are stored back in the unit of ``y``, so the network above holds literally:
  ``F = weights_ @ a + intercept_`` with ``a`` computed from the standardised input.
- **Initialisation.** Centres ``P`` by k-means (:class:`sklearn.cluster.KMeans`, k-means++
  seeding, one run, its seed drawn from ``random_state`` and logged at INFO level) on the
  standardised inputs (if the data hold no more distinct samples than ``n_centers``, the
  distinct samples themselves are the centres); each width
  ``delta_i`` is the mean distance from ``P_i`` to its 2 nearest other centres (Moody and
  Darken's p-nearest-neighbour rule, p = 2); output weights and bias by linear least squares
  on the initial hidden layer (a small ridge, 1e-6 times the mean diagonal, keeps it defined
  when two nodes coincide), so gradient descent starts from the best network with those
  centres.
- **Optimiser.** Adam (Kingma and Ba 2015; beta1 = 0.9, beta2 = 0.999, eps = 1e-8) on the
  mean squared error of the standardised target, full batch by default (``batch_size=None``:
  900 calibration pairs are cheap) or shuffled mini-batches. The widths are optimised as
  ``log(delta)``, so they stay positive; the gradient is the chain rule applied to the
  analytic gradient in ``delta`` (:func:`_loss_and_grad`, checked against finite differences
  in the tests). The gradients are plain vectorised numpy.
- **Stopping.** Like :class:`sklearn.neural_network.MLPRegressor`: training stops when the
  loss (training loss, or validation loss with ``early_stopping=True``) has not improved by
  at least ``tol`` for ``n_iter_no_change`` consecutive epochs, or after ``max_iter`` epochs
  (with a :class:`~sklearn.exceptions.ConvergenceWarning`). With early stopping the
  parameters of the best validation epoch are kept.

:func:`make_bp_network` builds the paper's comparison network (two hidden layers of 50 and
10 nodes, one linear output) from scikit-learn parts.
"""

from __future__ import annotations

import logging
import math
import numbers
import warnings
from typing import Any

import numpy as np
from sklearn.base import BaseEstimator, RegressorMixin
from sklearn.cluster import KMeans
from sklearn.exceptions import ConvergenceWarning, NotFittedError
from sklearn.neural_network import MLPRegressor
from sklearn.pipeline import Pipeline
from sklearn.preprocessing import StandardScaler
from sklearn.utils import check_random_state
from sklearn.utils.validation import check_is_fitted, validate_data
from threadpoolctl import threadpool_limits

from .checks import check_int, check_range, did_you_mean
from .errors import ModelError

__all__ = ["RBFNetworkRegressor", "make_bp_network"]

logger = logging.getLogger(__name__)

#: Each initial width is the mean distance from a centre to this many nearest other centres.
_WIDTH_NEIGHBOURS = 2
#: Adam's constants (Kingma and Ba 2015, the values recommended there).
_BETA1, _BETA2, _ADAM_EPS = 0.9, 0.999, 1e-8
#: Widths are kept >= this, in standardised input units (a node narrower than this is a
#: spike on a single training sample).
_MIN_WIDTH = 1e-3


# --------------------------------------------------------------------------- network maths


def _sq_dist(X: np.ndarray, centres: np.ndarray, x_sq: np.ndarray | None = None) -> np.ndarray:
    """||x_j - P_i||^2 for every sample j and centre i, shape (n, k), >= 0.

    ``x_sq`` (shape (n,)) may pass the precomputed ``||x_j||^2``. Expanded form
    ``||x||^2 - 2 x.P + ||P||^2``: one matrix product, computed in place.
    """
    d = X @ centres.T
    d *= -2.0
    d += ((X * X).sum(axis=1) if x_sq is None else x_sq)[:, None]
    d += (centres * centres).sum(axis=1)
    np.maximum(d, 0.0, out=d)  # rounding can make the expanded form slightly negative
    return d


def _hidden(X: np.ndarray, centres: np.ndarray, widths: np.ndarray) -> np.ndarray:
    """Hidden-layer outputs a_i = exp(-||x - P_i||^2 / delta_i^2), shape (n, k)."""
    return np.exp(-_sq_dist(X, centres) / (widths * widths))


def _loss_and_grad(
    X: np.ndarray,
    y: np.ndarray,
    centres: np.ndarray,
    widths: np.ndarray,
    weights: np.ndarray,
    bias: float,
    x_sq: np.ndarray | None = None,
) -> tuple[float, np.ndarray, np.ndarray, np.ndarray, float]:
    """Mean squared error of the network and its analytic gradient.

    With ``D_ji = ||x_j - P_i||^2``, ``a_ji = exp(-D_ji / delta_i^2)``, ``r_j = a_j . w + b - y_j``
    and ``L = mean_j r_j^2``, and ``G_ji = dL/dz_ji = (2/n) r_j w_i a_ji`` for the exponent
    ``z_ji = -D_ji / delta_i^2``:

    - ``dL/dw_i = (2/n) sum_j r_j a_ji``, ``dL/db = (2/n) sum_j r_j``
    - ``dL/dP_i = (2 / delta_i^2) sum_j G_ji (x_j - P_i)``
    - ``dL/ddelta_i = (2 / delta_i^3) sum_j G_ji D_ji``

    Parameters
    ----------
    X : ndarray, shape (n, d)
    y : ndarray, shape (n,)
    centres : ndarray, shape (k, d)
    widths : ndarray, shape (k,), > 0
    weights : ndarray, shape (k,)
    bias : float
    x_sq : ndarray, shape (n,), optional
        ``(X * X).sum(axis=1)``, if already known.

    Returns
    -------
    loss : float
    grad_centres : ndarray, shape (k, d)
    grad_widths : ndarray, shape (k,)
    grad_weights : ndarray, shape (k,)
    grad_bias : float
    """
    n = X.shape[0]
    inv_w2 = 1.0 / (widths * widths)
    dist = _sq_dist(X, centres, x_sq)
    act = dist * -inv_w2
    np.exp(act, out=act)
    resid = act @ weights
    resid += bias - y
    loss = float(resid @ resid) / n
    two_r = resid
    two_r *= 2.0 / n
    grad_weights = two_r @ act
    grad_bias = float(two_r.sum())
    g = act  # becomes dL/dz = (2/n) r_j w_i a_ji, (n, k), in place
    g *= weights
    g *= two_r[:, None]
    grad_centres = g.T @ X
    grad_centres -= g.sum(axis=0)[:, None] * centres
    grad_centres *= (2.0 * inv_w2)[:, None]
    dist *= g
    grad_widths = dist.sum(axis=0)
    grad_widths *= 2.0 * inv_w2 / widths
    return loss, grad_centres, grad_widths, grad_weights, grad_bias


def _initial_widths(centres: np.ndarray) -> np.ndarray:
    """Mean distance from each centre to its nearest other centres (>= _MIN_WIDTH)."""
    k = centres.shape[0]
    if k == 1:
        return np.ones(1)  # one node: unit width in standardised units
    dist = np.sqrt(_sq_dist(centres, centres))
    np.fill_diagonal(dist, np.inf)
    p = min(_WIDTH_NEIGHBOURS, k - 1)
    nearest = np.sort(dist, axis=1)[:, :p]
    widths = nearest.mean(axis=1)
    return np.maximum(widths, _MIN_WIDTH)


def _output_layer(act: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, float]:
    """Least-squares output weights and bias for fixed hidden outputs (tiny ridge)."""
    k = act.shape[1]
    a_mean = act.mean(axis=0)
    a_c = act - a_mean
    gram = a_c.T @ a_c
    ridge = 1e-6 * max(float(np.trace(gram)) / k, 1e-12)
    gram[np.diag_indices_from(gram)] += ridge
    weights = np.linalg.solve(gram, a_c.T @ (y - y.mean()))
    return weights, float(y.mean() - a_mean @ weights)


def _adam_train(
    X: np.ndarray,
    y: np.ndarray,
    X_val: np.ndarray | None,
    y_val: np.ndarray | None,
    centres: np.ndarray,
    widths: np.ndarray,
    weights: np.ndarray,
    bias: float,
    params: dict[str, Any],
    rng: np.random.RandomState,
) -> tuple[Any, ...]:
    """Adam on (P, log delta, w, b); return the trained parameters, curves and status.

    All parameters live in one flat vector (with reshaped views per parameter), so one Adam
    step is a handful of vector operations whatever the network size. The update is
    scikit-learn's (``sklearn.neural_network._stochastic_optimizers.AdamOptimizer``):
    ``theta -= lr sqrt(1 - beta2^t) / (1 - beta1^t) m / (sqrt(v) + eps)``.
    """
    lr, tol, patience = params["learning_rate"], params["tol"], params["n_iter_no_change"]
    n = X.shape[0]
    batch = params["batch_size"]
    if batch is not None and batch >= n:
        batch = None
    k, d = centres.shape
    size = k * d + 2 * k + 1
    theta = np.empty(size)
    grad = np.empty(size)

    def views(v: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        return (v[: k * d].reshape(k, d), v[k * d : k * d + k], v[k * d + k : k * d + 2 * k],
                v[k * d + 2 * k :])

    P, log_delta, w, b = views(theta)
    gP, g_log_delta, gw, gb = views(grad)
    P[...] = centres
    log_delta[...] = np.log(widths)
    w[...] = weights
    b[0] = bias
    m1 = np.zeros(size)
    m2 = np.zeros(size)
    log_min_width = math.log(_MIN_WIDTH)
    x_sq = (X * X).sum(axis=1)
    step = 0

    def adam_step(Xb: np.ndarray, yb: np.ndarray, xb_sq: np.ndarray) -> float:
        nonlocal step
        delta = np.exp(log_delta)
        loss, gP[...], gd, gw[...], gb[0] = _loss_and_grad(Xb, yb, P, delta, w, float(b[0]),
                                                           xb_sq)
        np.multiply(gd, delta, out=g_log_delta)  # d/dlog(delta) = delta d/ddelta
        step += 1
        np.add(m1, (1.0 - _BETA1) * (grad - m1), out=m1)  # m = b1 m + (1 - b1) g
        np.add(m2, (1.0 - _BETA2) * (grad * grad - m2), out=m2)  # v = b2 v + (1 - b2) g^2
        lr_t = lr * math.sqrt(1.0 - _BETA2**step) / (1.0 - _BETA1**step)
        np.subtract(theta, lr_t * m1 / (np.sqrt(m2) + _ADAM_EPS), out=theta)
        np.maximum(log_delta, log_min_width, out=log_delta)
        return loss

    def val_loss() -> float:
        r = _hidden(X_val, P, np.exp(log_delta)) @ w + b[0] - y_val
        return float(r @ r) / r.shape[0]

    loss_curve: list[float] = []
    val_curve: list[float] | None = [] if X_val is not None else None
    best = math.inf
    best_theta = theta.copy()
    stall = 0
    converged = False
    n_iter = 0
    for epoch in range(params["max_iter"]):
        n_iter = epoch + 1
        if batch is None:
            epoch_loss = adam_step(X, y, x_sq)
        else:
            order = rng.permutation(n)
            epoch_loss = 0.0
            for start in range(0, n, batch):
                idx = order[start : start + batch]
                epoch_loss += adam_step(X[idx], y[idx], x_sq[idx]) * idx.shape[0] / n
        loss_curve.append(epoch_loss)
        if not math.isfinite(epoch_loss):
            raise ModelError(
                f"training diverged at epoch {n_iter} (loss {epoch_loss!r}); lower "
                f"learning_rate (now {lr!r})"
            )
        monitored = epoch_loss
        if val_curve is not None:
            monitored = val_loss()
            val_curve.append(monitored)
        stall = 0 if monitored < best - tol else stall + 1
        if monitored < best:
            best = monitored
            if val_curve is not None:
                best_theta[...] = theta
        if stall >= patience:
            converged = True
            break
    if val_curve is not None:
        theta[...] = best_theta
    return (P.copy(), np.exp(log_delta), w.copy(), float(b[0]), loss_curve, val_curve,
            float(best), n_iter, converged)


# --------------------------------------------------------------------------- estimator


class RBFNetworkRegressor(RegressorMixin, BaseEstimator):
    """Gaussian radial-basis-function network trained by gradient descent (paper 000, eqs. 3-4).

    ``F = sum_i w_i exp(-||E - P_i||^2 / delta_i^2) + b`` with ``E`` the standardised input;
    every parameter is trained (see the module docstring for initialisation and optimiser).

    Parameters
    ----------
    n_centers : int, default=60
        N, the number of Gaussian nodes (paper: 60). When the training data hold fewer
        distinct samples, the fit uses one node per distinct sample (``n_centers_``) and
        warns.
    max_iter : int, default=2000
        Maximum number of epochs (one epoch = one pass over the training samples: one Adam
        step with the full batch, ``ceil(n / batch_size)`` steps with mini-batches).
    learning_rate : float, default=0.01
        Adam step size, > 0 (parameters in standardised units).
    tol : float, default=1e-5
        Minimum improvement of the loss (MSE of the standardised target, dimensionless)
        that counts as progress, >= 0.
    n_iter_no_change : int, default=20
        Epochs without progress after which training stops, >= 1.
    batch_size : int or None, default=None
        None: full-batch gradient descent. An int: mini-batches of that many samples,
        reshuffled every epoch (``min(batch_size, n)`` is used).
    early_stopping : bool, default=False
        Hold out ``validation_fraction`` of the training data, stop on the validation loss
        and keep the parameters of the best validation epoch.
    validation_fraction : float, default=0.1
        In (0, 1); only used with ``early_stopping=True``. The split is random (seeded by
        ``random_state``); at least one sample is held out and at least two are trained on.
    random_state : int, RandomState instance or None, default=None
        Seeds k-means, the validation split and the mini-batch order. Full-batch training
        is otherwise deterministic, so a fixed seed gives a bit-for-bit reproducible fit.

    Attributes
    ----------
    n_features_in_ : int
        Number of inputs (8 EMG channels in the paper).
    n_centers_ : int
        Number of nodes actually used.
    mean_, scale_ : ndarray, shape (n_features,)
        Input standardisation: ``E = (X - mean_) / scale_`` (a constant feature gets scale 1).
    y_mean_, y_scale_ : float
        Target standardisation used during training (unit of y).
    centers_ : ndarray, shape (n_centers_, n_features)
        P, in standardised input units.
    widths_ : ndarray, shape (n_centers_,)
        delta, > 0, standardised input units.
    weights_ : ndarray, shape (n_centers_,)
        w, unit of y.
    intercept_ : float
        b, unit of y.
    loss_curve_ : list of float
        Training loss per epoch (see Notes): MSE of the standardised target, i.e. the MSE in
        y units divided by ``y_scale_ ** 2`` (dimensionless; 1 = as bad as predicting the
        mean).
    validation_loss_curve_ : list of float or None
        Same quantity on the validation split, after each epoch's update
        (``early_stopping=True``), else None.
    best_loss_ : float
        Smallest value of the monitored loss (validation loss with early stopping).
    n_iter_ : int
        Epochs run.

    Notes
    -----
    As in :class:`~sklearn.neural_network.MLPRegressor`, ``loss_curve_[t]`` is the training
    loss computed during epoch t+1, before its update(s): with the full batch, the loss of the
    parameters after epoch t (``loss_curve_[0]`` is that of the initialisation); with
    mini-batches, the sample-weighted mean of the batch losses. It costs no extra pass over
    the data.

    Examples
    --------
    >>> rng = np.random.default_rng(0)
    >>> X = rng.uniform(-2, 2, size=(300, 2))
    >>> y = np.sin(X[:, 0]) + 0.5 * X[:, 1] ** 2
    >>> net = RBFNetworkRegressor(n_centers=20, random_state=0).fit(X, y)
    >>> bool(np.sqrt(np.mean((net.predict(X) - y) ** 2)) < 0.05)
    True
    >>> bool(abs(net.predict_one(X[0]) - net.predict(X[:1])[0]) < 1e-12)
    True
    """

    def __init__(
        self,
        n_centers: int = 60,
        max_iter: int = 2000,
        learning_rate: float = 0.01,
        tol: float = 1e-5,
        n_iter_no_change: int = 20,
        batch_size: int | None = None,
        early_stopping: bool = False,
        validation_fraction: float = 0.1,
        random_state: Any = None,
    ) -> None:
        self.n_centers = n_centers
        self.max_iter = max_iter
        self.learning_rate = learning_rate
        self.tol = tol
        self.n_iter_no_change = n_iter_no_change
        self.batch_size = batch_size
        self.early_stopping = early_stopping
        self.validation_fraction = validation_fraction
        self.random_state = random_state

    # ----------------------------------------------------------------------- validation
    def _validated_params(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "n_centers": check_int("n_centers", self.n_centers, minimum=1),
            "max_iter": check_int("max_iter", self.max_iter, minimum=1),
            "n_iter_no_change": check_int("n_iter_no_change", self.n_iter_no_change, minimum=1),
            "learning_rate": check_range("learning_rate", self.learning_rate, 0.0, math.inf,
                                         low_open=True, high_open=True),
            "tol": check_range("tol", self.tol, 0.0, math.inf, high_open=True),
            "validation_fraction": check_range("validation_fraction", self.validation_fraction,
                                               0.0, 1.0, low_open=True, high_open=True),
        }
        batch = self.batch_size
        if batch is not None and (
            isinstance(batch, bool) or not isinstance(batch, numbers.Integral) or batch < 1
        ):
            raise ModelError(
                f"batch_size must be None (full batch) or an integer >= 1, got {batch!r}"
            )
        out["batch_size"] = None if batch is None else int(batch)
        if not isinstance(self.early_stopping, (bool, np.bool_)):
            raise ModelError(f"early_stopping must be True or False, got {self.early_stopping!r}")
        out["early_stopping"] = bool(self.early_stopping)
        return out

    # ----------------------------------------------------------------------- fit
    def fit(self, X: Any, y: Any) -> RBFNetworkRegressor:
        """Initialise the network by k-means and train it by Adam on the squared error.

        Parameters
        ----------
        X : array_like, shape (n_samples, n_features)
            Inputs, e.g. the 8-channel EMG RMS paired with the FSR force
            (:func:`handlab.models.pairing.pair_emg_fsr`). At least 2 samples (3 with early stopping).
        y : array_like, shape (n_samples,)
            Target, e.g. F_FSR in newtons.

        Returns
        -------
        self
        """
        params = self._validated_params()
        X, y = validate_data(self, X, y, dtype=np.float64, y_numeric=True, ensure_min_samples=2)
        y = np.asarray(y, dtype=np.float64)
        if params["early_stopping"] and X.shape[0] < 3:
            raise ModelError(
                f"early_stopping=True needs at least 3 samples (>= 1 to validate on, >= 2 to "
                f"train on), got n_samples = {X.shape[0]}"
            )
        rng = check_random_state(self.random_state)

        mean = X.mean(axis=0)
        scale = X.std(axis=0)
        scale[~(scale > 1e-12 * np.maximum(np.abs(mean), 1.0))] = 1.0  # constant features
        y_mean = float(y.mean())
        y_scale = float(y.std())
        if not y_scale > 1e-12 * max(abs(y_mean), 1.0):
            y_scale = 1.0
        Xs = (X - mean) / scale
        ys = (y - y_mean) / y_scale

        if params["early_stopping"]:
            n = Xs.shape[0]
            n_val = min(max(1, round(params["validation_fraction"] * n)), n - 2)
            order = rng.permutation(n)
            val_idx, train_idx = np.sort(order[:n_val]), np.sort(order[n_val:])
            X_tr, y_tr, X_val, y_val = Xs[train_idx], ys[train_idx], Xs[val_idx], ys[val_idx]
        else:
            X_tr, y_tr, X_val, y_val = Xs, ys, None, None

        centres = self._init_centres(X_tr, params["n_centers"], rng)
        widths = _initial_widths(centres)
        weights, bias = _output_layer(_hidden(X_tr, centres, widths), y_tr)

        result = _adam_train(X_tr, y_tr, X_val, y_val, centres, widths, weights, bias, params, rng)
        centres, widths, weights, bias, loss_curve, val_curve, best, n_iter, converged = result
        if not converged:
            warnings.warn(
                f"RBFNetworkRegressor: maximum iterations ({params['max_iter']}) reached and "
                "the optimisation has not converged yet; raise max_iter or learning_rate",
                ConvergenceWarning,
                stacklevel=2,
            )

        self.mean_ = mean
        self.scale_ = scale
        self.y_mean_ = y_mean
        self.y_scale_ = y_scale
        self.n_centers_ = int(centres.shape[0])
        self.centers_ = centres
        self.widths_ = widths
        self.weights_ = weights * y_scale
        self.intercept_ = float(bias * y_scale + y_mean)
        self.loss_curve_ = loss_curve
        self.validation_loss_curve_ = val_curve
        self.best_loss_ = best
        self.n_iter_ = n_iter
        self._prepare_predict_one()
        return self

    def _init_centres(
        self, X: np.ndarray, n_centers: int, rng: np.random.RandomState
    ) -> np.ndarray:
        n_distinct = np.unique(X, axis=0).shape[0]
        k = min(n_centers, n_distinct)
        if k < n_centers:
            msg = (
                f"RBFNetworkRegressor: n_centers={n_centers} but the training data hold only "
                f"{n_distinct} distinct samples; using {k} nodes (see n_centers_)"
            )
            warnings.warn(msg, UserWarning, stacklevel=3)
        if k == n_distinct:
            return np.unique(X, axis=0)  # one node per distinct sample: k-means is trivial
        seed = rng.randint(np.iinfo(np.int32).max)
        logger.info("RBFNetworkRegressor: k-means with %d centres, seed %d (from random_state=%r)",
                    k, seed, self.random_state)
        # One OpenMP thread: for ~1000 samples scikit-learn's threaded Lloyd iterations cost
        # ten times more than they save (thread start-up and busy waiting on a shared CPU).
        with threadpool_limits(limits=1, user_api="openmp"):
            km = KMeans(n_clusters=k, init="k-means++", n_init=1, random_state=seed).fit(X)
        return np.ascontiguousarray(km.cluster_centers_, dtype=np.float64)

    # ----------------------------------------------------------------------- stored form
    _STATE_SCALARS = ("n_features_in_", "n_centers_", "y_mean_", "y_scale_", "intercept_",
                      "best_loss_", "n_iter_")
    _STATE_ARRAYS = ("mean_", "scale_", "centers_", "widths_", "weights_")

    def to_state(self) -> tuple[dict[str, Any], dict[str, np.ndarray | None]]:
        """The fitted network as data, for :mod:`handlab.models.persist`.

        Returns
        -------
        params : dict
            The constructor parameters and the fitted scalars (names ending in ``_``).
        arrays : dict of str to ndarray or None
            ``mean_``, ``scale_``, ``centers_``, ``widths_``, ``weights_``, ``loss_curve_``
            and ``validation_loss_curve_`` (None without early stopping).
        """
        check_is_fitted(self)
        params = {**self.get_params(), **{k: getattr(self, k) for k in self._STATE_SCALARS}}
        arrays: dict[str, np.ndarray | None] = {k: getattr(self, k) for k in self._STATE_ARRAYS}
        arrays["loss_curve_"] = np.asarray(self.loss_curve_, dtype=np.float64)
        val = self.validation_loss_curve_
        arrays["validation_loss_curve_"] = None if val is None else np.asarray(val, np.float64)
        return params, arrays

    @classmethod
    def from_state(cls, params: dict[str, Any],
                   arrays: dict[str, np.ndarray]) -> RBFNetworkRegressor:
        """The fitted network of :meth:`to_state`'s ``(params, arrays)``; it predicts exactly
        as the one that was stored."""
        net = cls(**{k: params[k] for k in cls().get_params()})
        net._validated_params()
        if not np.all(arrays["widths_"] > 0):
            raise ModelError("widths_ must be > 0 (Gaussian widths)")
        net.n_features_in_ = int(params["n_features_in_"])
        net.n_centers_ = int(params["n_centers_"])
        net.n_iter_ = int(params["n_iter_"])
        for key in ("y_mean_", "y_scale_", "intercept_", "best_loss_"):
            setattr(net, key, float(params[key]))
        for key in cls._STATE_ARRAYS:
            setattr(net, key, arrays[key])
        net.loss_curve_ = arrays["loss_curve_"].tolist()
        val = arrays.get("validation_loss_curve_")
        net.validation_loss_curve_ = None if val is None else val.tolist()
        net._prepare_predict_one()
        return net

    # ----------------------------------------------------------------------- predict
    def _prepare_predict_one(self) -> None:
        """Precompute the per-tick constants (plain arrays, nothing the user must see)."""
        # ||(e - mean) / scale - P_i||^2 = sum_j (C_ij - e_j)^2 / scale_j^2 with the centres
        # in input units C = P * scale + mean: one subtraction, one square, one mat-vec.
        self._centres_in_input_units = self.centers_ * self.scale_ + self.mean_
        self._inv_scale2 = 1.0 / (self.scale_ * self.scale_)
        self._neg_inv_w2 = -1.0 / (self.widths_ * self.widths_)

    def hidden_activations(self, X: Any) -> np.ndarray:
        """Outputs a_i of the Gaussian nodes (eq. 3).

        Parameters
        ----------
        X : array_like, shape (n_samples, n_features)

        Returns
        -------
        ndarray, shape (n_samples, n_centers_)
            In (0, 1].
        """
        check_is_fitted(self)
        X = validate_data(self, X, dtype=np.float64, reset=False)
        return _hidden((X - self.mean_) / self.scale_, self.centers_, self.widths_)

    def predict(self, X: Any) -> np.ndarray:
        """Network output ``F = sum_i w_i a_i + b`` (eq. 4).

        Parameters
        ----------
        X : array_like, shape (n_samples, n_features)

        Returns
        -------
        ndarray, shape (n_samples,)
            Unit of the training target (newtons for F_FSR); unclipped.
        """
        check_is_fitted(self)
        X = validate_data(self, X, dtype=np.float64, reset=False)
        act = _hidden((X - self.mean_) / self.scale_, self.centers_, self.widths_)
        return act @ self.weights_ + self.intercept_

    def predict_one(self, e: Any) -> float:
        """Network output for one input sample, for the per-tick path.

        Parameters
        ----------
        e : ndarray, shape (n_features,)
            Current input, e.g. ``StreamingRMS.latest()`` of the 8 EMG channels.

        Returns
        -------
        float
            Equal to ``predict(e[None])[0]`` to rounding (~1e-13 relative). Values are not
            checked for NaN: NaN in gives NaN out (the assist controller then commands 0 N).
        """
        inv_scale2 = self.__dict__.get("_inv_scale2")
        if inv_scale2 is None:
            raise NotFittedError(
                "This RBFNetworkRegressor instance is not fitted yet. Call 'fit' with "
                "calibration data before using predict_one."
            )
        if type(e) is not np.ndarray or e.shape != inv_scale2.shape:
            e = np.asarray(e, dtype=np.float64)
            if e.shape != inv_scale2.shape:
                raise ModelError(
                    f"e must have shape ({inv_scale2.shape[0]},) (one value per input), got "
                    f"shape {e.shape}"
                )
        diff = self._centres_in_input_units - e  # (k, d), a new array
        diff *= diff
        z = diff @ inv_scale2
        z *= self._neg_inv_w2
        np.exp(z, out=z)
        return float(z @ self.weights_) + self.intercept_


# --------------------------------------------------------------------------- BP network

_BP_DEFAULTS: dict[str, Any] = {
    "hidden_layer_sizes": (50, 10),
    "activation": "relu",
    "solver": "adam",
    "max_iter": 2000,
}


def make_bp_network(random_state: Any = None, **kw: Any) -> Pipeline:
    """The paper's BP comparison network: StandardScaler, then an MLP with layers 50 and 10.

    Paper 000 ("Human-object contact estimation performance"): "The first hidden layer has 50
    nodes and the second one has 10 nodes, then the output layer generate the one-dimensional
    output". The output of :class:`~sklearn.neural_network.MLPRegressor` is linear (identity),
    as a regression output must be. The hidden activation is not stated for this network;
    ReLU (scikit-learn's default, and the paper's choice for its other network) is used.

    Not reproduced: the paper's other description of "two hidden layers and each hidden layer
    contains twenty nodes", ReLU, "the output nodes employ the softmax activation function".
    A softmax over a single output is the constant 1, so that network could not estimate a
    force at all: it is an error in the paper.

    Parameters
    ----------
    random_state : int, RandomState instance or None, default=None
        Seed of the MLP's weight initialisation and batch order.
    **kw
        Any other :class:`~sklearn.neural_network.MLPRegressor` parameter, overriding the
        defaults here (``hidden_layer_sizes=(50, 10)``, ``activation="relu"``,
        ``solver="adam"``, ``max_iter=2000``; everything else is scikit-learn's default).
        Changing ``hidden_layer_sizes`` departs from the paper.

    Returns
    -------
    sklearn.pipeline.Pipeline
        Steps ``("scaler", StandardScaler())`` and ``("mlp", MLPRegressor(...))``; fit it
        with ``(n_samples, 8)`` EMG RMS and ``(n_samples,)`` forces.

    Raises
    ------
    ModelError
        For a keyword that is not an MLPRegressor parameter (with a suggestion).

    Examples
    --------
    >>> bp = make_bp_network(random_state=0)
    >>> bp.named_steps["mlp"].hidden_layer_sizes
    (50, 10)
    """
    allowed = sorted(MLPRegressor().get_params())
    for key in kw:
        if key not in allowed:
            raise ModelError(
                f"make_bp_network: unknown MLPRegressor parameter {key!r}."
                f"{did_you_mean(key, allowed)}"
            )
    mlp = MLPRegressor(**{**_BP_DEFAULTS, **kw, "random_state": random_state})
    return Pipeline([("scaler", StandardScaler()), ("mlp", mlp)])
