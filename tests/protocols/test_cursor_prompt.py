"""The screen-guided calibration's prompt (paper 004, IV-B): the level of each movement at
each control tick, as the numpy form of the calibration computed it."""

from __future__ import annotations

import numpy as np
import pytest

from handlab.protocols.kinds.cursor import MOVEMENTS, _Prompt


def _numpy_levels(segments, elapsed: float) -> list[float]:
    """The prompt as the calibration computed it with numpy (the reference)."""
    ends = np.cumsum([d for _, d, _, _ in segments])
    k = min(int(np.searchsorted(ends, elapsed, side="right")), len(segments) - 1)
    m, dur, a, b = segments[k]
    start = ends[k] - dur
    frac = min(max((elapsed - start) / dur, 0.0), 1.0)
    levels = np.zeros(len(MOVEMENTS))
    levels[m] = a + (b - a) * frac
    return levels.tolist()


def _calibration(repetitions: int, ramp: float, hold: float, rest: float):
    segments = []
    for _ in range(repetitions):
        for m in range(len(MOVEMENTS)):
            segments += [(m, rest, 0.0, 0.0), (m, ramp, 0.0, 1.0), (m, hold, 1.0, 1.0),
                         (m, ramp, 1.0, 0.0)]
    segments.append((0, rest, 0.0, 0.0))
    return segments


@pytest.mark.parametrize("timing", [(3, 1.0, 2.0, 2.0), (1, 0.3, 0.7, 1.1), (2, 0.02, 5.0, 0.1)])
def test_the_prompt_at_every_tick_is_the_numpy_one(timing) -> None:
    segments = _calibration(*timing)
    prompt = _Prompt(segments)
    total = prompt.ends[-1]
    r = np.random.default_rng(len(segments))
    ticks = [k / 50 for k in range(int(total * 50) + 60)]        # a 50 Hz loop, past the end
    times = [*ticks, *prompt.ends, *prompt.starts, -0.5, -0.0, total + 100.0,
             *r.uniform(-1.0, total + 1.0, 2000).tolist(),
             *(np.array(prompt.ends) + 1e-12).tolist(), *(np.array(prompt.ends) - 1e-12).tolist()]
    for t in times:
        got = prompt.levels(t)
        assert all(type(v) is float for v in got)
        assert got == _numpy_levels(segments, t), t


def test_random_segments_and_levels() -> None:
    r = np.random.default_rng(4)
    for _ in range(50):
        segments = [(int(r.integers(0, 4)), float(r.uniform(0.01, 3.0)),
                     float(r.uniform(0, 1)), float(r.uniform(0, 1)))
                    for _ in range(int(r.integers(1, 30)))]
        prompt = _Prompt(segments)
        for t in r.uniform(-1.0, prompt.ends[-1] + 1.0, 200).tolist():
            assert prompt.levels(t) == _numpy_levels(segments, t)
    assert _Prompt([(2, 1.0, 0.0, 1.0)]).levels(0.25) == [0.0, 0.0, 0.25, 0.0]
