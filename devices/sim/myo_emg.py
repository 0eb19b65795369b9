"""Myo-like EMG for the simulated worlds: 8 channels at 200 Hz, int8 counts.

Each channel is a unit-variance band-limited noise carrier (20 Hz to 0.45 of the rate, at
most 90 Hz) scaled by that channel's level (int8 units) and quantised to the armband's
[-128, 127] range. The carrier is generated in chunks with carried filter state, so the stream
is reproducible from the world's random generator and costs constant work per sample.
"""

from __future__ import annotations

import math

import numpy as np
from scipy import signal

__all__ = ["MyoEmgStream"]

_CHUNK = 4096
_TIMES = 16384


class MyoEmgStream:
    """Buffers EMG blocks until a driver drains them with session-clock timestamps.

    Parameters
    ----------
    rng : numpy.random.Generator
        The world's generator.
    rate_hz : float
    origin_s : float
        Session time of sample 0 (sample ``k`` is stamped ``origin_s + k / rate_hz``).
    n_channels : int
    """

    def __init__(self, rng: np.random.Generator, rate_hz: float, origin_s: float,
                 n_channels: int = 8) -> None:
        self._rng = rng
        self.rate_hz = float(rate_hz)
        self.origin_s = float(origin_s)
        self.n_channels = n_channels
        hi = min(90.0, 0.45 * rate_hz)
        self._band = signal.butter(4, [20.0, hi], btype="bandpass", fs=rate_hz, output="sos")
        _, h = signal.sosfreqz(self._band, worN=2048, fs=rate_hz)
        self._gain = 1.0 / math.sqrt(float(np.mean(np.abs(h) ** 2)))
        self._zi = np.zeros((self._band.shape[0], 2, n_channels))
        self._carrier = np.empty((0, n_channels))
        self._pos = 0
        # emitted, not yet drained samples: rows [0, _n) of _out; drained rows are stamped from
        # _times, the timestamps of the next _TIMES samples computed at once
        self._out = np.empty((64, n_channels))
        self._n = 0
        self._drained = 0
        self._times = np.empty(0)
        self._times_k0 = 0
        self._refill()

    def _refill(self) -> None:
        white = self._rng.standard_normal((_CHUNK, self.n_channels))
        c, self._zi = signal.sosfilt(self._band, white, axis=0, zi=self._zi)
        self._carrier = np.concatenate([self._carrier[self._pos:], c * self._gain])
        self._pos = 0

    def emit(self, level: np.ndarray, n: int) -> None:
        """Append ``n`` samples with per-channel amplitude ``level`` (int8 units, (n_channels,))."""
        if self._pos + n > len(self._carrier):
            self._refill()
        c = self._carrier[self._pos:self._pos + n]
        self._pos += n
        k = self._n
        if k + n > len(self._out):
            grown = np.empty((max(2 * len(self._out), k + n), self.n_channels))
            grown[:k] = self._out[:k]
            self._out = grown
        dst = self._out[k:k + n]
        # round(c * level) clipped to the int8 range, in place: the ufuncs themselves, not
        # np.clip's Python wrapper (this runs once per world step)
        np.multiply(c, level, out=dst)
        np.rint(dst, out=dst)
        np.minimum(dst, 127.0, out=dst)
        np.maximum(dst, -128.0, out=dst)
        self._n = k + n

    def drain(self) -> tuple[np.ndarray, np.ndarray]:
        """Every sample emitted since the last drain, ``(data (n, n_channels), t_s (n,))``.

        Sample ``k`` (0-based, since the stream began) is stamped ``origin_s + (k + 1) /
        rate_hz``.
        """
        n = self._n
        if not n:
            return np.empty((0, self.n_channels)), np.empty(0)
        data = self._out[:n].copy()
        self._n = 0
        k0 = self._drained
        self._drained = k0 + n
        i = k0 - self._times_k0
        if i + n > len(self._times):    # the timestamps of the next _TIMES samples at once
            self._times_k0 = k0
            self._times = self.origin_s + (k0 + np.arange(1, max(n, _TIMES) + 1)) / self.rate_hz
            i = 0
        return data, self._times[i:i + n]
