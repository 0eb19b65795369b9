"""The simulated Myo EMG stream: int8 counts of a band-limited carrier, stamped on the
session clock, however the world's steps and the drivers' drains interleave."""

from __future__ import annotations

import numpy as np
import pytest

from handlab.devices.sim.myo_emg import MyoEmgStream


def _reference(seed: int, rate: float, plan: list[tuple[np.ndarray, int]]) -> np.ndarray:
    """What every emit of ``plan`` must give: round(carrier * level) within [-128, 127]."""
    ref = MyoEmgStream(np.random.default_rng(seed), rate, 0.0)
    total = sum(n for _, n in plan)
    while len(ref._carrier) < total:          # the same carrier, generated in one piece
        ref._pos = 0
        ref._refill()
    rows, k = [], 0
    carrier = ref._carrier
    for level, n in plan:
        rows.append(np.clip(np.rint(carrier[k:k + n] * level), -128, 127))
        k += n
    return np.concatenate(rows)


@pytest.mark.parametrize("as_list", [False, True])
@pytest.mark.parametrize("rate", [200.0, 50.0])
def test_drained_blocks_hold_every_emitted_sample_once_in_order(rate: float,
                                                                as_list: bool) -> None:
    r = np.random.default_rng(3)
    plan = [(r.uniform(0.0, 400.0, 8), int(r.integers(0, 7))) for _ in range(8000)]
    stream = MyoEmgStream(np.random.default_rng(11), rate, 12.5)
    expected = _reference(11, rate, plan)
    blocks, times = [], []
    for level, n in plan:
        stream.emit(level.tolist() if as_list else level, n)   # the armband world: a list
        if r.random() < 0.4:                  # drains at another pace than the steps
            data, t = stream.drain()
            assert data.shape == (len(t), 8)
            blocks.append(data)
            times.append(t)
    data, t = stream.drain()
    blocks.append(data)
    times.append(t)
    got, stamps = np.concatenate(blocks), np.concatenate(times)
    assert got.min() >= -128 and got.max() <= 127          # saturated at full scale
    assert (got == -128).any() and (got == 127).any()
    np.testing.assert_array_equal(got, np.rint(got))       # whole counts
    n = sum(k for _, k in plan)
    assert len(got) == n > 20_000            # past the first batch of timestamps
    np.testing.assert_array_equal(got, expected)
    np.testing.assert_array_equal(stamps, 12.5 + np.arange(1, n + 1) / rate)


def test_a_drained_block_is_the_callers_own() -> None:
    stream = MyoEmgStream(np.random.default_rng(0), 200.0, 0.0)
    stream.emit(np.full(8, 30.0), 4)
    first, _ = stream.drain()
    kept = first.copy()
    stream.emit(np.full(8, 90.0), 4)           # reuses the stream's buffer
    stream.drain()
    np.testing.assert_array_equal(first, kept)
    empty, t = stream.drain()
    assert empty.shape == (0, 8) and t.shape == (0,)


def test_a_level_changed_after_its_emit_changes_nothing() -> None:
    plan = [(np.full(8, 30.0), 4), (np.linspace(0.0, 300.0, 8), 3), (np.full(8, 90.0), 4)]
    expected = _reference(2, 200.0, plan)
    stream = MyoEmgStream(np.random.default_rng(2), 200.0, 0.0)
    for level, n in plan:
        stream.emit(level, n)
        level *= 0.5                               # the caller's array, reused
    np.testing.assert_array_equal(stream.drain()[0], expected)


def test_rounding_and_clipping_keep_the_sign_of_zero_and_the_int8_bounds() -> None:
    stream = MyoEmgStream(np.random.default_rng(0), 200.0, 0.0)
    level = np.array([0.0, 1e-3, 1e6, 1e6, 0.5, 2.0, 127.4, 128.6])
    stream.emit(level, 64)
    got, _ = stream.drain()
    carrier = stream._carrier[:64]
    expected = np.maximum(np.minimum(np.rint(carrier * level), 127.0), -128.0)
    assert got.tobytes() == expected.tobytes()     # -0.0 stays -0.0, as the ufuncs give it
    assert np.signbit(got[:, 1]).any() and got[:, 2:4].min() == -128 and got[:, 2:4].max() == 127


@pytest.mark.parametrize("rate", [200.0, 50.0, 1000.0])
def test_the_carrier_filter_is_designed_once_per_rate_as_before(rate: float) -> None:
    import math

    from scipy import signal

    sos = signal.butter(4, [20.0, min(90.0, 0.45 * rate)], btype="bandpass", fs=rate,
                        output="sos")
    _, h = signal.sosfreqz(sos, worN=2048, fs=rate)
    gain = 1.0 / math.sqrt(float(np.mean(np.abs(h) ** 2)))
    a = MyoEmgStream(np.random.default_rng(0), rate, 0.0)
    b = MyoEmgStream(np.random.default_rng(0), int(rate), 0.0)
    for stream in (a, b):
        assert stream._band.tobytes() == sos.tobytes() and stream._gain == gain
    a._band[0, 0] = 7.0                        # each stream has its own copy
    assert b._band.tobytes() == sos.tobytes()
    assert MyoEmgStream(np.random.default_rng(0), rate, 0.0)._band.tobytes() == sos.tobytes()
