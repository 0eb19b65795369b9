"""NMF muscle-synergy myocontrol: EMG envelope -> neural drives -> hand closure level.

Paper 002 (section II-D.1, eqs. 3-4). A calibration recording in
which the subject opens and closes the hand fully twice gives the EMG envelope
``E_offline`` (n_channels x n). Non-negative matrix factorisation ``E_offline ~= S_M U``
gives the muscle-synergy matrix ``S_M`` (n_channels x n_synergies). Online,
``U(t) = pinv(S_M) E(t)`` and the hand closure level is

    sigma_input = c_scale (d(t) + c_offset)

with ``c_scale`` and ``c_offset`` fitted so that sigma_input over the calibration recording
spans ``sigma_range`` exactly (default [-0.5, 0.5]).

Sign convention
---------------
The paper prints ``d = u_e - u_f`` (extensor minus flexor drive) and its hand controller
closes the hand for positive sigma. Physiologically the finger *flexors* close the hand, so
the printed sign would close the hand on extension. ``closing="flexor"`` (default) uses
``d = u_f - u_e``: flexing the fingers gives positive sigma_input and closes the robotic hand.
``closing="extensor"`` uses the printed ``d = u_e - u_f``.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from sklearn.base import BaseEstimator, TransformerMixin
from sklearn.decomposition import NMF
from sklearn.exceptions import NotFittedError
from sklearn.utils import Tags
from sklearn.utils.validation import check_is_fitted, check_non_negative, validate_data

from .checks import check_int, did_you_mean
from .errors import ModelError

__all__ = ["SynergyDecoder"]

_CLOSING_OPTIONS = ("flexor", "extensor")


def _tighten_cone(w: np.ndarray, h: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Among the 2-synergy NMF solutions with the same reconstruction, take the narrowest cone.

    ``X ~= W H`` with W, H >= 0 does not determine H: any two non-negative synergies whose
    cone contains the data reconstruct it equally well, and NMF returns whichever its
    initialisation leads to (often nearly pure single-channel synergies). Writing each
    sample's drives as ``W[i] = alpha a + beta b`` with ``a``, ``b`` the samples of extreme
    drive proportions, ``W' = W T^-1`` and ``H' = T H`` (``T = [a; b]``) give ``W' H' = W H``
    with ``W' >= 0`` and ``H' >= 0``: the synergies become the two most extreme activation
    patterns actually observed, so a pure closing movement gives u_e = 0.

    Parameters
    ----------
    w : ndarray, shape (n_samples, 2)
    h : ndarray, shape (2, n_channels)

    Returns
    -------
    w_tight : ndarray, shape (n_samples, 2)
    h_tight : ndarray, shape (2, n_channels)
    """
    total = w.sum(axis=1)
    active = total > 0
    if np.count_nonzero(active) < 2:
        return w, h
    share = w[active, 1] / total[active]
    rows = w[active]
    a, b = rows[np.argmin(share)], rows[np.argmax(share)]
    t = np.vstack([a, b])
    if not share.max() > share.min() or abs(np.linalg.det(t)) <= 1e-12 * np.abs(t).max() ** 2:
        return w, h  # one activation pattern only; the fit reports it below
    w_tight = np.clip(np.linalg.solve(t.T, w.T).T, 0.0, None)  # rounding may give -1e-17
    return w_tight, t @ h


class SynergyDecoder(TransformerMixin, BaseEstimator):
    """NMF synergy decoder from EMG envelope to neural drives and hand closure level.

    Parameters
    ----------
    n_synergies : int, default=2
        Number of synergies (neural drives) n_U, >= 2 and <= n_channels. The paper uses 2.
        With more than 2, the extra drives are returned by :meth:`transform` but do not enter
        sigma_input.
    sigma_range : tuple of float, default=(-0.5, 0.5)
        (low, high), low < high: sigma_input over the calibration data spans exactly this.
    flexor_channel : int, default=0
        Column of X holding the flexor (FDS) envelope.
    extensor_channel : int, default=1
        Column of X holding the extensor (EDC) envelope.
    closing : {"flexor", "extensor"}, default="flexor"
        Which drive closes the hand (positive sigma_input): ``"flexor"`` uses
        ``u_f - u_e``, ``"extensor"`` the paper's printed ``u_e - u_f`` (see module notes).
    max_iter : int, default=500
        Maximum NMF iterations.
    tol : float, default=1e-6
        NMF stopping tolerance.
    random_state : int, RandomState instance or None, default=None
        Passed to :class:`sklearn.decomposition.NMF` (initialisation is the deterministic
        "nndsvda", so the fit does not depend on it in practice).

    Attributes
    ----------
    synergies_ : ndarray, shape (n_channels, n_synergies)
        S_M, each column scaled to unit Euclidean norm. NMF determines each synergy only up
        to a scale factor shared with its drive; fixing the column norms fixes that factor, so
        the drives are in comparable units and sigma_input does not depend on how NMF split
        the scale. With 2 synergies, NMF's solution is also replaced by the equally good one
        with the narrowest cone (see Notes).
    pinv_ : ndarray, shape (n_synergies, n_channels)
        Moore-Penrose pseudo-inverse of ``synergies_``.
    extensor_index_ : int
        Index of the synergy (column of ``synergies_``, column of U) that is u_e: the one
        with the largest share of its loading on ``extensor_channel`` relative to
        ``flexor_channel``.
    flexor_index_ : int
        Index of the synergy that is u_f (the smallest such share).
    c_scale_ : float
        c_scale of eq. (4), > 0, 1/(unit of X).
    c_offset_ : float
        c_offset of eq. (4), unit of X.
    sigma_weights_ : ndarray, shape (n_channels,)
        Row vector w with ``sigma_input = w @ e + sigma_bias_`` (``c_scale`` times the
        difference of the two rows of ``pinv_``).
    sigma_bias_ : float
        ``c_scale_ * c_offset_``.
    reconstruction_err_ : float
        Frobenius norm of ``X - U S_M^T`` on the calibration data.
    n_iter_ : int
        NMF iterations used.
    n_features_in_ : int
        Number of channels seen in fit.

    Notes
    -----
    NMF of two-channel data is not unique: whenever the true synergies both load both
    channels (crosstalk), any pair of non-negative synergies whose cone contains the data
    reconstructs it exactly, and scikit-learn's NMF tends to return nearly single-channel
    synergies, which gives a spurious extensor drive during a pure closing movement and
    shifts sigma_input by several hundredths. For ``n_synergies == 2`` the fit therefore
    re-expresses the NMF result in the basis of the two most extreme activation patterns
    observed in calibration (same reconstruction error, drives still non-negative), which
    recovers the true synergies when the calibration contains pure opening and pure
    closing. For ``n_synergies > 2`` the NMF result is used as it is.

    Examples
    --------
    >>> import numpy as np
    >>> s_m = np.array([[0.9, 0.2], [0.1, 0.8]])        # rows: flexor, extensor channel
    >>> t = np.linspace(0, 4 * np.pi, 400)
    >>> u = np.vstack([np.clip(np.sin(t), 0, None),     # flexor drive (closing)
    ...                np.clip(-np.sin(t), 0, None)])   # extensor drive (opening)
    >>> envelope = (s_m @ u).T                          # (n_samples, n_channels)
    >>> dec = SynergyDecoder(random_state=0).fit(envelope)
    >>> sigma = dec.sigma_input(envelope)
    >>> print(f"{sigma.min():.3f} {sigma.max():.3f}")
    -0.500 0.500
    >>> print(f"{dec.sigma_input_one(np.array([0.9, 0.1])):.3f}")   # pure flexion: closing
    0.500
    """

    def __init__(
        self,
        n_synergies: int = 2,
        sigma_range: tuple[float, float] = (-0.5, 0.5),
        flexor_channel: int = 0,
        extensor_channel: int = 1,
        closing: str = "flexor",
        max_iter: int = 500,
        tol: float = 1e-6,
        random_state: Any = None,
    ) -> None:
        self.n_synergies = n_synergies
        self.sigma_range = sigma_range
        self.flexor_channel = flexor_channel
        self.extensor_channel = extensor_channel
        self.closing = closing
        self.max_iter = max_iter
        self.tol = tol
        self.random_state = random_state

    def __sklearn_tags__(self) -> Tags:  # noqa: D105 - scikit-learn hook
        tags = super().__sklearn_tags__()
        tags.input_tags.positive_only = True  # an EMG envelope is non-negative
        return tags

    # ----------------------------------------------------------------------- validation
    def _validated_params(self, n_features: int) -> tuple[float, float]:
        """Check the hyper-parameters against the data; return the sigma range."""
        k = check_int("n_synergies", self.n_synergies, minimum=2,
                      message="{name} must be {expected} (u_e and u_f), got {value!r}")
        for name in ("flexor_channel", "extensor_channel"):
            check_int(name, getattr(self, name), minimum=0,
                      message="{name} must be a non-negative integer, got {value!r}")
        if self.flexor_channel == self.extensor_channel:
            raise ModelError(
                f"flexor_channel and extensor_channel must differ, both are {self.flexor_channel!r}"
            )
        if n_features < 2:
            raise ModelError(
                f"SynergyDecoder needs at least 2 channels (flexor and extensor); X has "
                f"{n_features} feature(s)"
            )
        for name in ("flexor_channel", "extensor_channel"):
            ch = getattr(self, name)
            if ch >= n_features:
                raise ModelError(
                    f"{name}={ch!r} is not a column of X, which has {n_features} channels"
                )
        if k > n_features:
            raise ModelError(
                f"n_synergies={k!r} must be <= the number of channels ({n_features}): "
                "pinv(S_M) would not give unique drives"
            )
        if self.closing not in _CLOSING_OPTIONS:
            is_str = isinstance(self.closing, str)
            hint = did_you_mean(self.closing, _CLOSING_OPTIONS) if is_str else ""
            raise ModelError(
                f"closing must be one of 'flexor', 'extensor', got {self.closing!r}.{hint}"
            )
        try:
            low, high = (float(v) for v in self.sigma_range)
        except (TypeError, ValueError):
            raise ModelError(
                f"sigma_range must be a pair of numbers (low, high), got {self.sigma_range!r}"
            ) from None
        if not (np.isfinite(low) and np.isfinite(high) and low < high):
            raise ModelError(
                f"sigma_range must be finite with low < high, got {self.sigma_range!r}"
            )
        return low, high

    # ----------------------------------------------------------------------- fit
    def fit(self, X: Any, y: Any = None) -> SynergyDecoder:
        """Fit S_M by NMF on calibration data and scale sigma_input to ``sigma_range``.

        Parameters
        ----------
        X : array_like, shape (n_samples, n_channels)
            Calibration EMG envelope (E_offline transposed), non-negative, e.g. RMS.
        y : ignored

        Returns
        -------
        self
        """
        X = validate_data(self, X, dtype=np.float64, ensure_min_samples=1)
        check_non_negative(X, "SynergyDecoder.fit")
        low, high = self._validated_params(X.shape[1])
        if X.shape[0] < 2:
            raise ModelError(
                f"SynergyDecoder needs a calibration recording of at least 2 samples, got "
                f"n_samples = {X.shape[0]}"
            )
        nmf = NMF(
            n_components=self.n_synergies,
            init="nndsvda",
            solver="cd",
            beta_loss="frobenius",
            max_iter=self.max_iter,
            tol=self.tol,
            random_state=self.random_state,
        )
        peak = float(X.max())
        if not peak > 0:
            raise ModelError("the calibration data are all zero: no muscle activity to factorise")
        # scikit-learn's NMF is not scale-equivariant (its initialisation and stopping
        # rule behave differently for large or small values): factorise X / max(X) so that
        # the result, and the number of iterations, do not depend on the EMG unit.
        w = nmf.fit_transform(X / peak)  # (n, k): U_offline^T / peak
        h = nmf.components_  # (k, n_channels): S_M^T up to scale
        if self.n_synergies == 2:
            w, h = _tighten_cone(w, h)
        s_m = h.T  # (n_channels, k)
        norms = np.linalg.norm(s_m, axis=0)
        if np.any(norms == 0):
            raise ModelError(
                "NMF found an all-zero synergy: the calibration data do not contain "
                f"{self.n_synergies} independent muscle activations (check the recording)"
            )
        s_m = s_m / norms
        pinv = np.linalg.pinv(s_m)

        f_ch, e_ch = self.flexor_channel, self.extensor_channel
        share = (s_m[e_ch] - s_m[f_ch]) / s_m.sum(axis=0)  # in [-1, 1]: +1 = pure extensor
        extensor_index = int(np.argmax(share))
        flexor_index = int(np.argmin(share))
        if extensor_index == flexor_index or share[extensor_index] == share[flexor_index]:
            raise ModelError(
                "cannot tell the extensor synergy from the flexor synergy: every synergy "
                f"loads channels {e_ch} and {f_ch} in the same proportion ({share.tolist()})"
            )
        sign = 1.0 if self.closing == "extensor" else -1.0
        d_row = sign * (pinv[extensor_index] - pinv[flexor_index])  # d = d_row @ e
        d = X @ d_row
        d_min, d_max = float(d.min()), float(d.max())
        if not d_max > d_min:
            raise ModelError(
                "the drive difference is constant over the calibration data "
                f"({'u_f - u_e' if self.closing == 'flexor' else 'u_e - u_f'} = {d_min!r} "
                f"everywhere), so sigma_input cannot be scaled to sigma_range="
                f"{self.sigma_range!r}; record the open/close movements again"
            )
        c_scale = (high - low) / (d_max - d_min)
        c_offset = low / c_scale - d_min

        self.synergies_ = s_m
        self.pinv_ = pinv
        self.extensor_index_ = extensor_index
        self.flexor_index_ = flexor_index
        self.c_scale_ = float(c_scale)
        self.c_offset_ = float(c_offset)
        self.sigma_weights_ = c_scale * d_row
        self.sigma_bias_ = float(c_scale * c_offset)
        self.reconstruction_err_ = float(np.linalg.norm(X - peak * (w * norms) @ s_m.T))
        self.n_iter_ = int(nmf.n_iter_)
        return self

    # ----------------------------------------------------------------------- stored form
    def to_state(self) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        """The fitted decoder as data, for :mod:`handlab.models.persist`.

        Returns
        -------
        params : dict
            The constructor parameters and the fitted scalars (names ending in ``_``).
        arrays : dict of str to ndarray
            ``synergies_``, ``pinv_`` and ``sigma_weights_``.
        """
        check_is_fitted(self)
        params = self.get_params()
        for key in ("n_features_in_", "extensor_index_", "flexor_index_", "c_scale_",
                    "c_offset_", "sigma_bias_", "reconstruction_err_", "n_iter_"):
            params[key] = getattr(self, key)
        arrays = {k: getattr(self, k) for k in ("synergies_", "pinv_", "sigma_weights_")}
        return params, arrays

    @classmethod
    def from_state(cls, params: dict[str, Any], arrays: dict[str, np.ndarray]) -> SynergyDecoder:
        """The fitted decoder of :meth:`to_state`'s ``(params, arrays)``; it decodes exactly
        as the one that was stored."""
        hyper = {k: params[k] for k in cls().get_params()}
        hyper["sigma_range"] = tuple(hyper["sigma_range"])
        dec = cls(**hyper)
        dec._validated_params(int(params["n_features_in_"]))
        for key in ("extensor_index_", "flexor_index_"):
            if not 0 <= params[key] < dec.n_synergies:
                raise ModelError(f"{key} must index one of the {dec.n_synergies} synergies, got "
                                 f"{params[key]!r}")
        dec.n_features_in_ = int(params["n_features_in_"])
        dec.extensor_index_ = int(params["extensor_index_"])
        dec.flexor_index_ = int(params["flexor_index_"])
        dec.n_iter_ = int(params["n_iter_"])
        for key in ("c_scale_", "c_offset_", "sigma_bias_", "reconstruction_err_"):
            setattr(dec, key, float(params[key]))
        dec.synergies_ = arrays["synergies_"]
        dec.pinv_ = arrays["pinv_"]
        dec.sigma_weights_ = arrays["sigma_weights_"]
        return dec

    # ----------------------------------------------------------------------- online
    def transform(self, X: Any) -> np.ndarray:
        """Neural drives U(t) = pinv(S_M) E(t) for every sample (eq. 3).

        Parameters
        ----------
        X : array_like, shape (n_samples, n_channels)
            EMG envelope, same unit as in fit.

        Returns
        -------
        U : ndarray, shape (n_samples, n_synergies)
            Column ``extensor_index_`` is u_e, column ``flexor_index_`` is u_f.
        """
        check_is_fitted(self)
        X = validate_data(self, X, dtype=np.float64, reset=False)
        return X @ self.pinv_.T

    def sigma_input(self, X: Any) -> np.ndarray:
        """Hand closure level sigma_input for every sample (eq. 4).

        Parameters
        ----------
        X : array_like, shape (n_samples, n_channels)

        Returns
        -------
        ndarray, shape (n_samples,)
            Dimensionless; spans ``sigma_range`` on the calibration data and may leave it
            for stronger contractions than in calibration.
        """
        check_is_fitted(self)
        X = validate_data(self, X, dtype=np.float64, reset=False)
        return X @ self.sigma_weights_ + self.sigma_bias_

    def sigma_input_one(self, e: np.ndarray) -> float:
        """sigma_input for one sample: one dot product, for the per-tick path.

        Parameters
        ----------
        e : ndarray, shape (n_channels,)
            Current envelope E(t), e.g. ``SignalChain.latest()``.

        Returns
        -------
        float
        """
        weights = getattr(self, "sigma_weights_", None)
        if weights is None:
            raise NotFittedError(
                "This SynergyDecoder instance is not fitted yet. Call 'fit' with calibration "
                "data before using sigma_input_one."
            )
        values = e.tolist() if type(e) is np.ndarray and e.ndim == 1 else None
        if values is None or len(values) != len(weights):
            e = np.asarray(e, dtype=np.float64)
            if e.shape != weights.shape:
                raise ModelError(
                    f"e must have shape ({weights.shape[0]},) (one value per channel), got "
                    f"shape {e.shape}"
                )
            values = e.tolist()
        # plain-float dot product: for 2-8 channels cheaper than a numpy call per tick
        total = self.sigma_bias_
        for w, v in zip(weights.tolist(), values):
            total += w * v
        return float(total)
