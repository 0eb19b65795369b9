"""Tests for models.signal: filter design, streaming == offline, chain building and errors."""

from __future__ import annotations

import re

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import signal as sps

from handlab.models import signal as ms
from handlab.models.errors import ModelError
from handlab.models.signal import (
    SignalChain,
    StreamingMAV,
    StreamingRMS,
    StreamingSOS,
    chain_from_steps,
    design_bandpass,
    design_highpass,
    design_lowpass,
    design_notch,
    mav_offline,
    rms_offline,
)

FS = 1000.0
PAPER_STEPS = [
    {"kind": "notch", "freq_hz": 50},
    {"kind": "highpass", "cutoff_hz": 20},
    {"kind": "rms", "window_s": 0.2},
]
TOL = 1e-9


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(20240611)


def _emg_like(rng: np.random.Generator, n: int, n_channels: int = 2) -> np.ndarray:
    """Unit-scale noise plus 50 Hz hum and a slow drift: signals of order 1."""
    t = np.arange(n) / FS
    x = rng.standard_normal((n, n_channels))
    x += 0.5 * np.sin(2 * np.pi * 50 * t)[:, None] + 0.3 * np.sin(2 * np.pi * 0.7 * t)[:, None]
    return x


def _random_sizes(rng: np.random.Generator, n: int, max_block: int) -> list[int]:
    """Block sizes summing to n, with empty and 1-sample blocks mixed in."""
    sizes: list[int] = []
    total = 0
    while total < n:
        kind = rng.integers(4)
        size = 0 if kind == 0 else 1 if kind == 1 else int(rng.integers(2, max_block + 1))
        size = min(size, n - total)
        sizes.append(size)
        total += size
    sizes.insert(int(rng.integers(len(sizes) + 1)), 0)
    return sizes


def _stream(obj, x: np.ndarray, sizes: list[int]) -> np.ndarray:
    out, start = [], 0
    for size in sizes:
        y = obj.process(x[start : start + size])
        assert y.shape == (size, x.shape[1])
        out.append(y)
        start += size
    assert start == x.shape[0]
    return np.concatenate(out, axis=0)


def _gain_at(sos: np.ndarray, freq_hz: float) -> float:
    _, h = sps.sosfreqz(sos, worN=[freq_hz], fs=FS)
    return float(np.abs(h[0]))


# --------------------------------------------------------------------------- design


def test_notch_removes_its_frequency_and_passes_dc():
    sos = design_notch(50, FS)
    assert sos.shape == (1, 6)
    assert sos[0, 3] == 1.0
    assert _gain_at(sos, 50.0) < 1e-9
    assert _gain_at(sos, 0.0) == pytest.approx(1.0, abs=1e-12)
    # Q = 30: the -3 dB band is 50/30 Hz wide, so 50 +- 0.83 Hz is about 1/sqrt(2)
    assert _gain_at(sos, 50 + 50 / 60) == pytest.approx(1 / np.sqrt(2), abs=0.01)


def test_butterworth_gains_at_cutoff_and_far_away():
    # A Butterworth filter is -3 dB (1/sqrt(2)) at its cutoff whatever the order.
    hp = design_highpass(20, FS, order=4)
    assert hp.shape == (2, 6)
    assert _gain_at(hp, 20.0) == pytest.approx(1 / np.sqrt(2), abs=1e-9)
    assert _gain_at(hp, 2.0) < 1e-3  # 4th order: 80 dB/decade
    assert _gain_at(hp, 300.0) == pytest.approx(1.0, abs=1e-6)
    lp = design_lowpass(100, FS, order=3)
    assert lp.shape == (2, 6)
    assert _gain_at(lp, 100.0) == pytest.approx(1 / np.sqrt(2), abs=1e-9)
    assert _gain_at(lp, 1.0) == pytest.approx(1.0, abs=1e-6)
    bp = design_bandpass(20, 450, FS, order=2)
    assert bp.shape == (2, 6)
    assert _gain_at(bp, 20.0) == pytest.approx(1 / np.sqrt(2), abs=1e-9)
    assert _gain_at(bp, 450.0) == pytest.approx(1 / np.sqrt(2), abs=1e-9)
    assert _gain_at(bp, 95.0) == pytest.approx(1.0, abs=1e-3)


@pytest.mark.parametrize(
    ("call", "message"),
    [
        (lambda: design_notch(0, FS), "freq_hz must be in (0, fs_hz/2) = (0, 500) Hz, got 0"),
        (lambda: design_notch(500, FS), "freq_hz must be in (0, fs_hz/2) = (0, 500) Hz, got 500"),
        (lambda: design_notch(50, 0), "fs_hz must be > 0, got 0"),
        (lambda: design_notch(50, FS, quality=-1), "quality must be > 0, got -1"),
        (lambda: design_notch(float("nan"), FS), "freq_hz must be finite, got nan"),
        (lambda: design_notch("50", FS), "freq_hz must be a real number, got '50'"),
        (lambda: design_highpass(20, -5.0), "fs_hz must be > 0, got -5.0"),
        (lambda: design_highpass(600, FS), "cutoff_hz must be in (0, fs_hz/2) = (0, 500) Hz, got 600"),
        (lambda: design_highpass(20, FS, order=0), "order must be an integer >= 1, got 0"),
        (lambda: design_lowpass(20, FS, order=2.5), "order must be an integer >= 1, got 2.5"),
        (lambda: design_lowpass(20, FS, order=True), "order must be an integer >= 1, got True"),
        (lambda: design_bandpass(100, 50, FS), "low_hz must be < high_hz, got low_hz=100, high_hz=50"),
        (lambda: design_bandpass(20, 600, FS), "high_hz must be in (0, fs_hz/2) = (0, 500) Hz, got 600"),
    ],
)
def test_design_errors_name_parameter_and_value(call, message):
    with pytest.raises(ModelError, match=re.escape(message)):
        call()


def test_model_error_is_a_value_error():
    assert issubclass(ModelError, ValueError)


# --------------------------------------------------------------------------- SOS


@pytest.fixture(params=["selected", "public"])
def kernel(request, monkeypatch):
    """Run SOS tests with the kernel chosen at import and with the public-sosfilt fallback."""
    if request.param == "public":
        monkeypatch.setattr(ms, "_SOSFILT_KERNEL", ms._public_sosfilt_inplace)
    return request.param


@pytest.mark.parametrize("seed", range(4))
def test_streaming_sos_equals_sosfilt_for_any_split(kernel, seed):
    rng = np.random.default_rng(seed)
    sos = np.vstack([design_notch(50, FS), design_highpass(20, FS)])
    x = _emg_like(rng, 3000, 3)
    expected = sps.sosfilt(sos, x, axis=0)
    filt = StreamingSOS(sos, 3)
    got = _stream(filt, x, _random_sizes(rng, x.shape[0], 700))
    np.testing.assert_allclose(got, expected, rtol=0, atol=TOL)
    np.testing.assert_array_equal(filt.latest(), got[-1])


def test_streaming_sos_one_sample_blocks_and_reset(kernel, rng):
    sos = design_lowpass(30, FS, order=5)
    x = _emg_like(rng, 400, 2)
    expected = sps.sosfilt(sos, x, axis=0)
    filt = StreamingSOS(sos, 2)
    np.testing.assert_allclose(_stream(filt, x, [1] * 400), expected, rtol=0, atol=TOL)
    filt.reset()
    np.testing.assert_array_equal(filt.latest(), np.zeros(2))
    np.testing.assert_allclose(filt.process(x), expected, rtol=0, atol=TOL)


def test_selected_kernel_matches_public_kernel(rng):
    if ms._SOSFILT_KERNEL is ms._public_sosfilt_inplace:
        pytest.skip("SciPy's private sosfilt kernel is unavailable here: the slower public one is in use")
    sos = np.vstack([design_notch(50, FS), design_highpass(20, FS)])
    x = np.ascontiguousarray(_emg_like(rng, 100, 2).T)
    zi = rng.standard_normal((2, sos.shape[0], 2))
    x1, zi1, x2, zi2 = x.copy(), zi.copy(), x.copy(), zi.copy()
    ms._SOSFILT_KERNEL(sos, x1, zi1)
    ms._public_sosfilt_inplace(sos, x2, zi2)
    np.testing.assert_allclose(x1, x2, rtol=0, atol=1e-12)
    np.testing.assert_allclose(zi1, zi2, rtol=0, atol=1e-12)


def test_streaming_sos_does_not_modify_input(rng):
    x = _emg_like(rng, 50, 2)
    before = x.copy()
    StreamingSOS(design_highpass(20, FS), 2).process(x)
    np.testing.assert_array_equal(x, before)


@pytest.mark.parametrize(
    ("sos", "n_channels", "message"),
    [
        (np.zeros((2, 5)), 2, "sos must have shape (n_sections, 6), got shape (2, 5)"),
        ([[1, 0, 0, 2, 0, 0]], 2, "sos[:, 3] (a0 of every section) must be 1, got [2.0]"),
        ([[1, 0, 0, 1, np.inf, 0]], 2, "sos must contain only finite coefficients"),
        ([[1, 0, 0, 1, 0, 0]], 0, "n_channels must be an integer >= 1, got 0"),
    ],
)
def test_streaming_sos_rejects_bad_construction(sos, n_channels, message):
    with pytest.raises(ModelError, match=re.escape(message)):
        StreamingSOS(sos, n_channels)


@pytest.mark.parametrize(
    ("block", "message"),
    [
        (np.zeros((10, 3)), "block must have shape (n_samples, 2), got shape (10, 3)"),
        (np.zeros(10), "block must have shape (n_samples, 2), got shape (10,)"),
    ],
)
def test_blocks_of_wrong_shape_are_refused(block, message):
    for obj in (StreamingSOS(design_highpass(20, FS), 2), StreamingRMS(5, 2), StreamingMAV(5, 2),
                chain_from_steps(PAPER_STEPS, FS, 2)):
        with pytest.raises(ModelError, match=re.escape(message)):
            obj.process(block)


# --------------------------------------------------------------------------- windows


def _rms_by_definition(x: np.ndarray, window: int) -> np.ndarray:
    n = x.shape[0]
    return np.column_stack(
        [np.sqrt(np.convolve(x[:, c] ** 2, np.ones(window))[:n] / window) for c in range(x.shape[1])]
    )


def _mav_by_definition(x: np.ndarray, window: int) -> np.ndarray:
    n = x.shape[0]
    return np.column_stack(
        [np.convolve(np.abs(x[:, c]), np.ones(window))[:n] / window for c in range(x.shape[1])]
    )


def test_rms_and_mav_offline_by_hand():
    x = np.array([[3.0, -1.0], [-4.0, 1.0], [0.0, 2.0]])
    # window 2, zeros before the start: rms = sqrt(sum of squares / 2)
    expected_rms = np.array([[np.sqrt(9 / 2), np.sqrt(1 / 2)], [np.sqrt(25 / 2), 1.0], [np.sqrt(8), np.sqrt(5 / 2)]])
    expected_mav = np.array([[1.5, 0.5], [3.5, 1.0], [2.0, 1.5]])
    np.testing.assert_allclose(rms_offline(x, 2), expected_rms, rtol=0, atol=1e-15)
    np.testing.assert_allclose(mav_offline(x, 2), expected_mav, rtol=0, atol=1e-15)


@pytest.mark.parametrize("window", [1, 7, 200])
def test_offline_windows_match_the_convolution_definition(rng, window):
    x = _emg_like(rng, 1500, 2)
    np.testing.assert_allclose(rms_offline(x, window), _rms_by_definition(x, window), rtol=0, atol=1e-12)
    np.testing.assert_allclose(mav_offline(x, window), _mav_by_definition(x, window), rtol=0, atol=1e-12)


@pytest.mark.parametrize("cls", [StreamingRMS, StreamingMAV])
@pytest.mark.parametrize(("window", "max_block"), [(1, 5), (13, 40), (200, 10), (200, 650)])
def test_streaming_windows_equal_offline_for_any_split(rng, cls, window, max_block):
    x = _emg_like(rng, 2500, 2)
    expected = rms_offline(x, window) if cls is StreamingRMS else mav_offline(x, window)
    obj = cls(window, 2)
    got = _stream(obj, x, _random_sizes(rng, x.shape[0], max_block))
    np.testing.assert_allclose(got, expected, rtol=0, atol=TOL)
    np.testing.assert_array_equal(obj.latest(), got[-1])


@given(sizes=st.lists(st.integers(min_value=0, max_value=60), min_size=1, max_size=30))
@settings(max_examples=40, deadline=None)
def test_streaming_rms_block_split_property(sizes):
    x = np.sin(0.37 * np.arange(sum(sizes)))[:, None] * np.array([[1.0, -2.0]])
    got = _stream(StreamingRMS(17, 2), x, sizes)
    np.testing.assert_allclose(got, rms_offline(x, 17), rtol=0, atol=TOL)


def test_streaming_rms_blocks_exactly_one_window_long(rng):
    x = _emg_like(rng, 1000, 2)
    got = _stream(StreamingRMS(200, 2), x, [200] * 5)
    np.testing.assert_allclose(got, rms_offline(x, 200), rtol=0, atol=TOL)


def test_streaming_rms_long_recording_does_not_drift(rng):
    # 100 s at 1 kHz in 10-sample blocks, as in the dry run
    x = _emg_like(rng, 100_000, 2)
    obj = StreamingRMS(200, 2)
    got = np.concatenate([obj.process(x[i : i + 10]) for i in range(0, x.shape[0], 10)])
    np.testing.assert_allclose(got, rms_offline(x, 200), rtol=0, atol=TOL)


def test_streaming_rms_recovers_small_signals_after_a_long_loud_stretch(rng):
    # 50 s at amplitude 1e3, then 5 s at 1e-3: the cumulative sums are rebased every window,
    # so the quiet part is as accurate as if the recording had started quiet.
    x = np.vstack([1e3 * rng.standard_normal((50_000, 2)), 1e-3 * rng.standard_normal((5_000, 2))])
    obj = StreamingRMS(200, 2)
    got = np.concatenate([obj.process(x[i : i + 10]) for i in range(0, x.shape[0], 10)])
    np.testing.assert_allclose(got[50_200:], rms_offline(x, 200)[50_200:], rtol=1e-9, atol=1e-15)


@pytest.mark.parametrize("cls", [StreamingRMS, StreamingMAV])
def test_streaming_window_is_exactly_zero_after_a_burst(cls):
    x = np.zeros((600, 1))
    x[100:150] = 1e3 * np.sin(np.arange(50.0))[:, None]
    got = _stream(cls(50, 1), x, [7] * 85 + [5])
    assert np.all(np.isfinite(got))
    assert np.all(got >= 0)
    assert np.all(got[101:150] > 0)  # sin(0) = 0 at the first burst sample
    # from sample 199 on the window holds only zeros: exactly 0, no rounding residue
    np.testing.assert_array_equal(got[199:], 0.0)


def test_window_latest_reset_and_empty_blocks(rng):
    obj = StreamingMAV(4, 2)
    np.testing.assert_array_equal(obj.latest(), [0.0, 0.0])
    out = obj.process(np.empty((0, 2)))
    assert out.shape == (0, 2)
    np.testing.assert_array_equal(obj.latest(), [0.0, 0.0])
    obj.process(np.array([[4.0, -8.0], [4.0, 8.0]]))
    np.testing.assert_array_equal(obj.latest(), [2.0, 4.0])
    latest = obj.latest()
    latest[:] = 99.0  # a copy: the object's state is untouched
    obj.process(np.empty((0, 2)))
    np.testing.assert_array_equal(obj.latest(), [2.0, 4.0])
    obj.reset()
    np.testing.assert_array_equal(obj.latest(), [0.0, 0.0])
    np.testing.assert_array_equal(obj.process(np.array([[4.0, 4.0]])), [[1.0, 1.0]])


@pytest.mark.parametrize(
    ("call", "message"),
    [
        (lambda: StreamingRMS(0, 2), "window must be an integer >= 1, got 0"),
        (lambda: StreamingMAV(2.0, 2), "window must be an integer >= 1, got 2.0"),
        (lambda: StreamingRMS(3, -1), "n_channels must be an integer >= 1, got -1"),
        (lambda: rms_offline(np.zeros(5), 2), "x must have shape (n_samples, n_channels), got shape (5,)"),
        (lambda: mav_offline(np.zeros((5, 1)), 0), "window must be an integer >= 1, got 0"),
    ],
)
def test_window_errors(call, message):
    with pytest.raises(ModelError, match=re.escape(message)):
        call()


# --------------------------------------------------------------------------- chain


@pytest.mark.parametrize("seed", range(3))
def test_paper_chain_streaming_equals_offline(seed):
    rng = np.random.default_rng(seed)
    x = _emg_like(rng, 4000, 2)
    chain = chain_from_steps(PAPER_STEPS, FS, 2)
    offline = chain.offline(x)
    got = _stream(chain, x, _random_sizes(rng, x.shape[0], 300))
    np.testing.assert_allclose(got, offline, rtol=0, atol=TOL)
    np.testing.assert_array_equal(chain.latest(), got[-1])


def test_paper_chain_offline_is_notch_then_highpass_then_rms(rng):
    x = _emg_like(rng, 3000, 2)
    step1 = sps.sosfilt(design_notch(50, FS), x, axis=0)
    step2 = sps.sosfilt(design_highpass(20, FS), step1, axis=0)
    expected = _rms_by_definition(step2, 200)
    chain = chain_from_steps(PAPER_STEPS, FS, 2)
    np.testing.assert_allclose(chain.offline(x), expected, rtol=0, atol=TOL)
    assert chain.steps[-1] == {"kind": "rms", "window_samples": 200}
    assert chain.steps[0] == {"kind": "notch", "freq_hz": 50, "quality": 30.0}


def test_paper_chain_removes_hum_and_measures_rms():
    # 50 Hz hum of amplitude 5 on top of a 100 Hz tone of amplitude 1: after the chain the
    # RMS settles at the tone's RMS, 1/sqrt(2) (minus the notch/high-pass loss at 100 Hz).
    t = np.arange(5000) / FS
    x = (5 * np.sin(2 * np.pi * 50 * t) + np.sin(2 * np.pi * 100 * t))[:, None]
    y = chain_from_steps(PAPER_STEPS, FS, 1).offline(x)
    gain = _gain_at(np.vstack([design_notch(50, FS), design_highpass(20, FS)]), 100.0)
    assert y[-1, 0] == pytest.approx(gain / np.sqrt(2), rel=1e-3)


def test_consecutive_iir_steps_cost_one_filter_call_per_block(monkeypatch, rng):
    calls = []

    def counting(sos, x, zi):
        calls.append(sos.shape[0])
        ms._public_sosfilt_inplace(sos, x, zi)

    monkeypatch.setattr(ms, "_SOSFILT_KERNEL", counting)
    monkeypatch.setattr(ms, "_chain_kernel", None)     # the NumPy path
    chain = chain_from_steps(
        [{"kind": "notch", "freq_hz": 50}, {"kind": "highpass", "cutoff_hz": 20},
         {"kind": "lowpass", "cutoff_hz": 300, "order": 2}, {"kind": "rms", "window_samples": 5}],
        FS, 2,
    )
    chain.process(_emg_like(rng, 10, 2))
    assert calls == [1 + 2 + 1]  # one cascade of notch (1) + highpass (2) + lowpass (1) sections


def test_consecutive_iir_steps_are_one_cascade_in_the_compiled_program():
    chain = chain_from_steps(
        [{"kind": "notch", "freq_hz": 50}, {"kind": "highpass", "cutoff_hz": 20},
         {"kind": "lowpass", "cutoff_hz": 300, "order": 2}, {"kind": "rms", "window_samples": 5}],
        FS, 2,
    )
    codes = [stage[0] for stage in chain._program]
    assert codes == [ms._ST_SOS, ms._ST_RMS]
    assert chain._program[0][1].shape == (1 + 2 + 1, 6)


def test_every_step_kind_streams_like_offline(rng):
    steps = [
        {"kind": "bandpass", "low_hz": 20, "high_hz": 400, "order": 2},
        {"kind": "abs"},
        {"kind": "mav", "window_samples": 25},
        {"kind": "lowpass", "cutoff_hz": 10, "order": 2},
        {"kind": "scale", "factor": -2.5},
        {"kind": "rms", "window_s": 0.05},
    ]
    x = _emg_like(rng, 3000, 2)
    chain = chain_from_steps(steps, FS, 2)
    expected = rms_offline(
        -2.5 * sps.sosfilt(design_lowpass(10, FS, 2),
                           mav_offline(np.abs(sps.sosfilt(design_bandpass(20, 400, FS, 2), x, axis=0)), 25),
                           axis=0),
        50,
    )
    np.testing.assert_allclose(chain.offline(x), expected, rtol=0, atol=TOL)
    np.testing.assert_allclose(_stream(chain, x, _random_sizes(rng, 3000, 120)), expected, rtol=0, atol=TOL)


def test_chain_reset_latest_and_offline_leave_state_alone(rng):
    x = _emg_like(rng, 500, 2)
    chain = SignalChain(PAPER_STEPS, FS, 2)
    np.testing.assert_array_equal(chain.latest(), [0.0, 0.0])
    first = chain.process(x[:250])
    chain.offline(x)  # must not disturb the streaming state
    second = chain.process(x[250:])
    np.testing.assert_allclose(np.vstack([first, second]), chain.offline(x), rtol=0, atol=TOL)
    chain.reset()
    np.testing.assert_array_equal(chain.latest(), [0.0, 0.0])
    np.testing.assert_allclose(chain.process(x[:250]), first, rtol=0, atol=0)


def test_offline_of_an_empty_recording_is_empty():
    for steps in (PAPER_STEPS, [{"kind": "mav", "window_samples": 3}, {"kind": "scale", "factor": 2}]):
        y = chain_from_steps(steps, FS, 2).offline(np.empty((0, 2)))
        assert y.shape == (0, 2)


def test_empty_chain_is_identity_and_copies(rng):
    x = _emg_like(rng, 20, 2)
    chain = chain_from_steps([], FS, 2)
    y = chain.process(x)
    np.testing.assert_array_equal(y, x)
    y[:] = 0
    assert np.all(x != 0)


def test_window_seconds_round_to_samples():
    chain = chain_from_steps([{"kind": "mav", "window_s": 0.0126}], 1000, 1)
    assert chain.steps == [{"kind": "mav", "window_samples": 13}]
    chain = chain_from_steps([{"kind": "rms", "window_s": 0.5}], 200, 1)
    assert chain.steps == [{"kind": "rms", "window_samples": 100}]


@pytest.mark.parametrize(
    ("steps", "message"),
    [
        ([{"kind": "notchh", "freq_hz": 50}],
         "unknown signal step kind 'notchh' in signal step 0; expected one of 'notch', 'highpass', "
         "'lowpass', 'bandpass', 'rms', 'mav', 'abs', 'scale'. Did you mean 'notch'?"),
        ([{"kind": "notch", "freq_hz": 50}, {"kind": "hihgpass", "cutoff_hz": 20}],
         "unknown signal step kind 'hihgpass' in signal step 1; expected one of"),
        ([{"kind": "wavelet"}], "unknown signal step kind 'wavelet'"),
        ([{"freq_hz": 50}], "signal step 0 has no 'kind' key; expected one of"),
        (["notch"], "signal step 0 must be a dict with a 'kind' key, got 'notch'"),
        ([{"kind": "notch", "freq": 50}],
         "signal step 0 ('notch'): unknown parameter 'freq'; expected 'freq_hz', 'quality'. Did you mean 'freq_hz'?"),
        ([{"kind": "abs", "factor": 2}], "signal step 0 ('abs'): unknown parameter 'factor'; expected no parameters"),
        ([{"kind": "highpass"}], "signal step 0 ('highpass'): missing required parameter 'cutoff_hz'"),
        ([{"kind": "notch", "freq_hz": 50}, {"kind": "highpass", "cutoff_hz": 600}],
         "signal step 1 ('highpass'): cutoff_hz must be in (0, fs_hz/2) = (0, 500) Hz, got 600"),
        ([{"kind": "bandpass", "low_hz": 20, "high_hz": 450, "order": 0}],
         "signal step 0 ('bandpass'): order must be an integer >= 1, got 0"),
        ([{"kind": "rms"}],
         "signal step 0 ('rms'): give exactly one of 'window_s' or 'window_samples', got window_s=None, window_samples=None"),
        ([{"kind": "rms", "window_s": 0.2, "window_samples": 200}],
         "signal step 0 ('rms'): give exactly one of 'window_s' or 'window_samples'"),
        ([{"kind": "mav", "window_s": 0.0004}],
         "signal step 0 ('mav'): window_s=0.0004 is 0 samples at fs_hz=1000; expected at least 1 sample"),
        ([{"kind": "mav", "window_s": -0.2}], "signal step 0 ('mav'): window_s must be > 0, got -0.2"),
        ([{"kind": "mav", "window_samples": 0}], "signal step 0 ('mav'): window_samples must be an integer >= 1, got 0"),
        ([{"kind": "scale", "factor": "x"}], "signal step 0 ('scale'): factor must be a real number, got 'x'"),
    ],
)
def test_chain_errors_are_clear(steps, message):
    with pytest.raises(ModelError, match="^" + re.escape(message)):
        chain_from_steps(steps, FS, 2)


@pytest.mark.parametrize(
    ("args", "message"),
    [
        ((PAPER_STEPS, 0, 2), "fs_hz must be > 0, got 0"),
        ((PAPER_STEPS, FS, 0), "n_channels must be an integer >= 1, got 0"),
        (({"kind": "abs"}, FS, 2), "steps must be a list of step dicts, got {'kind': 'abs'}"),
    ],
)
def test_chain_argument_errors(args, message):
    with pytest.raises(ModelError, match=re.escape(message)):
        chain_from_steps(*args)
