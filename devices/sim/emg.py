"""Surface-EMG synthesis from muscle activations.

Each muscle drives a unit-variance band-limited noise carrier (20-450 Hz, or up to 0.9 of
Nyquist); the electrode channels see the muscles through a crosstalk matrix, plus 50 Hz mains
interference, electrode noise and a slow motion artefact. Carriers and additive noise are
generated in chunks with carried filter state, so a session of any length costs constant work
per sample and is reproducible from the seed.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from scipy import signal

from handlab.models.compiled import KERNELS as _KERNELS

__all__ = ["EmgSynth"]

_mix_basis = _KERNELS.mix_basis if _KERNELS is not None else None

_CHUNK = 8192


class EmgSynth:
    """Generate EMG blocks at ``rate_hz``.

    Parameters
    ----------
    rate_hz : float
        Sampling rate.
    crosstalk : ndarray, shape (n_channels, n_muscles)
        Channel gains per muscle; the channel's amplitude at full activation (V RMS).
    rng : numpy.random.Generator
    mains_v : ndarray, shape (n_channels,)
        Amplitude of the 50 Hz interference (V).
    noise_v : float
        Electrode/amplifier noise (V RMS).
    artefact_v : float
        Amplitude of the < 3 Hz motion artefact (V RMS).
    mains_hz : float
    band_hz : tuple of float
        Pass band of the carriers.
    """

    def __init__(self, rate_hz: float, crosstalk: np.ndarray, rng: np.random.Generator, *,
                 mains_v: np.ndarray, noise_v: float = 5e-6, artefact_v: float = 2e-5,
                 mains_hz: float = 50.0, band_hz: tuple[float, float] = (20.0, 450.0)) -> None:
        self.rate_hz = float(rate_hz)
        self.crosstalk = np.asarray(crosstalk, dtype=float)
        self.n_channels, self.n_muscles = self.crosstalk.shape
        self._rng = rng
        high = min(band_hz[1], 0.45 * rate_hz)
        self._band = signal.butter(4, [band_hz[0], high], btype="bandpass", fs=rate_hz,
                                   output="sos")
        self._lp = signal.butter(2, 3.0, btype="lowpass", fs=rate_hz, output="sos")
        # steady-state gain normalisation so carriers have unit variance
        self._band_gain = 1.0 / np.sqrt(self._noise_power(self._band))
        self._lp_gain = 1.0 / np.sqrt(self._noise_power(self._lp))
        self._zi_band = np.zeros((self._band.shape[0], 2, self.n_muscles))
        self._zi_lp = np.zeros((self._lp.shape[0], 2, self.n_channels))
        self._mains_v = np.asarray(mains_v, dtype=float)
        self._mains_phase = rng.uniform(0, 2 * np.pi, self.n_channels)
        self._mains_w = 2 * np.pi * mains_hz / rate_hz
        self._noise_v = noise_v
        self._artefact_v = artefact_v
        self._generated = 0  # samples generated into the buffers
        # one basis entry per sample and channel: each muscle's carrier as that channel sees
        # it, then the additive noise; a block of EMG is one product with the weights
        # (activation x gain per muscle, 1 for the noise)
        self._basis = np.empty((0, self.n_channels, self.n_muscles + 1))
        self._weights = np.ones(self.n_muscles + 1)   # activation x gain per muscle, 1: noise
        self._pos = 0
        # warm the filters so the first seconds are stationary
        self._refill(warm=True)

    def _noise_power(self, sos: np.ndarray) -> float:
        _, h = signal.sosfreqz(sos, worN=4096, fs=self.rate_hz)
        return float(np.mean(np.abs(h) ** 2))

    def _refill(self, warm: bool = False) -> None:
        rng = self._rng
        white = rng.standard_normal((_CHUNK, self.n_muscles))
        carrier, self._zi_band = signal.sosfilt(self._band, white, axis=0, zi=self._zi_band)
        carrier *= self._band_gain
        art, self._zi_lp = signal.sosfilt(self._lp, rng.standard_normal((_CHUNK, self.n_channels)),
                                          axis=0, zi=self._zi_lp)
        if warm:
            return
        idx = np.arange(self._generated, self._generated + _CHUNK)
        self._generated += _CHUNK
        mains = self._mains_v * np.sin(self._mains_w * idx[:, None] + self._mains_phase)
        additive = (mains + self._noise_v * rng.standard_normal((_CHUNK, self.n_channels))
                    + self._artefact_v * self._lp_gain * art)
        basis = np.empty((_CHUNK, self.n_channels, self.n_muscles + 1))
        basis[:, :, : self.n_muscles] = carrier[:, None, :] * self.crosstalk[None, :, :]
        basis[:, :, self.n_muscles] = additive
        self._basis = np.concatenate([self._basis[self._pos:], basis])
        self._pos = 0

    def generate(self, act: Sequence[float], n: int, gain: float = 1.0) -> np.ndarray:
        """Return ``n`` samples (n, n_channels) of EMG for muscle activations ``act``.

        Parameters
        ----------
        act : sequence of float, length n_muscles
            Muscle activation (0..1), held over the block (a block is one world step, 10 ms
            at 100 Hz: shorter than the activation dynamics).
        n : int
        gain : float
            Amplitude factor (fatigue raises the EMG amplitude at a given force).
        """
        while self._pos + n > len(self._basis):
            self._refill()
        i = self._pos
        self._pos = i + n
        w = self._weights
        for m, a in enumerate(act):
            w[m] = a * gain
        out = np.empty((n, self.n_channels))
        if _mix_basis is not None:
            _mix_basis(self._basis, i, w, out)     # the sum below, compiled
            return out
        # summed term by term, in order: the same floats whatever BLAS NumPy was built with
        seg = self._basis[i:i + n]
        np.multiply(seg[:, :, 0], w[0], out=out)
        for m in range(1, len(w)):
            out += seg[:, :, m] * w[m]
        return out
