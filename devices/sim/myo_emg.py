"""Myo-like EMG for the simulated worlds: 8 channels at 200 Hz, int8 counts.

Each channel is a unit-variance band-limited noise carrier (20 Hz to 0.45 of the rate, at
most 90 Hz) scaled by that channel's level (int8 units) and quantised to the armband's
[-128, 127] range. The carrier is generated in chunks with carried filter state, so the stream
is reproducible from the world's random generator and costs constant work per sample.
"""

from __future__ import annotations

import functools
import math

import numpy as np
from scipy import signal

__all__ = ["MyoEmgStream"]

_CHUNK = 4096
_TIMES = 16384
_multiply, _rint = np.multiply, np.rint
try:  # the clip ufunc itself: np.clip is a Python wrapper around it
    from numpy._core.umath import clip as _clip
except ImportError:  # pragma: no cover - numpy 1.26
    from numpy.core.umath import clip as _clip
_INT8_MIN, _INT8_MAX = np.array(-128.0), np.array(127.0)   # 0-d: no conversion per call


@functools.lru_cache(maxsize=16)
def _carrier_filter(rate_hz: float) -> tuple[np.ndarray, float]:
    """The carrier's band-pass (second-order sections; each stream takes a copy) and the gain
    that gives it unit variance on white noise, designed once per rate: every world of a
    session has the same."""
    hi = min(90.0, 0.45 * rate_hz)
    band = signal.butter(4, [20.0, hi], btype="bandpass", fs=rate_hz, output="sos")
    _, h = signal.sosfreqz(band, worN=2048, fs=rate_hz)
    return band, 1.0 / math.sqrt(float(np.mean(np.abs(h) ** 2)))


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
        band, self._gain = _carrier_filter(self.rate_hz)
        self._band = band.copy()
        self._zi = np.zeros((self._band.shape[0], 2, n_channels))
        self._carrier = np.empty((0, n_channels))
        self._pos = 0
        # emitted, not yet drained samples: one array per emit, _n samples in all; drained rows
        # are stamped from _times, the timestamps of the next _TIMES samples computed at once
        self._blocks: list[np.ndarray] = []
        self._level = np.empty((0, n_channels))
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

    def emit(self, level: np.ndarray | list[float], n: int) -> None:
        """Append ``n`` samples with per-channel amplitude ``level`` (int8 units, (n_channels,))."""
        p = self._pos
        if p + n > len(self._carrier):
            self._refill()
            p = 0
        # round(carrier * level) clipped to the int8 range, into the block the drain hands
        # out. This runs once per world step, so: the ufuncs themselves, the level copied into
        # an (n, n_channels) buffer first (a multiplication of equal shapes costs half of a
        # broadcast one), 0-d array bounds
        lv = self._level
        if len(lv) != n:
            lv = self._level = np.empty((n, self.n_channels))
        lv[...] = level
        block = _multiply(self._carrier[p:p + n], lv)
        self._pos = p + n
        _rint(block, out=block)
        _clip(block, _INT8_MIN, _INT8_MAX, out=block)
        if n:
            self._blocks.append(block)
            self._n += n

    def drain(self) -> tuple[np.ndarray, np.ndarray]:
        """Every sample emitted since the last drain, ``(data (n, n_channels), t_s (n,))``.

        Sample ``k`` (0-based, since the stream began) is stamped ``origin_s + (k + 1) /
        rate_hz``.
        """
        n = self._n
        if not n:
            return np.empty((0, self.n_channels)), np.empty(0)
        blocks = self._blocks
        data = blocks[0] if len(blocks) == 1 else np.concatenate(blocks)
        self._blocks = []
        self._n = 0
        k0 = self._drained
        self._drained = k0 + n
        i = k0 - self._times_k0
        if i + n > len(self._times):    # the timestamps of the next _TIMES samples at once
            self._times_k0 = k0
            self._times = self.origin_s + (k0 + np.arange(1, max(n, _TIMES) + 1)) / self.rate_hz
            i = 0
        return data, self._times[i:i + n]
