"""Streaming EMG signal chain: IIR filters, RMS/MAV windows, and their offline twins.

Samples travel as float64 blocks of shape ``(n_samples, n_channels)``. Every streaming
object carries its state between blocks, does constant work per sample, and returns the
same numbers (to rounding, ~1e-12 for signals of order 1) as the matching offline function
applied to the whole recording, whatever the block sizes (empty blocks included).

The chain of paper 002 is::

    chain_from_steps([{"kind": "notch", "freq_hz": 50},
                      {"kind": "highpass", "cutoff_hz": 20},
                      {"kind": "rms", "window_s": 0.2}], fs_hz=1000, n_channels=2)

Implementation note
-------------------
``scipy.signal.sosfilt`` costs about 90 us per call in SciPy 1.17 (array-API dispatch and
input validation), far above the per-tick budget. The streaming filter therefore calls
SciPy's compiled in-place kernel ``scipy.signal._sosfilt._sosfilt`` (the one ``sosfilt``
itself calls) after checking once, at import, that it agrees with the public function. If
the private kernel is missing or disagrees, the public ``sosfilt`` is used instead: same
numbers, slower.

A block normally does not go through NumPy at all: ``models/_kernels.c``, a small C extension
built with the package, runs every stage of a chain over the block in one call, with the same
floating-point operations in the same order as the NumPy path (and as SciPy's kernel), so the
two give identical numbers. Where the extension is not built (no C compiler at install time),
or with ``HANDLAB_NO_KERNELS=1`` in the environment (:mod:`handlab.models.compiled`), the NumPy
path runs instead; ``COMPILED`` says which one this process uses.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from types import MappingProxyType
from typing import Any

import numpy as np
from scipy import signal as _sps

from . import compiled as _compiled
from .checks import check_finite, check_int, check_positive, did_you_mean
from .errors import ModelError

__all__ = [
    "design_notch",
    "design_highpass",
    "design_lowpass",
    "design_bandpass",
    "StreamingSOS",
    "StreamingRMS",
    "StreamingMAV",
    "rms_offline",
    "mav_offline",
    "SignalChain",
    "chain_from_steps",
    "STEP_KINDS",
]


# --------------------------------------------------------------------------- validation


def _check_frequency(name: str, freq_hz: Any, fs_hz: float) -> float:
    freq = check_finite(name, freq_hz)
    if not 0.0 < freq < fs_hz / 2.0:
        raise ModelError(
            f"{name} must be in (0, fs_hz/2) = (0, {fs_hz / 2.0:g}) Hz, got {freq_hz!r}"
        )
    return freq


def _check_block(block: Any, n_channels: int, name: str = "block") -> np.ndarray:
    """Return ``block`` as a float64 array of shape (n, n_channels) or raise."""
    x = np.asarray(block, dtype=np.float64)
    if x.ndim != 2 or x.shape[1] != n_channels:
        raise ModelError(
            f"{name} must have shape (n_samples, {n_channels}), got shape {x.shape}"
        )
    return x


# --------------------------------------------------------------------------- design


def design_notch(freq_hz: float, fs_hz: float, quality: float = 30.0) -> np.ndarray:
    """Design a second-order IIR notch (``scipy.signal.iirnotch``) as one SOS section.

    Parameters
    ----------
    freq_hz : float
        Frequency to remove, Hz, in (0, fs_hz/2).
    fs_hz : float
        Sampling rate, Hz, > 0.
    quality : float
        Quality factor Q = freq / -3 dB bandwidth, > 0.

    Returns
    -------
    sos : ndarray, shape (1, 6)
        ``[b0, b1, b2, 1, a1, a2]``.
    """
    fs = check_positive("fs_hz", fs_hz)
    freq = _check_frequency("freq_hz", freq_hz, fs)
    q = check_positive("quality", quality)
    b, a = _sps.iirnotch(freq, q, fs=fs)
    return np.ascontiguousarray(np.concatenate([b / a[0], a / a[0]])[None, :])


def _design_butter(btype: str, wn: float | list[float], fs: float, order: int) -> np.ndarray:
    sos = _sps.butter(order, wn, btype=btype, fs=fs, output="sos")
    return np.ascontiguousarray(sos, dtype=np.float64)


def design_highpass(cutoff_hz: float, fs_hz: float, order: int = 4) -> np.ndarray:
    """Design a Butterworth high-pass filter.

    Parameters
    ----------
    cutoff_hz : float
        -3 dB cutoff, Hz, in (0, fs_hz/2).
    fs_hz : float
        Sampling rate, Hz, > 0.
    order : int
        Filter order, >= 1.

    Returns
    -------
    sos : ndarray, shape (ceil(order / 2), 6)
    """
    fs = check_positive("fs_hz", fs_hz)
    cutoff = _check_frequency("cutoff_hz", cutoff_hz, fs)
    n = check_int("order", order, minimum=1)
    return _design_butter("highpass", cutoff, fs, n)


def design_lowpass(cutoff_hz: float, fs_hz: float, order: int = 4) -> np.ndarray:
    """Design a Butterworth low-pass filter.

    Parameters
    ----------
    cutoff_hz : float
        -3 dB cutoff, Hz, in (0, fs_hz/2).
    fs_hz : float
        Sampling rate, Hz, > 0.
    order : int
        Filter order, >= 1.

    Returns
    -------
    sos : ndarray, shape (ceil(order / 2), 6)
    """
    fs = check_positive("fs_hz", fs_hz)
    cutoff = _check_frequency("cutoff_hz", cutoff_hz, fs)
    n = check_int("order", order, minimum=1)
    return _design_butter("lowpass", cutoff, fs, n)


def design_bandpass(low_hz: float, high_hz: float, fs_hz: float, order: int = 4) -> np.ndarray:
    """Design a Butterworth band-pass filter.

    Parameters
    ----------
    low_hz, high_hz : float
        -3 dB band edges, Hz, with 0 < low_hz < high_hz < fs_hz/2.
    fs_hz : float
        Sampling rate, Hz, > 0.
    order : int
        Order of the low-pass prototype, >= 1 (the band-pass filter has order
        ``2 * order``, as in ``scipy.signal.butter``).

    Returns
    -------
    sos : ndarray, shape (order, 6)
    """
    fs = check_positive("fs_hz", fs_hz)
    low = _check_frequency("low_hz", low_hz, fs)
    high = _check_frequency("high_hz", high_hz, fs)
    if not low < high:
        raise ModelError(f"low_hz must be < high_hz, got low_hz={low_hz!r}, high_hz={high_hz!r}")
    n = check_int("order", order, minimum=1)
    return _design_butter("bandpass", [low, high], fs, n)


def _check_sos(sos: Any) -> np.ndarray:
    arr = np.asarray(sos, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != 6 or arr.shape[0] < 1:
        raise ModelError(f"sos must have shape (n_sections, 6), got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ModelError("sos must contain only finite coefficients")
    if not np.all(arr[:, 3] == 1.0):
        raise ModelError(f"sos[:, 3] (a0 of every section) must be 1, got {arr[:, 3].tolist()}")
    return np.ascontiguousarray(arr)


# --------------------------------------------------------------------------- compiled kernel

# Stage codes of handlab.models._kernels.chain_inplace (see models/_kernels.c).
_ST_SOS, _ST_RMS, _ST_MAV, _ST_ABS, _ST_SCALE = range(5)


_chain_kernel: Callable[[np.ndarray, tuple[Any, ...]], None] | None = (
    _compiled.KERNELS.chain_inplace if _compiled.KERNELS is not None else None)

def _process_stage(stage: Any, x: np.ndarray) -> np.ndarray:
    """One streaming stage (:class:`StreamingSOS`, :class:`StreamingRMS`, :class:`StreamingMAV`)
    on a checked block: through the compiled kernel, else its NumPy path."""
    if x.shape[0] == 0:
        return np.empty((0, stage._n_channels))
    if _chain_kernel is None:
        return stage._process_numpy(x)
    y = x.copy()
    _chain_kernel(y, stage._program)
    return y


#: True when blocks run through the compiled kernel (``models/_kernels.c``), False when they
#: run through the NumPy path below (same numbers, several times slower per block).
COMPILED = _chain_kernel is not None


# --------------------------------------------------------------------------- IIR kernel

_Kernel = Callable[[np.ndarray, np.ndarray, np.ndarray], None]


def _public_sosfilt_inplace(sos: np.ndarray, x_cf: np.ndarray, zi_cf: np.ndarray) -> None:
    """Filter ``x_cf`` (n_channels, n) in place; state ``zi_cf`` (n_channels, n_sections, 2)."""
    y, zf = _sps.sosfilt(sos, x_cf, axis=-1, zi=zi_cf.transpose(1, 0, 2))
    x_cf[...] = y
    zi_cf[...] = zf.transpose(1, 0, 2)


def _select_kernel() -> _Kernel:
    """Return SciPy's private in-place kernel if it matches the public sosfilt, else the latter."""
    try:
        from scipy.signal._sosfilt import _sosfilt as private
    except ImportError:  # pragma: no cover - depends on the SciPy build
        return _public_sosfilt_inplace
    sos = np.array([[0.2, 0.3, 0.1, 1.0, -0.5, 0.25], [1.0, -2.0, 1.0, 1.0, -1.8, 0.81]])
    x0 = np.sin(0.37 * np.arange(40.0)).reshape(2, 20)
    zi0 = np.linspace(-0.2, 0.3, 8).reshape(2, 2, 2)
    try:
        x1, zi1 = x0.copy(), zi0.copy()
        private(sos, x1, zi1)
        x2, zi2 = x0.copy(), zi0.copy()
        _public_sosfilt_inplace(sos, x2, zi2)
    except Exception:  # pragma: no cover - private signature changed; fall back quietly
        return _public_sosfilt_inplace
    if np.allclose(x1, x2, rtol=0, atol=1e-12) and np.allclose(zi1, zi2, rtol=0, atol=1e-12):
        return private
    return _public_sosfilt_inplace  # pragma: no cover


_SOSFILT_KERNEL: _Kernel = _select_kernel()


# --------------------------------------------------------------------------- streaming IIR


class StreamingSOS:
    """Second-order-sections IIR filter applied block by block.

    Equals ``scipy.signal.sosfilt(sos, x, axis=0)`` on the concatenated blocks (zero initial
    state).

    Parameters
    ----------
    sos : array_like, shape (n_sections, 6)
        Filter coefficients, ``a0 = 1`` in every section.
    n_channels : int
        Number of channels (columns of every block), >= 1.
    """

    def __init__(self, sos: np.ndarray, n_channels: int) -> None:
        self._sos = _check_sos(sos)
        self._n_channels = check_int("n_channels", n_channels, minimum=1)
        self._kernel = _SOSFILT_KERNEL
        self.reset()

    @property
    def sos(self) -> np.ndarray:
        """Filter coefficients, shape (n_sections, 6) (a copy)."""
        return self._sos.copy()

    @property
    def n_channels(self) -> int:
        return self._n_channels

    def reset(self) -> None:
        """Return to the zero initial state."""
        if not hasattr(self, "_zi"):   # one state array for life: the kernel program holds it
            self._zi = np.zeros((self._n_channels, self._sos.shape[0], 2))
            self._program = ((_ST_SOS, self._sos, self._zi),)
        self._zi.fill(0.0)
        self._last = np.zeros(self._n_channels)

    def process(self, block: np.ndarray) -> np.ndarray:
        """Filter one block.

        Parameters
        ----------
        block : array_like, shape (n_samples, n_channels)
            May be empty (n_samples = 0).

        Returns
        -------
        ndarray, shape (n_samples, n_channels), float64
        """
        y = self._process_unchecked(_check_block(block, self._n_channels))
        if y.shape[0]:
            self._last = y[-1].copy()
        return y

    def latest(self) -> np.ndarray:
        """Last output of :meth:`process`, shape (n_channels,) (zeros before the first sample)."""
        return self._last.copy()

    def _process_unchecked(self, x: np.ndarray) -> np.ndarray:
        return _process_stage(self, x)

    def _process_numpy(self, x: np.ndarray) -> np.ndarray:
        y = x.T.copy()  # (n_channels, n), C order, float64 (checked), filtered in place
        self._kernel(self._sos, y, self._zi)
        return y.T.copy()  # back to (n, n_channels) in C order: cheaper downstream

    def _offline(self, x: np.ndarray) -> np.ndarray:
        if x.shape[0] == 0:  # sosfilt cannot reshape an empty signal
            return np.zeros(x.shape)
        return _sps.sosfilt(self._sos, x, axis=0)


# --------------------------------------------------------------------------- windows


def _check_window_input(x: Any, window: Any) -> tuple[np.ndarray, int]:
    arr = np.asarray(x, dtype=np.float64)
    if arr.ndim != 2:
        raise ModelError(f"x must have shape (n_samples, n_channels), got shape {arr.shape}")
    return arr, check_int("window", window, minimum=1)


def _window_sum_offline(v: np.ndarray, window: int) -> np.ndarray:
    """Causal sum over the last ``window`` rows, zeros before the start; shape of ``v``."""
    if v.shape[0] == 0:
        return np.zeros(v.shape)
    return _sps.lfilter(np.ones(window), [1.0], v, axis=0)


def rms_offline(x: np.ndarray, window: int) -> np.ndarray:
    """Causal moving RMS over the last ``window`` samples (earlier samples count as zero).

    ``y[i, c] = sqrt(sum(x[i-window+1 : i+1, c]**2) / window)`` with ``x[j] = 0`` for j < 0,
    i.e. ``sqrt(convolve(x**2, ones(window))[:n] / window)`` per channel.

    Parameters
    ----------
    x : array_like, shape (n_samples, n_channels)
        Signal, any unit.
    window : int
        Window length in samples, >= 1.

    Returns
    -------
    ndarray, shape (n_samples, n_channels)
        Same unit as ``x``.
    """
    arr, w = _check_window_input(x, window)
    return np.sqrt(np.maximum(_window_sum_offline(arr * arr, w), 0.0) / w)


def mav_offline(x: np.ndarray, window: int) -> np.ndarray:
    """Causal moving mean absolute value over the last ``window`` samples (zeros before start).

    Parameters
    ----------
    x : array_like, shape (n_samples, n_channels)
    window : int
        Window length in samples, >= 1.

    Returns
    -------
    ndarray, shape (n_samples, n_channels)
    """
    arr, w = _check_window_input(x, window)
    return _window_sum_offline(np.abs(arr), w) / w


class _StreamingWindow:
    """Causal moving sum of ``_transform(x)`` (non-negative) over ``window`` samples.

    State: a ring buffer holding, for the last ``window`` samples, the cumulative sum ``C``
    of the transformed signal, so that the window sum at sample i is ``C[i] - C[i - window]``.
    A block is processed in chunks that never wrap around the ring, each a few vectorised
    operations (a block shorter than the rest of the ring is one chunk: the fast path).

    Numerics: the transformed values are >= 0, and floating-point addition of a
    non-negative number never decreases a sum, so ``C`` is non-decreasing even after
    rounding and every window sum is >= 0 (no square root of -1e-17), and exactly 0 once
    the window holds only zeros. Whenever the ring wraps, the newest ``C`` is subtracted
    from the whole ring (which keeps it ordered), so ``C`` never grows beyond about two
    windows' worth and no rounding accumulates over a long recording: O(window) work every
    ``window`` samples, i.e. constant work per sample.
    """

    def __init__(self, window: int, n_channels: int) -> None:
        self._window = check_int("window", window, minimum=1)
        self._n_channels = check_int("n_channels", n_channels, minimum=1)
        # 0-d arrays: multiplying by them is cheaper than by Python floats (~0.5 us/op)
        self._inv_window = np.array(1.0 / self._window)
        self._inv_sqrt_window = np.array(1.0 / np.sqrt(self._window))
        self.reset()

    @property
    def window(self) -> int:
        """Window length, samples."""
        return self._window

    @property
    def n_channels(self) -> int:
        return self._n_channels

    def reset(self) -> None:
        """Forget all samples (the window is full of zeros again)."""
        if not hasattr(self, "_ring"):   # one set of state arrays for life: the kernel
            self._ring = np.zeros((self._window, self._n_channels))  # cumulative sums C
            self._c_last = np.zeros(self._n_channels)  # C at the newest sample
            # ring index of the oldest sample, next to be overwritten
            self._pos_cell = np.zeros(1, dtype=np.int64)
            self._program = ((self._kernel_code, self._ring, self._c_last, self._pos_cell,
                              float(self._kernel_scale)),)
        self._ring.fill(0.0)
        self._c_last.fill(0.0)
        self._pos_cell[0] = 0
        self._last = np.zeros(self._n_channels)

    @property
    def _pos(self) -> int:
        return int(self._pos_cell[0])

    def process(self, block: np.ndarray) -> np.ndarray:
        """Process one block.

        Parameters
        ----------
        block : array_like, shape (n_samples, n_channels)
            May be empty.

        Returns
        -------
        ndarray, shape (n_samples, n_channels)
            One output per input sample.
        """
        y = self._process_unchecked(_check_block(block, self._n_channels))
        if y.shape[0]:
            self._last = y[-1].copy()
        return y

    def latest(self) -> np.ndarray:
        """Last output of :meth:`process`, shape (n_channels,) (zeros before the first sample)."""
        return self._last.copy()

    # subclass hooks -------------------------------------------------------------------
    def _transform(self, x: np.ndarray) -> np.ndarray:  # pragma: no cover - abstract
        """Non-negative per-sample values to sum, in a new array."""
        raise NotImplementedError

    def _finish(self, sums: np.ndarray) -> np.ndarray:  # pragma: no cover - abstract
        """Turn window sums (>= 0) into outputs, in place."""
        raise NotImplementedError

    # -----------------------------------------------------------------------------------
    def _process_unchecked(self, x: np.ndarray) -> np.ndarray:
        return _process_stage(self, x)

    def _process_numpy(self, x: np.ndarray) -> np.ndarray:
        n = x.shape[0]
        c = self._transform(x)  # becomes the cumulative sums, in place
        w, ring, pos = self._window, self._ring, self._pos
        if n < w - pos:  # fast path: one chunk, no wrap
            c[0] += self._c_last
            np.add.accumulate(c, axis=0, out=c)
            out = c - ring[pos : pos + n]
            ring[pos : pos + n] = c
            self._pos_cell[0] = pos + n
            self._c_last[...] = c[-1]
            return self._finish(out)
        out = np.empty_like(c)
        start = 0
        while start < n:
            m = min(w - pos, n - start)
            chunk = c[start : start + m]
            chunk[0] += self._c_last
            np.add.accumulate(chunk, axis=0, out=chunk)
            np.subtract(chunk, ring[pos : pos + m], out=out[start : start + m])
            ring[pos : pos + m] = chunk
            pos += m
            start += m
            if pos == w:  # wrapped: rebase C on its newest value
                pos = 0
                ring -= chunk[-1]
                self._c_last.fill(0.0)
            else:
                self._c_last[...] = chunk[-1]
        self._pos_cell[0] = pos
        return self._finish(out)

    def _offline(self, x: np.ndarray) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError


class StreamingRMS(_StreamingWindow):
    """Causal moving RMS over the last ``window`` samples, block by block.

    Equals :func:`rms_offline` on the concatenated blocks.

    Parameters
    ----------
    window : int
        Window length, samples, >= 1.
    n_channels : int
        Number of channels, >= 1.
    """

    _kernel_code = 1   # _ST_RMS

    @property
    def _kernel_scale(self) -> float:
        return float(self._inv_sqrt_window)

    def _transform(self, x: np.ndarray) -> np.ndarray:
        return x * x

    def _finish(self, sums: np.ndarray) -> np.ndarray:
        np.sqrt(sums, out=sums)
        np.multiply(sums, self._inv_sqrt_window, out=sums)
        return sums

    def _offline(self, x: np.ndarray) -> np.ndarray:
        return rms_offline(x, self._window)


class StreamingMAV(_StreamingWindow):
    """Causal moving mean absolute value over the last ``window`` samples, block by block.

    Equals :func:`mav_offline` on the concatenated blocks.

    Parameters
    ----------
    window : int
        Window length, samples, >= 1.
    n_channels : int
        Number of channels, >= 1.
    """

    _kernel_code = 2   # _ST_MAV

    @property
    def _kernel_scale(self) -> float:
        return float(self._inv_window)

    def _transform(self, x: np.ndarray) -> np.ndarray:
        return np.abs(x)

    def _finish(self, sums: np.ndarray) -> np.ndarray:
        np.multiply(sums, self._inv_window, out=sums)
        return sums

    def _offline(self, x: np.ndarray) -> np.ndarray:
        return mav_offline(x, self._window)


class _AbsStage:
    def __init__(self, n_channels: int) -> None:
        self._n_channels = n_channels
        self._program = ((_ST_ABS,),)

    def reset(self) -> None:
        pass

    def _process_unchecked(self, x: np.ndarray) -> np.ndarray:
        return np.abs(x)

    _process_numpy = _process_unchecked

    def _offline(self, x: np.ndarray) -> np.ndarray:
        return np.abs(x)


class _ScaleStage:
    def __init__(self, factor: float, n_channels: int) -> None:
        self._factor = factor
        self._n_channels = n_channels
        self._program = ((_ST_SCALE, float(factor)),)

    def reset(self) -> None:
        pass

    def _process_unchecked(self, x: np.ndarray) -> np.ndarray:
        return x * self._factor

    _process_numpy = _process_unchecked

    def _offline(self, x: np.ndarray) -> np.ndarray:
        return x * self._factor


# --------------------------------------------------------------------------- chain

#: Step kinds -> (required parameters, optional parameters with their defaults); read-only.
STEP_KINDS: Mapping[str, tuple[tuple[str, ...], Mapping[str, Any]]] = MappingProxyType({
    "notch": (("freq_hz",), MappingProxyType({"quality": 30.0})),
    "highpass": (("cutoff_hz",), MappingProxyType({"order": 4})),
    "lowpass": (("cutoff_hz",), MappingProxyType({"order": 4})),
    "bandpass": (("low_hz", "high_hz"), MappingProxyType({"order": 4})),
    "rms": ((), MappingProxyType({"window_s": None, "window_samples": None})),
    "mav": ((), MappingProxyType({"window_s": None, "window_samples": None})),
    "abs": ((), MappingProxyType({})),
    "scale": (("factor",), MappingProxyType({})),
})
_IIR_KINDS = ("notch", "highpass", "lowpass", "bandpass")


def _normalise_step(index: int, step: Any) -> tuple[str, dict[str, Any]]:
    """Check one step dict; return its kind and its parameters with defaults filled in."""
    where = f"signal step {index}"
    if not isinstance(step, Mapping):
        raise ModelError(f"{where} must be a dict with a 'kind' key, got {step!r}")
    if "kind" not in step:
        raise ModelError(
            f"{where} has no 'kind' key; expected one of "
            f"{', '.join(repr(k) for k in STEP_KINDS)}, got {dict(step)!r}"
        )
    kind = step["kind"]
    if kind not in STEP_KINDS:
        hint = did_you_mean(kind, STEP_KINDS) if isinstance(kind, str) else ""
        raise ModelError(
            f"unknown signal step kind {kind!r} in {where}; expected one of "
            f"{', '.join(repr(k) for k in STEP_KINDS)}.{hint}"
        )
    required, optional = STEP_KINDS[kind]
    allowed = (*required, *optional)
    params = {k: v for k, v in step.items() if k != "kind"}
    for key in params:
        if key not in allowed:
            expected = ", ".join(repr(a) for a in allowed) if allowed else "no parameters"
            raise ModelError(
                f"{where} ({kind!r}): unknown parameter {key!r}; expected {expected}."
                f"{did_you_mean(key, allowed)}"
            )
    for key in required:
        if key not in params:
            raise ModelError(f"{where} ({kind!r}): missing required parameter {key!r}")
    return kind, {**optional, **params}


def _window_samples(where: str, params: Mapping[str, Any], fs_hz: float) -> int:
    window_s, window_samples = params["window_s"], params["window_samples"]
    if (window_s is None) == (window_samples is None):
        raise ModelError(
            f"{where}: give exactly one of 'window_s' or 'window_samples', got "
            f"window_s={window_s!r}, window_samples={window_samples!r}"
        )
    if window_samples is not None:
        return check_int(f"{where}: window_samples", window_samples, minimum=1)
    seconds = check_positive(f"{where}: window_s", window_s)
    n = int(round(seconds * fs_hz))
    if n < 1:
        raise ModelError(
            f"{where}: window_s={window_s!r} is {n} samples at fs_hz={fs_hz:g}; "
            f"expected at least 1 sample (window_s > {0.5 / fs_hz:g})"
        )
    return n


def _design_step(kind: str, params: Mapping[str, Any], fs_hz: float) -> np.ndarray:
    if kind == "notch":
        return design_notch(params["freq_hz"], fs_hz, params["quality"])
    if kind == "highpass":
        return design_highpass(params["cutoff_hz"], fs_hz, params["order"])
    if kind == "lowpass":
        return design_lowpass(params["cutoff_hz"], fs_hz, params["order"])
    return design_bandpass(params["low_hz"], params["high_hz"], fs_hz, params["order"])


class SignalChain:
    """A sequence of signal steps run block by block, with an offline twin.

    Consecutive IIR steps (notch, highpass, lowpass, bandpass) are merged into one SOS
    cascade, so they cost one filter call per block.

    Parameters
    ----------
    steps : sequence of dict
        Each dict has a ``"kind"`` and that kind's parameters:

        - ``{"kind": "notch", "freq_hz": f, "quality": 30.0}``
        - ``{"kind": "highpass" | "lowpass", "cutoff_hz": f, "order": 4}`` (Butterworth)
        - ``{"kind": "bandpass", "low_hz": f1, "high_hz": f2, "order": 4}`` (Butterworth)
        - ``{"kind": "rms" | "mav", "window_s": t}`` or ``{"kind": ..., "window_samples": n}``;
          ``window_s`` becomes ``round(window_s * fs_hz)`` samples (Python's round, half
          to even; must be >= 1)
        - ``{"kind": "abs"}``, ``{"kind": "scale", "factor": k}``
    fs_hz : float
        Sampling rate of the input, Hz.
    n_channels : int
        Number of channels, >= 1.

    Raises
    ------
    ModelError
        For an unknown kind (with a suggestion), an unknown or missing parameter, or a bad
        value; the message names the step index and kind.

    Notes
    -----
    Before the first sample, :meth:`latest` returns zeros, the output of every step for an
    all-zero past. Non-finite input samples propagate into the filter state until
    :meth:`reset`.
    """

    def __init__(self, steps: Sequence[Mapping[str, Any]], fs_hz: float, n_channels: int) -> None:
        self._fs_hz = check_positive("fs_hz", fs_hz)
        self._n_channels = check_int("n_channels", n_channels, minimum=1)
        if isinstance(steps, (str, bytes, Mapping)) or not isinstance(steps, Sequence):
            raise ModelError(f"steps must be a list of step dicts, got {steps!r}")
        self._steps: list[dict[str, Any]] = []
        stages: list[Any] = []
        pending_sos: list[np.ndarray] = []

        def flush() -> None:
            if pending_sos:
                stages.append(StreamingSOS(np.vstack(pending_sos), self._n_channels))
                pending_sos.clear()

        for index, step in enumerate(steps):
            kind, params = _normalise_step(index, step)
            try:
                if kind in _IIR_KINDS:
                    pending_sos.append(_design_step(kind, params, self._fs_hz))
                else:
                    flush()
                    stage, params = self._make_stage(index, kind, params)
                    stages.append(stage)
            except ModelError as exc:
                msg = str(exc)
                if not msg.startswith("signal step"):
                    msg = f"signal step {index} ({kind!r}): {msg}"
                raise ModelError(msg) from None
            self._steps.append({"kind": kind, **params})
        flush()
        self._stages = tuple(stages)
        self._program = tuple(item for stage in stages for item in stage._program)
        self._last = np.zeros(self._n_channels)

    def _make_stage(
        self, index: int, kind: str, params: dict[str, Any]
    ) -> tuple[Any, dict[str, Any]]:
        """Build the streaming stage of a non-IIR step; return it and its resolved parameters."""
        if kind in ("rms", "mav"):
            window = _window_samples(f"signal step {index} ({kind!r})", params, self._fs_hz)
            cls = StreamingRMS if kind == "rms" else StreamingMAV
            return cls(window, self._n_channels), {"window_samples": window}
        if kind == "abs":
            return _AbsStage(self._n_channels), params
        factor = check_finite("factor", params["factor"])
        return _ScaleStage(factor, self._n_channels), {"factor": factor}

    @property
    def fs_hz(self) -> float:
        return self._fs_hz

    @property
    def n_channels(self) -> int:
        return self._n_channels

    @property
    def steps(self) -> list[dict[str, Any]]:
        """The steps with defaults filled in (windows in samples), a copy."""
        return [dict(s) for s in self._steps]

    def reset(self) -> None:
        """Return every step to its zero initial state."""
        for stage in self._stages:
            stage.reset()
        self._last = np.zeros(self._n_channels)

    def process(self, block: np.ndarray) -> np.ndarray:
        """Run one block through the chain.

        Parameters
        ----------
        block : array_like, shape (n_samples, n_channels)
            Input samples (any unit; volts for raw EMG); may be empty.

        Returns
        -------
        ndarray, shape (n_samples, n_channels), float64
        """
        x = _check_block(block, self._n_channels)
        if x.shape[0] == 0:
            return np.empty((0, self._n_channels))
        if _chain_kernel is not None:   # every stage in one compiled call, in place
            x = x.copy()  # never hand back (or filter) the caller's own array
            _chain_kernel(x, self._program)
            self._last = x[-1].copy()
            return x
        if not self._stages:
            x = x.copy()  # never hand back the caller's own array
        for stage in self._stages:
            x = stage._process_numpy(x)
        self._last = x[-1].copy()
        return x

    def latest(self) -> np.ndarray:
        """Last output sample, shape (n_channels,) (zeros before the first sample)."""
        return self._last.copy()

    def offline(self, x: np.ndarray) -> np.ndarray:
        """Run the chain on a whole recording, non-streaming, from a zero state.

        Does not touch the streaming state.

        Parameters
        ----------
        x : array_like, shape (n_samples, n_channels)

        Returns
        -------
        ndarray, shape (n_samples, n_channels)
        """
        y = _check_block(x, self._n_channels, name="x")
        if not self._stages:
            y = y.copy()
        for stage in self._stages:
            y = stage._offline(y)
        return y


def chain_from_steps(
    steps: Sequence[Mapping[str, Any]], fs_hz: float, n_channels: int
) -> SignalChain:
    """Build a :class:`SignalChain` from step dicts (see :class:`SignalChain`).

    Parameters
    ----------
    steps : sequence of dict
    fs_hz : float
        Sampling rate, Hz.
    n_channels : int

    Returns
    -------
    SignalChain
    """
    return SignalChain(steps, fs_hz, n_channels)


def _benchmark(n_blocks: int = 5000, repeats: int = 7) -> float:
    """Cost in microseconds of ``process`` on a (10, 2) block, paper-002 chain (best of runs)."""
    import timeit

    chain = chain_from_steps(
        [{"kind": "notch", "freq_hz": 50}, {"kind": "highpass", "cutoff_hz": 20},
         {"kind": "rms", "window_s": 0.2}],
        fs_hz=1000.0,
        n_channels=2,
    )
    block = np.sin(np.arange(20.0)).reshape(10, 2)
    runs = timeit.repeat(lambda: chain.process(block), number=n_blocks, repeat=repeats)
    return min(runs) / n_blocks * 1e6


if __name__ == "__main__":
    print(f"SignalChain.process, (10, 2) block, notch+highpass+RMS: {_benchmark():.1f} us/block")
