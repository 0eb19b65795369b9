"""Metrics of force-level tracking (Meattini et al., sec. III-B).

A force level is *reached* when the fingertip-force magnitude ``|f|`` enters the band
``[target - tolerance, target + tolerance]`` and stays inside it until the level ends.
All metrics are computed on a regular grid ``start_s + k / sample_rate_hz`` (``k = 0, 1, ...``
while the grid time is before ``end_s``) onto which ``|f|`` is linearly interpolated, so that
the sum of squared errors (SSE, a sum and not an integral) does not depend on the rate at which
the sensor happened to be sampled, only on ``sample_rate_hz`` (the protocol's
``[analysis] sse_sample_rate_hz``, 100 Hz for this study).
"""

from __future__ import annotations

import logging
from typing import Any

import numpy as np

from handlab.analysis.errors import AnalysisError

__all__ = ["AnalysisError", "level_metrics", "force_magnitude", "level_grid"]

logger = logging.getLogger(__name__)

#: Grid times closer than this to ``end_s`` count as equal to it (and are left out): it absorbs
#: the rounding of ``start_s + k / rate`` so that a 100 s level at 100 Hz has 10 000 samples.
_END_EPS_S = 1e-9
#: How far (s) the force trace may stop short of the first/last grid time without it being an
#: error (rounding of the two clocks' ``t0 + i / rate``); beyond it nothing is extrapolated.
_COVER_EPS_S = 1e-6


def force_magnitude(components_n: np.ndarray) -> np.ndarray:
    """Norm of a fingertip force given by its components.

    Parameters
    ----------
    components_n : ndarray, shape (n_samples, 3)
        Force components ``(f_x, f_y, f_z)`` in newtons.

    Returns
    -------
    ndarray, shape (n_samples,)
        ``|f| = sqrt(f_x^2 + f_y^2 + f_z^2)`` in newtons.
    """
    arr = np.asarray(components_n, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise AnalysisError(f"Invalid value for the 'components_n' parameter: expected shape "
                            f"(n_samples, 3), but got {arr.shape}.")
    return np.sqrt(np.sum(arr * arr, axis=1))


def level_grid(start_s: float, end_s: float, sample_rate_hz: float) -> np.ndarray:
    """Grid times ``start_s + k / sample_rate_hz`` that lie before ``end_s``.

    Parameters
    ----------
    start_s, end_s : float
        Level change and end of the level on the session clock, in seconds; ``end_s > start_s``.
    sample_rate_hz : float
        Grid rate in Hz, > 0.

    Returns
    -------
    ndarray, shape (n,)
        Grid times in seconds; grid times within 1 ns of ``end_s`` are left out.
    """
    _check_finite("start_s", start_s)
    _check_finite("end_s", end_s)
    _check_finite("sample_rate_hz", sample_rate_hz)
    start_s, end_s, sample_rate_hz = float(start_s), float(end_s), float(sample_rate_hz)
    if sample_rate_hz <= 0:
        raise AnalysisError(f"Invalid value for the 'sample_rate_hz' parameter: expected a "
                            f"positive rate in Hz, but got {sample_rate_hz!r}.")
    if not end_s > start_s:
        raise AnalysisError(f"Invalid value for the 'end_s' parameter: the level must end after "
                            f"it starts (start_s = {start_s!r}), but got end_s = {end_s!r}.")
    n = int(np.ceil((end_s - start_s) * sample_rate_hz)) + 1
    k = np.arange(n)
    grid = start_s + k / sample_rate_hz
    return grid[grid < end_s - _END_EPS_S]


def level_metrics(t_s: np.ndarray, force_n: np.ndarray, start_s: float, end_s: float,
                  target_n: float, tolerance_n: float,
                  sample_rate_hz: float = 100.0) -> dict[str, Any]:
    """Settling time, transient SSE and regulated force of one force level.

    Parameters
    ----------
    t_s : ndarray, shape (n_samples,)
        Sample times of the force trace on the session clock, in seconds, strictly increasing.
        The trace must cover ``[start_s, last grid time]``; nothing is extrapolated.
    force_n : ndarray, shape (n_samples,)
        Force magnitude ``|f|`` of the tracked finger in newtons (see :func:`force_magnitude`).
    start_s, end_s : float
        Level change and end of the level (next level change or release), in seconds.
    target_n : float
        Target force of the level in newtons.
    tolerance_n : float
        Half-width of the tolerance band in newtons, > 0. The band
        ``[target_n - tolerance_n, target_n + tolerance_n]`` includes its edges.
    sample_rate_hz : float, default 100.0
        Rate of the grid onto which ``|f|`` is linearly interpolated, in Hz. The SSE is a sum
        over grid samples, so it scales with this rate; settling times are multiples of
        ``1 / sample_rate_hz``.

    Returns
    -------
    dict
        ``settled`` : bool
            True when the last grid sample of the level is inside the band.
        ``settling_time_s`` : float or None
            Time of the first grid sample after the last grid sample outside the band, minus
            ``start_s`` (``k / sample_rate_hz``); 0.0 when no grid sample is outside; None when
            the level never settles.
        ``sse_n2`` : float
            Sum over the transient grid samples (from ``start_s`` up to, not including, the
            settling moment) of ``(|f| - target_n)^2`` in N^2; 0.0 when the level is inside the
            band from its start. For a level that never settles the transient is the whole
            level, so this is the SSE over every grid sample of the level.
        ``mean_force_n``, ``sd_force_n`` : float or None
            Mean and standard deviation (``ddof=0``: the settled samples are the whole settled
            part, not a sample of it) of ``|f|`` over the settled part (settling moment to the
            end of the level), in newtons; None when the level never settles.
        ``n_samples`` : int
            Number of grid samples in the level.

    Raises
    ------
    AnalysisError
        Mismatched or unsorted inputs, non-finite values, a non-positive tolerance or rate, a
        level that does not end after it starts, or a trace that does not cover the level.

    Examples
    --------
    >>> t = np.arange(0, 10, 0.01)
    >>> f = np.where(t < 3.0, 0.0, 0.2)
    >>> m = level_metrics(t, f, 0.0, 10.0, target_n=0.2, tolerance_n=0.03)
    >>> m["settled"], round(m["settling_time_s"], 2), round(m["sse_n2"], 4)
    (True, 3.0, 12.0)
    """
    t = np.asarray(t_s, dtype=np.float64)
    f = np.asarray(force_n, dtype=np.float64)
    if t.ndim != 1:
        raise AnalysisError(f"Invalid value for the 't_s' parameter: expected a 1-D array of "
                            f"times, but got shape {t.shape}.")
    if f.ndim != 1:
        raise AnalysisError(f"Invalid value for the 'force_n' parameter: expected a 1-D array of "
                            f"force magnitudes, but got shape {f.shape}.")
    if len(t) != len(f):
        raise AnalysisError(f"Invalid value for the 'force_n' parameter: expected as many samples "
                            f"as 't_s' ({len(t)}), but got {len(f)}.")
    if len(t) < 2:
        raise AnalysisError(f"Invalid value for the 't_s' parameter: expected at least 2 samples "
                            f"to interpolate, but got {len(t)}.")
    if not np.all(np.isfinite(t)):
        raise AnalysisError("Invalid value for the 't_s' parameter: expected finite times, but "
                            f"got {int(np.sum(~np.isfinite(t)))} non-finite value(s).")
    if not np.all(np.isfinite(f)):
        raise AnalysisError("Invalid value for the 'force_n' parameter: expected finite forces, "
                            f"but got {int(np.sum(~np.isfinite(f)))} non-finite value(s).")
    dt = np.diff(t)
    if np.any(dt <= 0):
        i = int(np.argmax(dt <= 0))
        raise AnalysisError(f"Invalid value for the 't_s' parameter: expected strictly increasing "
                            f"times, but t_s[{i}] = {float(t[i])!r} is followed by t_s[{i + 1}] = "
                            f"{float(t[i + 1])!r}.")
    _check_finite("target_n", target_n)
    _check_finite("tolerance_n", tolerance_n)
    target_n, tolerance_n = float(target_n), float(tolerance_n)
    if tolerance_n <= 0:
        raise AnalysisError(f"Invalid value for the 'tolerance_n' parameter: expected a positive "
                            f"band half-width in N, but got {tolerance_n!r}.")
    grid = level_grid(start_s, end_s, sample_rate_hz)
    if t[0] > grid[0] + _COVER_EPS_S or t[-1] < grid[-1] - _COVER_EPS_S:
        raise AnalysisError(f"The force trace ({float(t[0])!r} to {float(t[-1])!r} s) does not "
                            f"cover the level from start_s = {float(start_s)!r} to "
                            f"{float(grid[-1])!r} s (last grid time before end_s = "
                            f"{float(end_s)!r}); values outside the trace are not extrapolated.")
    fg = np.interp(grid, t, f)
    lo, hi = target_n - tolerance_n, target_n + tolerance_n
    outside = np.flatnonzero((fg < lo) | (fg > hi))
    n = len(grid)
    if len(outside) == 0:
        settle = 0
    elif outside[-1] == n - 1:
        settle = None
    else:
        settle = int(outside[-1]) + 1
    err2 = (fg - target_n) ** 2
    if settle is None:
        logger.debug("level %s N from %s s never settled", target_n, start_s)
        return {"settled": False, "settling_time_s": None, "sse_n2": float(np.sum(err2)),
                "mean_force_n": None, "sd_force_n": None, "n_samples": n}
    held = fg[settle:]
    return {"settled": True, "settling_time_s": settle / sample_rate_hz,
            "sse_n2": float(np.sum(err2[:settle])), "mean_force_n": float(np.mean(held)),
            "sd_force_n": float(np.std(held)), "n_samples": n}


def _check_finite(name: str, value: float) -> None:
    try:
        value = float(value)
        ok = bool(np.isfinite(value))
    except (TypeError, ValueError):
        ok = False
    if not ok:
        raise AnalysisError(f"Invalid value for the {name!r} parameter: expected a finite "
                            f"number, but got {value!r}.")
