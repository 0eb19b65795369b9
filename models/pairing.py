"""Pair the EMG RMS with the FSR force at the FSR rate (paper 000).

The force estimator of the soft-glove study is trained on pairs sampled at the 2 Hz rate of the
glove's FSRs: for each FSR sample, the RMS of each of the 8 EMG channels (200 Hz Myo) over the
100 EMG samples (0.5 s) that end at the FSR timestamp, and the total fingertip force
``F_FSR = F_thumb + F_index + F_middle`` (paper eq. 2). 500 s of calibration give about 1000
pairs (900 to train, 100 to hold out).

Window
------
The window of an FSR sample at time ``t`` ends at the *last EMG sample with timestamp <= t*
(an EMG sample stamped exactly ``t`` is included, one stamped later is not: the pair never
uses EMG from after the force reading) and holds that sample and the ``window - 1`` before it,
so it is the value :class:`handlab.models.signal.StreamingRMS` shows at that moment once it has seen
``window`` samples. FSR samples with fewer than ``window`` EMG samples at or before them
(at the start of the recording) are dropped, so every pair has a complete window.

With ``max_lag_s`` the pairs whose newest EMG sample is more than ``max_lag_s`` older than the
FSR sample are dropped too (the EMG stream stopped before the FSR stream, or a Bluetooth gap).
There is no such check by default; ``max_lag_s = 2 / emg_rate_hz`` allows one lost sample.

Numerics
--------
The window sums of squares come from one cumulative sum per channel,
``S[i] = sum_{j <= i} x_j^2``, as ``S[i] - S[i - window]``: O(n) work for any number of pairs.
The rounding error of such a difference grows with the running total, about
``eps * sqrt(i) * S[i]``; for 500 s at 200 Hz with stationary EMG that is ~1e-11 of the window
sum, and the difference is clipped at 0 so the square root is always defined. Non-finite EMG
samples would poison every later sum and are refused.
"""

from __future__ import annotations

import logging
import math
from typing import Any

import numpy as np

from .checks import check_int
from .errors import ModelError

__all__ = ["pair_emg_fsr"]

logger = logging.getLogger(__name__)


def _check_times(name: str, t: Any) -> np.ndarray:
    arr = np.asarray(t, dtype=np.float64)
    if arr.ndim != 1:
        raise ModelError(f"{name} must have shape (n_samples,), got shape {arr.shape}")
    bad = np.flatnonzero(~np.isfinite(arr))
    if bad.size:
        raise ModelError(f"{name} must be finite; {name}[{bad[0]}] = {float(arr[bad[0]])!r}")
    back = np.flatnonzero(np.diff(arr) < 0)
    if back.size:
        i = int(back[0])
        raise ModelError(
            f"{name} must be sorted in time (non-decreasing); {name}[{i + 1}] = "
            f"{float(arr[i + 1])!r} s comes after {name}[{i}] = {float(arr[i])!r} s"
        )
    return arr


def _check_values(name: str, x: Any, n: int, t_name: str, ndims: tuple[int, ...]) -> np.ndarray:
    arr = np.asarray(x, dtype=np.float64)
    shapes = " or ".join(("(n_samples,)", "(n_samples, n_channels)")[d - 1] for d in ndims)
    if arr.ndim not in ndims or arr.shape[0] != n or (arr.ndim == 2 and arr.shape[1] < 1):
        raise ModelError(
            f"{name} must have shape {shapes} with n_samples = len({t_name}) = {n}, got "
            f"shape {arr.shape}"
        )
    bad = np.argwhere(~np.isfinite(arr))
    if bad.size:
        where = ", ".join(str(int(i)) for i in bad[0])
        raise ModelError(
            f"{name} must be finite; {name}[{where}] = {float(arr[tuple(bad[0])])!r}"
        )
    return arr


def pair_emg_fsr(
    emg_t_s: Any,
    emg: Any,
    fsr_t_s: Any,
    fsr: Any,
    window: int = 100,
    *,
    max_lag_s: float | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """EMG RMS over the window ending at each FSR sample, paired with the total FSR force.

    Parameters
    ----------
    emg_t_s : array_like, shape (n,)
        EMG timestamps, s, finite, non-decreasing (same clock as ``fsr_t_s``).
    emg : array_like, shape (n, n_channels)
        EMG samples (8 channels for the Myo), any unit, finite; raw or filtered, the RMS is
        taken here.
    fsr_t_s : array_like, shape (m,)
        FSR timestamps, s, finite, non-decreasing.
    fsr : array_like, shape (m, k) or (m,)
        FSR forces, N: one column per finger (summed: thumb + index + middle) or the total.
    window : int, default=100
        RMS window, EMG samples, >= 1 (100 = 0.5 s at 200 Hz, the paper's).
    max_lag_s : float or None, default=None
        If given (>= 0), also drop FSR samples whose newest EMG sample is more than
        ``max_lag_s`` seconds older than they are.

    Returns
    -------
    X : ndarray, shape (m', n_channels)
        RMS of each channel over the ``window`` EMG samples ending at the FSR time, unit of
        ``emg``.
    y : ndarray, shape (m',)
        Total FSR force, N.
    t : ndarray, shape (m',)
        Timestamps of the kept FSR samples, s.

    Raises
    ------
    ModelError
        For unsorted or non-finite timestamps, non-finite values, shapes that do not match,
        or a bad ``window`` / ``max_lag_s``.

    Notes
    -----
    ``m' <= m``: the FSR samples that come before the ``window``-th EMG sample (and, with
    ``max_lag_s``, those too far from the newest EMG sample) are dropped; the count of each
    is logged at INFO level. ``X[j]`` equals ``rms_offline(emg, window)[i_j]`` (to rounding)
    with ``i_j`` the index of the last EMG sample at or before ``t[j]``.

    Examples
    --------
    >>> emg_t = np.arange(1000) / 200.0                      # 5 s of EMG at 200 Hz
    >>> emg = np.ones((1000, 8))
    >>> fsr_t = np.arange(10) / 2.0                          # FSR at 2 Hz
    >>> fsr = np.full((10, 3), [2.0, 1.0, 1.0])             # thumb, index, middle, N
    >>> X, y, t = pair_emg_fsr(emg_t, emg, fsr_t, fsr, window=100)
    >>> X.shape, float(y[0]), t[:2].tolist()                 # t = 0 s has 1 EMG sample: dropped
    ((9, 8), 4.0, [0.5, 1.0])
    """
    w = check_int("window", window, minimum=1)
    lag = None
    if max_lag_s is not None:
        if isinstance(max_lag_s, bool) or not isinstance(max_lag_s, (int, float, np.floating)) \
                or not math.isfinite(float(max_lag_s)) or float(max_lag_s) < 0:
            raise ModelError(f"max_lag_s must be None or a finite number >= 0 s, got {max_lag_s!r}")
        lag = float(max_lag_s)
    te = _check_times("emg_t_s", emg_t_s)
    x = _check_values("emg", emg, te.shape[0], "emg_t_s", (2,))
    tf = _check_times("fsr_t_s", fsr_t_s)
    f = _check_values("fsr", fsr, tf.shape[0], "fsr_t_s", (1, 2))
    force = f.sum(axis=1) if f.ndim == 2 else f

    last = np.searchsorted(te, tf, side="right") - 1  # last EMG index with time <= FSR time
    keep = last >= w - 1
    n_early = int(np.count_nonzero(~keep))
    n_stale = 0
    if lag is not None:
        fresh = np.zeros_like(keep)
        fresh[keep] = tf[keep] - te[last[keep]] <= lag
        n_stale = int(np.count_nonzero(keep & ~fresh))
        keep = fresh
    if n_early or n_stale:
        logger.info(
            "pair_emg_fsr: %d of %d FSR samples kept (%d before the first complete %d-sample "
            "EMG window, %d more than max_lag_s=%r after the newest EMG sample)",
            int(np.count_nonzero(keep)), tf.shape[0], n_early, w, n_stale, max_lag_s,
        )
    ends = last[keep]
    n_ch = x.shape[1]
    csum = np.zeros((x.shape[0] + 1, n_ch))
    np.cumsum(x * x, axis=0, out=csum[1:])
    sums = csum[ends + 1] - csum[ends + 1 - w]
    np.maximum(sums, 0.0, out=sums)
    rms = np.sqrt(sums / w)
    return rms, force[keep].copy(), tf[keep].copy()
