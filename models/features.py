"""Windowed EMG features: classic time-domain features per channel, scikit-learn transformer.

A recording of shape ``(n_samples, n_channels)`` is cut into windows of ``window`` samples,
one every ``step`` samples (:func:`sliding_windows`; 40 / 10 samples = 200 ms / 50 ms at
200 Hz, the Myo armband's rate). Each window gives one row of features (:func:`window_features`,
:class:`EMGFeatures`). The features, per channel, for a window ``x[0], ..., x[N-1]``:

========  ===========================================================  ===================
name      definition                                                   unit
========  ===========================================================  ===================
``mav``   mean absolute value, ``sum |x_k| / N``                        signal unit
``rms``   root mean square, ``sqrt(sum x_k^2 / N)``                     signal unit
``wl``    waveform length, ``sum_{k>=1} |x_k - x_{k-1}|`` (not / N)     signal unit
``zc``    zero crossings: k in 0..N-2 with ``x_k x_{k+1} < 0`` and      count
          ``|x_k - x_{k+1}| >= threshold``
``ssc``   slope-sign changes: k in 1..N-2 with                          count
          ``(x_k - x_{k-1})(x_k - x_{k+1}) > 0`` and
          ``max(|x_k - x_{k-1}|, |x_k - x_{k+1}|) >= threshold``
``var``   variance of EMG, ``sum x_k^2 / (N - 1)`` (no mean removed)    signal unit squared
``ar``    ``ar_order`` autoregressive coefficients ``a_1..a_p`` of       dimensionless
          ``x_k ~= sum_i a_i x_{k-i}`` (Yule-Walker, mean removed)
========  ===========================================================  ===================

``mav``, ``wl``, ``zc`` and ``ssc`` are Hudgins' set (Hudgins, Parker & Scott, IEEE TBME 40(1),
1993, 82-94), with his noise threshold on ZC and SSC; ``var`` follows the EMG literature's
zero-mean definition (Phinyomark, Phukpattaranont & Limsakul, Expert Syst. Appl. 39(8), 2012,
7420-7431). ``threshold`` is in the unit of the signal and is shared by ZC and SSC; a sample that
is exactly zero is not a sign change (``x_k x_{k+1} < 0`` is strict), as in those papers.

The AR coefficients come from the biased autocorrelation of the mean-removed window
(``r_j = sum_k x_k x_{k+j} / N``) and the Yule-Walker equations ``R a = r`` with ``R`` the
Toeplitz matrix of ``r_0..r_{p-1}`` (the same estimate as ``statsmodels``' ``yule_walker`` with
``method="mle"``). A constant window has no defined AR model: its coefficients are 0.

Output columns are feature-major: for features ``("mav", "wl")`` and 8 channels, columns 0-7 are
MAV of channels 0-7, columns 8-15 WL of channels 0-7; ``ar`` contributes ``ar_order`` blocks
(``ar1`` of every channel, then ``ar2``, ...). :meth:`EMGFeatures.get_feature_names_out` names
them (``"mav_ch0"``, ``"ar2_ch7"``).
"""

from __future__ import annotations

import numbers
from collections.abc import Sequence
from typing import Any

import numpy as np
from sklearn.base import BaseEstimator, TransformerMixin
from sklearn.utils.validation import check_is_fitted

from .checks import check_int, did_you_mean
from .errors import ModelError

__all__ = [
    "FEATURES",
    "HUDGINS_FEATURES",
    "DEFAULT_FEATURES",
    "sliding_windows",
    "n_windows",
    "mean_absolute_value",
    "root_mean_square",
    "waveform_length",
    "zero_crossings",
    "slope_sign_changes",
    "variance",
    "ar_coefficients",
    "window_features",
    "feature_names",
    "EMGFeatures",
]

#: Every feature name :func:`window_features` knows, in its canonical order.
FEATURES: tuple[str, ...] = ("mav", "rms", "wl", "zc", "ssc", "var", "ar")
#: Hudgins' time-domain set.
HUDGINS_FEATURES: tuple[str, ...] = ("mav", "wl", "zc", "ssc")
#: Default of :class:`EMGFeatures`: the time-domain features without AR.
DEFAULT_FEATURES: tuple[str, ...] = ("mav", "rms", "wl", "zc", "ssc", "var")


# --------------------------------------------------------------------------- validation


def _check_threshold(threshold: Any) -> float:
    if isinstance(threshold, bool) or not isinstance(threshold, numbers.Real):
        raise ModelError(f"threshold must be a real number >= 0, got {threshold!r}")
    value = float(threshold)
    if not (np.isfinite(value) and value >= 0):
        raise ModelError(f"threshold must be a finite number >= 0, got {threshold!r}")
    return value


def _check_features(features: Any) -> tuple[str, ...]:
    if isinstance(features, str) or not isinstance(features, Sequence):
        raise ModelError(
            f"features must be a sequence of feature names such as ('mav', 'wl'), got "
            f"{features!r}"
        )
    names = tuple(features)
    if not names:
        raise ModelError(f"features must name at least one of {', '.join(FEATURES)}; got none")
    for name in names:
        if name not in FEATURES:
            hint = did_you_mean(name, FEATURES) if isinstance(name, str) else ""
            raise ModelError(
                f"unknown feature {name!r} in features; allowed: {', '.join(FEATURES)}.{hint}"
            )
    duplicates = sorted({n for n in names if names.count(n) > 1})
    if duplicates:
        raise ModelError(f"features lists {', '.join(map(repr, duplicates))} more than once")
    return names


def _min_window(features: tuple[str, ...], ar_order: int) -> int:
    """Shortest window (samples) on which every feature of ``features`` is defined."""
    need = {"mav": 1, "rms": 1, "wl": 2, "zc": 2, "ssc": 3, "var": 2, "ar": ar_order + 1}
    return max(need[f] for f in features)


def _check_windows(windows: Any, min_length: int = 1, what: str = "") -> np.ndarray:
    arr = np.asarray(windows, dtype=np.float64)
    if arr.ndim != 3:
        raise ModelError(
            f"windows must have shape (n_windows, window, n_channels), got shape {arr.shape}"
        )
    if arr.shape[1] < min_length:
        raise ModelError(
            f"{what or 'this feature'} needs windows of at least {min_length} samples, got "
            f"windows of {arr.shape[1]}"
        )
    if not np.all(np.isfinite(arr)):
        raise ModelError("windows must contain only finite values (found NaN or inf)")
    return arr


# --------------------------------------------------------------------------- windows


def n_windows(n_samples: int, window: int, step: int) -> int:
    """Number of whole windows :func:`sliding_windows` cuts from ``n_samples`` samples.

    Parameters
    ----------
    n_samples : int
        Length of the recording, samples, >= 0.
    window, step : int
        Window length and hop, samples, >= 1.

    Returns
    -------
    int
        ``1 + (n_samples - window) // step`` when ``n_samples >= window``, else 0.
    """
    n = check_int("n_samples", n_samples, minimum=0)
    w = check_int("window", window, minimum=1)
    s = check_int("step", step, minimum=1)
    return 0 if n < w else 1 + (n - w) // s


def sliding_windows(x: np.ndarray, window: int, step: int) -> np.ndarray:
    """Cut a recording into (overlapping) windows.

    Window ``k`` is ``x[k * step : k * step + window]``; a trailing part shorter than
    ``window`` is dropped.

    Parameters
    ----------
    x : array_like, shape (n_samples, n_channels)
        Recording, any unit and dtype (kept).
    window : int
        Window length, samples, >= 1 (e.g. 40 = 200 ms at 200 Hz).
    step : int
        Hop between window starts, samples, >= 1 (e.g. 10 = 50 ms at 200 Hz).

    Returns
    -------
    ndarray, shape (n_windows, window, n_channels)
        A read-only view of ``x`` (no copy); ``n_windows`` as in :func:`n_windows`,
        possibly 0.

    Examples
    --------
    >>> x = np.arange(10).reshape(5, 2)       # 5 samples, 2 channels
    >>> sliding_windows(x, window=3, step=2)[:, :, 0]
    array([[0, 2, 4],
           [4, 6, 8]])
    """
    arr = np.asarray(x)
    if arr.ndim != 2:
        raise ModelError(f"x must have shape (n_samples, n_channels), got shape {arr.shape}")
    w = check_int("window", window, minimum=1)
    s = check_int("step", step, minimum=1)
    count = n_windows(arr.shape[0], w, s)
    if count == 0:
        out = np.empty((0, w, arr.shape[1]), dtype=arr.dtype)
        out.flags.writeable = False
        return out
    view = np.lib.stride_tricks.sliding_window_view(arr, w, axis=0)[::s]  # (n, ch, w)
    return view.transpose(0, 2, 1)


# --------------------------------------------------------------------------- features


def mean_absolute_value(windows: np.ndarray) -> np.ndarray:
    """Mean absolute value ``sum |x_k| / N`` of every window and channel.

    Parameters
    ----------
    windows : array_like, shape (n_windows, window, n_channels)

    Returns
    -------
    ndarray, shape (n_windows, n_channels)
        Unit of the signal.
    """
    return np.mean(np.abs(_check_windows(windows, 1, "mav")), axis=1)


def root_mean_square(windows: np.ndarray) -> np.ndarray:
    """Root mean square ``sqrt(sum x_k^2 / N)`` of every window and channel.

    Parameters
    ----------
    windows : array_like, shape (n_windows, window, n_channels)

    Returns
    -------
    ndarray, shape (n_windows, n_channels)
        Unit of the signal.
    """
    w = _check_windows(windows, 1, "rms")
    return np.sqrt(np.mean(w * w, axis=1))


def waveform_length(windows: np.ndarray) -> np.ndarray:
    """Waveform length ``sum_{k=1}^{N-1} |x_k - x_{k-1}|`` (a sum, not divided by N).

    Parameters
    ----------
    windows : array_like, shape (n_windows, window, n_channels)
        ``window >= 2``.

    Returns
    -------
    ndarray, shape (n_windows, n_channels)
        Unit of the signal.
    """
    w = _check_windows(windows, 2, "wl")
    return np.sum(np.abs(np.diff(w, axis=1)), axis=1)


def zero_crossings(windows: np.ndarray, threshold: float = 0.0) -> np.ndarray:
    """Number of zero crossings larger than ``threshold`` (Hudgins).

    Counts k in 0..N-2 with ``x_k * x_{k+1} < 0`` and ``|x_k - x_{k+1}| >= threshold``.

    Parameters
    ----------
    windows : array_like, shape (n_windows, window, n_channels)
        ``window >= 2``.
    threshold : float, default=0.0
        Noise threshold, unit of the signal, >= 0.

    Returns
    -------
    ndarray, shape (n_windows, n_channels), float64
        Counts, 0 to N - 1.
    """
    w = _check_windows(windows, 2, "zc")
    thr = _check_threshold(threshold)
    a, b = w[:, :-1], w[:, 1:]
    hit = (a * b < 0) & (np.abs(a - b) >= thr)
    return np.count_nonzero(hit, axis=1).astype(np.float64)


def slope_sign_changes(windows: np.ndarray, threshold: float = 0.0) -> np.ndarray:
    """Number of slope-sign changes larger than ``threshold`` (Hudgins).

    Counts k in 1..N-2 where ``x_k`` is a strict local maximum or minimum,
    ``(x_k - x_{k-1}) (x_k - x_{k+1}) > 0``, and ``|x_k - x_{k-1}| >= threshold`` or
    ``|x_k - x_{k+1}| >= threshold``.

    Parameters
    ----------
    windows : array_like, shape (n_windows, window, n_channels)
        ``window >= 3``.
    threshold : float, default=0.0
        Noise threshold, unit of the signal, >= 0.

    Returns
    -------
    ndarray, shape (n_windows, n_channels), float64
        Counts, 0 to N - 2.
    """
    w = _check_windows(windows, 3, "ssc")
    thr = _check_threshold(threshold)
    back = w[:, 1:-1] - w[:, :-2]  # x_k - x_{k-1}
    fwd = w[:, 1:-1] - w[:, 2:]  # x_k - x_{k+1}
    hit = (back * fwd > 0) & ((np.abs(back) >= thr) | (np.abs(fwd) >= thr))
    return np.count_nonzero(hit, axis=1).astype(np.float64)


def variance(windows: np.ndarray) -> np.ndarray:
    """Variance of EMG ``sum x_k^2 / (N - 1)``: zero-mean signal assumed, no mean removed.

    Parameters
    ----------
    windows : array_like, shape (n_windows, window, n_channels)
        ``window >= 2``.

    Returns
    -------
    ndarray, shape (n_windows, n_channels)
        Unit of the signal, squared.
    """
    w = _check_windows(windows, 2, "var")
    return np.sum(w * w, axis=1) / (w.shape[1] - 1)


def ar_coefficients(windows: np.ndarray, order: int = 4) -> np.ndarray:
    """Autoregressive coefficients of every window and channel (Yule-Walker).

    ``x_k - mean ~= sum_{i=1}^{p} a_i (x_{k-i} - mean)``; ``a`` solves ``R a = r`` with the
    biased autocorrelation ``r_j = sum_k y_k y_{k+j} / N`` of ``y = x - mean(x)``.

    Parameters
    ----------
    windows : array_like, shape (n_windows, window, n_channels)
        ``window >= order + 1``.
    order : int, default=4
        Model order p, >= 1.

    Returns
    -------
    ndarray, shape (n_windows, order, n_channels)
        ``[:, i - 1, :]`` is ``a_i``, dimensionless; all 0 for a constant window.
    """
    p = check_int("ar_order", order, minimum=1)
    w = _check_windows(windows, p + 1, f"ar with ar_order={p}")
    y = w - w.mean(axis=1, keepdims=True)
    n = y.shape[1]
    r = np.stack([np.einsum("wkc,wkc->wc", y[:, : n - j], y[:, j:]) / n for j in range(p + 1)],
                 axis=-1)  # (n_windows, n_channels, p + 1)
    lags = np.abs(np.subtract.outer(np.arange(p), np.arange(p)))
    big_r = r[..., lags]  # (n_windows, n_channels, p, p)
    rhs = r[..., 1:]
    # r_0 = 0 only for a constant window; scale-free test against the window's own energy
    flat = r[..., 0] <= 1e-12 * np.maximum(np.max(np.abs(w), axis=1) ** 2, 1e-300)
    big_r[flat] = np.eye(p)
    rhs[flat] = 0.0
    a = np.linalg.solve(big_r, rhs[..., None])[..., 0]  # (n_windows, n_channels, p)
    return a.transpose(0, 2, 1)


def feature_names(features: Sequence[str], n_channels: int, ar_order: int = 4) -> list[str]:
    """Column names of :func:`window_features`, e.g. ``["mav_ch0", ..., "ar4_ch7"]``.

    Parameters
    ----------
    features : sequence of str
        Feature names from :data:`FEATURES`.
    n_channels : int
        Number of channels, >= 1.
    ar_order : int, default=4
        Order of the AR model (used only if ``"ar"`` is in ``features``).

    Returns
    -------
    list of str
        ``n_channels * (len(features) - 1 + ar_order)`` names if ``"ar"`` is listed, else
        ``n_channels * len(features)``.
    """
    names = _check_features(features)
    n_ch = check_int("n_channels", n_channels, minimum=1)
    p = check_int("ar_order", ar_order, minimum=1)
    out: list[str] = []
    for f in names:
        blocks = [f"ar{i}" for i in range(1, p + 1)] if f == "ar" else [f]
        out.extend(f"{b}_ch{c}" for b in blocks for c in range(n_ch))
    return out


def window_features(
    windows: np.ndarray,
    features: Sequence[str] = DEFAULT_FEATURES,
    threshold: float = 0.0,
    ar_order: int = 4,
) -> np.ndarray:
    """Feature matrix of a stack of windows (columns feature-major, see the module notes).

    Parameters
    ----------
    windows : array_like, shape (n_windows, window, n_channels)
        E.g. from :func:`sliding_windows`.
    features : sequence of str, default=DEFAULT_FEATURES
        Names from :data:`FEATURES`, in the order of the output blocks.
    threshold : float, default=0.0
        Noise threshold of ``zc`` and ``ssc``, unit of the signal, >= 0.
    ar_order : int, default=4
        Order of the AR model of ``ar``, >= 1.

    Returns
    -------
    ndarray, shape (n_windows, n_columns), float64
        ``n_columns = len(feature_names(features, n_channels, ar_order))``.
    """
    names = _check_features(features)
    thr = _check_threshold(threshold)
    p = check_int("ar_order", ar_order, minimum=1)
    w = _check_windows(windows, _min_window(names, p), f"features {names!r}")
    blocks: list[np.ndarray] = []
    for f in names:
        if f == "mav":
            blocks.append(mean_absolute_value(w))
        elif f == "rms":
            blocks.append(root_mean_square(w))
        elif f == "wl":
            blocks.append(waveform_length(w))
        elif f == "zc":
            blocks.append(zero_crossings(w, thr))
        elif f == "ssc":
            blocks.append(slope_sign_changes(w, thr))
        elif f == "var":
            blocks.append(variance(w))
        else:  # "ar"
            a = ar_coefficients(w, p)
            blocks.extend(a[:, i, :] for i in range(p))
    return np.concatenate(blocks, axis=1)


# --------------------------------------------------------------------------- transformer


class EMGFeatures(TransformerMixin, BaseEstimator):
    """Sliding-window time-domain features of an EMG recording.

    ``transform`` maps one continuous recording ``(n_samples, n_channels)`` to one feature row
    per window, ``(n_windows, n_columns)``. The number of rows therefore changes: put this
    transformer in front of a classifier *per recording* (window each recording separately so
    that no window straddles two recordings, then stack the rows and repeat the labels), not
    inside a ``Pipeline`` whose ``y`` is per sample. For the same reason it is not meant to
    pass scikit-learn's ``check_estimator``.

    Parameters
    ----------
    window : int, default=40
        Window length, samples (40 = 200 ms at 200 Hz).
    step : int, default=10
        Hop between windows, samples (10 = 50 ms at 200 Hz).
    features : sequence of str, default=DEFAULT_FEATURES
        Names from :data:`FEATURES` (see the module notes for definitions and column order).
    threshold : float, default=0.0
        Noise threshold of ``zc`` and ``ssc``, unit of the signal.
    ar_order : int, default=4
        Order of the AR model when ``"ar"`` is in ``features``.

    Attributes
    ----------
    n_features_in_ : int
        Number of channels seen in fit.
    n_columns_ : int
        Number of output columns.

    Examples
    --------
    >>> rng = np.random.default_rng(0)
    >>> emg = rng.normal(size=(1000, 8))                  # 5 s of 8 channels at 200 Hz
    >>> feats = EMGFeatures(window=40, step=10, features=("mav", "wl")).fit(emg)
    >>> feats.transform(emg).shape                        # 97 windows x (2 features x 8 ch)
    (97, 16)
    >>> feats.get_feature_names_out()[:2].tolist()
    ['mav_ch0', 'mav_ch1']
    """

    def __init__(
        self,
        window: int = 40,
        step: int = 10,
        features: Sequence[str] = DEFAULT_FEATURES,
        threshold: float = 0.0,
        ar_order: int = 4,
    ) -> None:
        self.window = window
        self.step = step
        self.features = features
        self.threshold = threshold
        self.ar_order = ar_order

    def _validated(self) -> tuple[int, int, tuple[str, ...], float, int]:
        names = _check_features(self.features)
        p = check_int("ar_order", self.ar_order, minimum=1)
        w = check_int("window", self.window, minimum=1)
        need = _min_window(names, p)
        if w < need:
            raise ModelError(
                f"window must be >= {need} samples for features {names!r}"
                f"{f' with ar_order={p}' if 'ar' in names else ''}, got {self.window!r}"
            )
        step = check_int("step", self.step, minimum=1)
        return w, step, names, _check_threshold(self.threshold), p

    @staticmethod
    def _check_x(X: Any) -> np.ndarray:
        try:
            arr = np.asarray(X, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise ModelError(f"X must be a numeric array (n_samples, n_channels): {exc}") from None
        if arr.ndim != 2 or arr.shape[1] < 1:
            raise ModelError(f"X must have shape (n_samples, n_channels), got shape {arr.shape}")
        if not np.all(np.isfinite(arr)):
            raise ModelError("X must contain only finite values (found NaN or inf)")
        return arr

    def fit(self, X: Any, y: Any = None) -> EMGFeatures:
        """Check the parameters and record the number of channels.

        Parameters
        ----------
        X : array_like, shape (n_samples, n_channels)
            A recording (any unit); only its number of channels is used.
        y : ignored

        Returns
        -------
        self
        """
        _, _, names, _, p = self._validated()
        arr = self._check_x(X)
        self.n_features_in_ = int(arr.shape[1])
        self.n_columns_ = len(feature_names(names, self.n_features_in_, p))
        return self

    def transform(self, X: Any) -> np.ndarray:
        """Features of every window of one recording.

        Parameters
        ----------
        X : array_like, shape (n_samples, n_channels)
            One continuous recording, same number of channels as in fit.

        Returns
        -------
        ndarray, shape (n_windows, n_columns_), float64
            ``n_windows = 1 + (n_samples - window) // step``, or 0 when the recording is
            shorter than one window.
        """
        check_is_fitted(self)
        w, s, names, thr, p = self._validated()
        arr = self._check_x(X)
        if arr.shape[1] != self.n_features_in_:
            raise ModelError(
                f"X has {arr.shape[1]} channels, but EMGFeatures was fitted with "
                f"{self.n_features_in_}"
            )
        windows = sliding_windows(arr, w, s)
        if windows.shape[0] == 0:
            return np.empty((0, self.n_columns_))
        return window_features(windows, names, thr, p)

    def get_feature_names_out(self, input_features: Any = None) -> np.ndarray:
        """Names of the output columns, e.g. ``"mav_ch0"``, ``"ar2_ch7"``.

        Parameters
        ----------
        input_features : ignored
            Channels are always named ``ch0``, ``ch1``, ...

        Returns
        -------
        ndarray of str, shape (n_columns_,)
        """
        check_is_fitted(self)
        return np.asarray(
            feature_names(self.features, self.n_features_in_, self.ar_order), dtype=object
        )
