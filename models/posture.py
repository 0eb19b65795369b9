"""IMU posture compensation of the EMG envelope (paper 004, sec. IV-A, eqs. 2-3).

Gravity loads the forearm muscles differently when the forearm is vertical or horizontal, so
the rest-phase MAV of some channels rises with the forearm angle and the relaxed hand drifts
the cursor away from the origin. The compensation subtracts, per channel, an offset that
grows as ``1 - cos(gamma)`` from 0 with the forearm vertical (gamma = 0) to its full value
with the forearm horizontal (gamma = pi/2), then clips at 0 (eq. 2).

Two forms of the offset are offered:

``form="offset"`` (default)
    ``x_i = q_f,i - (1 - cos gamma) (mu_i,pi/2 - mu_i,0)``: the rest-phase MAV measured
    horizontal minus the one measured vertical is the posture-induced rest offset of channel
    i, in the unit of the MAV, and it is removed exactly at gamma = pi/2. This is the
    physically meaningful form and the default.
``form="printed"``
    ``x_i = q_f,i + (cos gamma - 1) mu_i,0 / mu_i,pi/2``: eq. (3) as printed in the paper
    (which writes ``mu_{i, gamma=1}`` for the horizontal posture). The ratio of two MAVs is
    dimensionless but is subtracted from a MAV, so the correction does not scale with the
    EMG unit or the gain, and it is largest for channels whose rest MAV does *not* rise
    when horizontal (ratio near 1), the opposite of what the compensation is for. It is kept
    so that the paper can be replicated as written.

In both forms gamma = 0 leaves the signal unchanged (``1 - cos 0 = 0``) apart from the
clipping of negative values, which a MAV never has. The paper calibrates and tests the rule
between gamma = 0 and pi/2 only; beyond pi/2 (hand below the elbow) ``1 - cos gamma`` keeps
growing, up to twice the horizontal offset at gamma = pi, which nothing in the paper
validates.

Both forms are ``x = q_f - (1 - cos gamma) c`` with a per-channel coefficient ``c``
(:attr:`PostureCompensator.coef_`), computed once in :meth:`PostureCompensator.fit`, so the
per-tick cost does not depend on the form.
"""

from __future__ import annotations

import math
import numbers
from typing import Any

import numpy as np

from .checks import did_you_mean
from .errors import ModelError

__all__ = ["FORMS", "PostureCompensator", "forearm_angle", "forearm_angle_one"]

#: Names of the compensation forms (see the module docstring).
FORMS: tuple[str, ...] = ("offset", "printed")

_PI = math.pi


def forearm_angle(quaternion: Any) -> float | np.ndarray:
    """Angle gamma between the forearm axis and the vertical, from the IMU orientation.

    gamma is the angle between the Z axis of the sensor frame F' (the forearm's long axis,
    pointing proximally) expressed in the inertial frame F, and the Z axis of F (vertical,
    pointing up, against gravity). For a unit quaternion ``(w, x, y, z)`` the Z axis of F'
    in F is the third column of the rotation matrix, whose Z component is
    ``cos gamma = 1 - 2 (x^2 + y^2) = (w^2 + z^2) - (x^2 + y^2)``, so

        gamma = 2 atan2(sqrt(x^2 + y^2), sqrt(w^2 + z^2)),

    which is accurate near 0 and pi (unlike ``arccos``) and does not need the quaternion to
    be normalised. The same angle results whether the quaternion rotates F' into F or F into
    F' (R and R^T have the same (3, 3) entry), and for q and -q.

    Parameters
    ----------
    quaternion : array_like, shape (4,) or (n, 4)
        Orientation quaternion(s), scalar first ``(w, x, y, z)`` as the Myo armband sends
        them; any non-zero norm (each is normalised).

    Returns
    -------
    float or ndarray of shape (n,)
        gamma in radians, in [0, pi]: 0 with the forearm vertical (hand up), pi/2 horizontal.

    Raises
    ------
    ModelError
        Wrong shape, non-finite values, or a zero quaternion (no orientation).

    Examples
    --------
    >>> import math
    >>> half = math.radians(90) / 2                      # 90 degrees about the x axis
    >>> gamma = forearm_angle([math.cos(half), math.sin(half), 0.0, 0.0])
    >>> round(math.degrees(gamma), 9)
    90.0
    """
    q = np.asarray(quaternion, dtype=np.float64)
    if q.ndim not in (1, 2) or q.shape[-1] != 4:
        raise ModelError(
            f"quaternion must have shape (4,) or (n, 4) as (w, x, y, z), got shape {q.shape}"
        )
    if not np.all(np.isfinite(q)):
        raise ModelError("quaternion must contain only finite values")
    rows = np.atleast_2d(q)
    norm2 = np.sum(rows * rows, axis=1)
    zero = np.flatnonzero(norm2 == 0.0)
    if zero.size:
        where = "" if q.ndim == 1 else f" at rows {zero[:10].tolist()}"
        raise ModelError(
            f"quaternion must be non-zero (a zero quaternion has no orientation){where}"
        )
    w, x, y, z = rows.T
    gamma = 2.0 * np.arctan2(np.hypot(x, y), np.hypot(w, z))
    return float(gamma[0]) if q.ndim == 1 else gamma


def forearm_angle_one(w: float, x: float, y: float, z: float) -> float:
    """:func:`forearm_angle` of one quaternion given as four floats, for the per-tick path
    (the same formula, no validation: a zero quaternion gives 0)."""
    return 2.0 * math.atan2(math.hypot(x, y), math.hypot(w, z))


def _check_rest(name: str, values: Any) -> np.ndarray:
    arr = np.asarray(values, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[0] < 1 or arr.shape[1] < 1:
        raise ModelError(
            f"{name} must have shape (n_samples, n_channels) with at least one sample, got "
            f"shape {arr.shape}"
        )
    if not np.all(np.isfinite(arr)):
        raise ModelError(f"{name} must contain only finite values")
    if np.any(arr < 0):
        row, col = np.argwhere(arr < 0)[0]
        raise ModelError(
            f"{name} must be a MAV (>= 0); got {float(arr[row, col])!r} at sample {row}, "
            f"channel {col}"
        )
    return arr


def _check_gamma_scalar(gamma: Any) -> float:
    """Return gamma as a float in [0, pi] (radians) or raise; cheap for floats."""
    if type(gamma) is float or type(gamma) is int:  # fast path (per tick)
        g = float(gamma)
    elif isinstance(gamma, bool) or not isinstance(gamma, numbers.Real):
        raise ModelError(f"gamma must be a real number (radians), got {gamma!r}")
    else:
        g = float(gamma)
    if not 0.0 <= g <= _PI:  # also refuses NaN
        raise ModelError(
            f"gamma must be an angle in radians in [0, pi] (see forearm_angle), got {gamma!r}"
        )
    return g


class PostureCompensator:
    """Remove the posture-induced rest offset from the EMG MAV (eqs. 2-3 of paper 004).

    Parameters
    ----------
    form : {"offset", "printed"}, default="offset"
        ``"offset"``: ``x_i = q_f,i - (1 - cos gamma)(mu_i,pi/2 - mu_i,0)``, the physically
        meaningful removal of the rest offset (default). ``"printed"``: the paper's eq. (3)
        as printed, ``x_i = q_f,i + (cos gamma - 1) mu_i,0 / mu_i,pi/2``, whose ratio is
        dimensionally odd (see the module docstring). Then ``q_c,i = max(x_i, 0)``.

    Attributes
    ----------
    mu_vertical_ : ndarray, shape (n_channels,)
        mu_i,0: rest-phase mean MAV per channel with the forearm vertical (gamma = 0), unit of
        the MAV.
    mu_horizontal_ : ndarray, shape (n_channels,)
        mu_i,pi/2: the same with the forearm horizontal (gamma = pi/2).
    coef_ : ndarray, shape (n_channels,)
        c with ``x = q_f - (1 - cos gamma) c``: ``mu_horizontal_ - mu_vertical_`` (offset
        form, unit of the MAV) or ``mu_vertical_ / mu_horizontal_`` (printed form).
    n_channels_ : int

    Examples
    --------
    >>> comp = PostureCompensator().fit([[0.25, 0.125]], [[0.25, 0.375]])
    >>> comp.coef_.tolist()                      # channel 1 gains 0.25 at rest when horizontal
    [0.0, 0.25]
    >>> [round(v, 12) for v in comp.transform_one([0.25, 0.375], math.pi / 2)]  # horizontal
    [0.25, 0.125]
    >>> comp.transform_one([0.25, 0.375], 0.0)           # vertical: unchanged
    [0.25, 0.375]
    """

    def __init__(self, form: str = "offset") -> None:
        self.form = form

    def __repr__(self) -> str:
        return f"PostureCompensator(form={self.form!r})"

    # ----------------------------------------------------------------------- fit
    def fit(self, rest_mav_vertical: Any, rest_mav_horizontal: Any) -> PostureCompensator:
        """Compute mu_i,0 and mu_i,pi/2 from rest-phase MAV recorded in the two postures.

        Parameters
        ----------
        rest_mav_vertical : array_like, shape (n0, n_channels)
            Filtered EMG (MAV, eq. 1) during the rest phases of the calibration recorded with
            the forearm vertical (gamma = 0), one row per sample; >= 0.
        rest_mav_horizontal : array_like, shape (n1, n_channels)
            The same with the forearm horizontal (gamma = pi/2).

        Returns
        -------
        self

        Raises
        ------
        ModelError
            Unknown form, wrong shapes, channel counts that differ, non-finite or negative
            values, or (printed form) a channel whose mu_i,pi/2 is 0.
        """
        vertical = _check_rest("rest_mav_vertical", rest_mav_vertical)
        horizontal = _check_rest("rest_mav_horizontal", rest_mav_horizontal)
        if vertical.shape[1] != horizontal.shape[1]:
            raise ModelError(
                f"rest_mav_vertical and rest_mav_horizontal must have the same number of "
                f"channels, got {vertical.shape[1]} and {horizontal.shape[1]}"
            )
        return self._set_means(vertical.mean(axis=0), horizontal.mean(axis=0))

    @classmethod
    def from_means(
        cls, mu_vertical: Any, mu_horizontal: Any, form: str = "offset"
    ) -> PostureCompensator:
        """Build a fitted compensator from stored per-channel means (e.g. a saved calibration).

        Parameters
        ----------
        mu_vertical, mu_horizontal : array_like, shape (n_channels,)
            mu_i,0 and mu_i,pi/2, >= 0.
        form : {"offset", "printed"}, default="offset"

        Returns
        -------
        PostureCompensator
        """
        mu0 = np.asarray(mu_vertical, dtype=np.float64)
        mu1 = np.asarray(mu_horizontal, dtype=np.float64)
        for name, mu in (("mu_vertical", mu0), ("mu_horizontal", mu1)):
            if mu.ndim != 1:
                raise ModelError(f"{name} must have shape (n_channels,), got shape {mu.shape}")
        if mu0.shape != mu1.shape:
            raise ModelError(
                f"mu_vertical and mu_horizontal must have the same number of channels, got "
                f"{mu0.shape[0]} and {mu1.shape[0]}"
            )
        _check_rest("mu_vertical", mu0[None, :])
        _check_rest("mu_horizontal", mu1[None, :])
        return cls(form=form)._set_means(mu0, mu1)

    def _set_means(self, mu0: np.ndarray, mu1: np.ndarray) -> PostureCompensator:
        if not (isinstance(self.form, str) and self.form in FORMS):
            hint = did_you_mean(self.form, FORMS) if isinstance(self.form, str) else ""
            raise ModelError(
                f"form must be one of 'offset', 'printed', got {self.form!r}.{hint}"
            )
        if self.form == "offset":
            coef = mu1 - mu0
        else:
            zero = np.flatnonzero(mu1 == 0.0)
            if zero.size:
                raise ModelError(
                    f"form='printed' divides by mu_i,pi/2 (rest MAV with the forearm "
                    f"horizontal), which is 0 for channel(s) {zero.tolist()}; check the "
                    "horizontal calibration or use form='offset'"
                )
            coef = mu0 / mu1
        self.mu_vertical_ = mu0.copy()
        self.mu_horizontal_ = mu1.copy()
        self.coef_ = coef
        self.n_channels_ = int(coef.shape[0])
        self._coef_list = coef.tolist()
        return self

    # ----------------------------------------------------------------------- stored form
    def to_state(self) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        """The fitted compensator as data, for :mod:`handlab.models.persist`.

        Returns
        -------
        params : dict
            ``form``.
        arrays : dict of str to ndarray
            ``mu_vertical_`` and ``mu_horizontal_`` (``coef_`` follows from them).
        """
        self._fitted_coef()
        return {"form": self.form}, {"mu_vertical_": self.mu_vertical_,
                                     "mu_horizontal_": self.mu_horizontal_}

    @classmethod
    def from_state(cls, params: dict[str, Any],
                   arrays: dict[str, np.ndarray]) -> PostureCompensator:
        """The fitted compensator of :meth:`to_state`'s ``(params, arrays)``
        (:meth:`from_means`, so every check of a fit applies)."""
        return cls.from_means(arrays["mu_vertical_"], arrays["mu_horizontal_"],
                              form=params["form"])

    # ----------------------------------------------------------------------- transform
    def _fitted_coef(self) -> list[float]:
        coef = getattr(self, "_coef_list", None)
        if coef is None:
            raise ModelError(
                "This PostureCompensator is not fitted yet: call fit() with the rest-phase "
                "MAV of both postures (or build it with PostureCompensator.from_means)"
            )
        return coef

    def transform(self, q_f: Any, gamma: Any) -> np.ndarray:
        """Compensate a block of MAV samples (eqs. 2-3).

        Parameters
        ----------
        q_f : array_like, shape (n_samples, n_channels)
            Filtered EMG (MAV), unit as in fit.
        gamma : float or array_like of shape (n_samples,)
            Forearm angle of each sample in radians, in [0, pi] (:func:`forearm_angle`).

        Returns
        -------
        q_c : ndarray, shape (n_samples, n_channels)
            ``max(q_f - (1 - cos gamma) coef_, 0)``.
        """
        self._fitted_coef()
        q = np.asarray(q_f, dtype=np.float64)
        if q.ndim != 2 or q.shape[1] != self.n_channels_:
            raise ModelError(
                f"q_f must have shape (n_samples, {self.n_channels_}), got shape {q.shape}"
            )
        if not np.all(np.isfinite(q)):
            raise ModelError("q_f must contain only finite values")
        g = np.asarray(gamma, dtype=np.float64)
        if g.ndim == 0:
            g = np.full(q.shape[0], _check_gamma_scalar(float(g)))
        elif g.shape != (q.shape[0],):
            raise ModelError(
                f"gamma must be a number or have shape ({q.shape[0]},) (one angle per "
                f"sample of q_f), got shape {g.shape}"
            )
        bad = np.flatnonzero(~((g >= 0.0) & (g <= _PI)))
        if bad.size:
            raise ModelError(
                f"gamma must be angles in radians in [0, pi] (see forearm_angle); got "
                f"{float(g[bad[0]])!r} at sample {int(bad[0])}"
            )
        x = q - (1.0 - np.cos(g))[:, None] * self.coef_
        return np.maximum(x, 0.0)

    def transform_one(self, q_f: Any, gamma: float) -> list[float]:
        """Compensate one MAV sample: the per-tick path (plain floats, no numpy call).

        Parameters
        ----------
        q_f : ndarray or sequence of float, shape (n_channels,)
            Current MAV, e.g. ``StreamingMAV.latest()``.
        gamma : float
            Current forearm angle in radians, in [0, pi].

        Returns
        -------
        list of float, length n_channels
            q_c. NaN in ``q_f`` is passed through (not clipped to 0), so that a broken
            sample stays visible downstream.
        """
        coef = self._fitted_coef()
        if type(gamma) is float and 0.0 <= gamma <= _PI:  # fast path of _check_gamma_scalar
            g = gamma
        else:
            g = _check_gamma_scalar(gamma)
        values = q_f.tolist() if type(q_f) is np.ndarray and q_f.ndim == 1 else q_f
        if type(values) is not list:
            arr = np.asarray(q_f, dtype=np.float64)
            values = arr.tolist() if arr.ndim == 1 else None
        if values is None or len(values) != len(coef):
            raise ModelError(
                f"q_f must have shape ({len(coef)},) (one MAV per channel), got "
                f"{np.shape(q_f)}"
            )
        k = 1.0 - math.cos(g)
        out = []
        for v, c in zip(values, coef):
            x = v - k * c
            out.append(0.0 if x < 0.0 else x)  # noqa: FURB136 - cheaper than max(); NaN stays
        return out


def _benchmark(n_calls: int = 20000, repeats: int = 7) -> float:
    """Cost in microseconds of :meth:`PostureCompensator.transform_one`, 8 channels, ndarray in."""
    import timeit

    comp = PostureCompensator().fit(np.full((5, 8), 0.02), np.linspace(0.02, 0.1, 8)[None, :])
    q_f = np.linspace(0.0, 0.3, 8)
    runs = timeit.repeat(lambda: comp.transform_one(q_f, 0.7), number=n_calls, repeat=repeats)
    return min(runs) / n_calls * 1e6


if __name__ == "__main__":
    print(f"PostureCompensator.transform_one, 8 channels: {_benchmark():.2f} us/call")
