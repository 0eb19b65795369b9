"""Force-level metrics (PROTOCOLS.md section 2) against values computed by hand.

Unless a test says otherwise: the level runs from 10.00 s to 20.00 s, the target is 0.2 N with a
+-0.03 N band, the force is sampled at 100 Hz on the same grid the metrics use (so the
interpolation returns the samples), and there are 1000 grid samples (20.00 s itself is the
start of the next level and is not part of this one).
"""

from __future__ import annotations

import numpy as np
import pytest

from handlab.analysis.errors import AnalysisError
from handlab.analysis.force_tracking import force_magnitude, level_grid, level_metrics

START, END, TARGET, TOL = 10.0, 20.0, 0.2, 0.03


def _trace(pieces: list[tuple[float, float]], rate_hz: float = 100.0) -> tuple[np.ndarray,
                                                                                np.ndarray]:
    """Piecewise-constant force: ``pieces`` = [(duration_s, force_n), ...] from START on."""
    values = np.concatenate([np.full(int(round(d * rate_hz)), f) for d, f in pieces])
    t = START + np.arange(len(values)) / rate_hz
    return t, values


def test_step_entering_band_at_3_s_settles_at_3_s_with_hand_computed_sse() -> None:
    # 1.00 s at 0.0 N (error 0.2 N), 2.00 s at 0.1 N (error 0.1 N), then inside the band,
    # alternating 0.19 / 0.21 N for the remaining 7.00 s.
    t, f = _trace([(1.0, 0.0), (2.0, 0.1), (7.0, 0.19)])
    f[300::2] = 0.21
    m = level_metrics(t, f, START, END, TARGET, TOL)
    assert m["settled"] is True
    assert m["settling_time_s"] == 3.0
    # 100 samples x 0.2^2 + 200 samples x 0.1^2 = 4 + 2
    assert m["sse_n2"] == pytest.approx(6.0, rel=1e-12)
    # settled part: 350 samples at 0.19 and 350 at 0.21 -> mean 0.2, SD (ddof=0) 0.01
    assert m["mean_force_n"] == pytest.approx(0.2, rel=1e-12)
    assert m["sd_force_n"] == pytest.approx(0.01, rel=1e-9)
    assert m["n_samples"] == 1000


def test_leaving_and_reentering_the_band_settles_at_the_reentry() -> None:
    # 0-2 s at 0.1 N (out), 2-4 s at 0.22 N (in), 4-5.5 s at 0.3 N (out), 5.5-10 s at 0.2 N (in)
    t, f = _trace([(2.0, 0.1), (2.0, 0.22), (1.5, 0.3), (4.5, 0.2)])
    m = level_metrics(t, f, START, END, TARGET, TOL)
    assert m["settled"] is True
    assert m["settling_time_s"] == 5.5
    # the in-band stretch before the re-entry is part of the transient:
    # 200 x 0.1^2 + 200 x 0.02^2 + 150 x 0.1^2 = 2 + 0.08 + 1.5
    assert m["sse_n2"] == pytest.approx(3.58, rel=1e-12)
    assert m["mean_force_n"] == pytest.approx(0.2, rel=1e-12)
    assert m["sd_force_n"] == pytest.approx(0.0, abs=1e-15)


def test_level_that_never_settles_has_no_settling_time_and_whole_level_sse() -> None:
    # inside for 9.99 s, then the very last grid sample (19.99 s) is outside
    t, f = _trace([(9.99, 0.2), (0.01, 0.3)])
    m = level_metrics(t, f, START, END, TARGET, TOL)
    assert m["settled"] is False
    assert m["settling_time_s"] is None
    assert m["mean_force_n"] is None and m["sd_force_n"] is None
    # transient = whole level: 999 x 0 + 1 x 0.1^2
    assert m["sse_n2"] == pytest.approx(0.01, rel=1e-12)
    assert m["n_samples"] == 1000


def test_always_inside_settles_at_zero_with_zero_sse() -> None:
    t, f = _trace([(5.0, 0.18), (5.0, 0.22)])
    m = level_metrics(t, f, START, END, TARGET, TOL)
    assert m["settled"] is True
    assert m["settling_time_s"] == 0.0
    assert m["sse_n2"] == 0.0
    assert m["mean_force_n"] == pytest.approx(0.2, rel=1e-12)
    assert m["sd_force_n"] == pytest.approx(0.02, rel=1e-9)


def test_band_edges_are_inclusive() -> None:
    # target 0.5, tolerance 0.25: both edges (0.25, 0.75) are exact binary fractions
    t, f = _trace([(5.0, 0.25), (5.0, 0.75)])
    assert level_metrics(t, f, START, END, 0.5, 0.25)["settling_time_s"] == 0.0
    f[-1] = np.nextafter(0.75, 1.0)
    assert level_metrics(t, f, START, END, 0.5, 0.25)["settled"] is False


@pytest.mark.parametrize("rate_hz, settling_s, sse_n2, n_samples", [
    # ramp 0.06 N/s from 0 N enters the band (0.17 N) at 2.8333 s; first grid sample inside:
    # 2.84 s at 100 Hz, 2.9 s at 10 Hz, 3.0 s at 1 Hz.
    # SSE = sum_{k=0}^{N-1} (0.2 - 0.06 k / rate)^2 = N a^2 - 2ab S1 + b^2 S2 (a = 0.2,
    # b = 0.06 / rate, S1 = sum k, S2 = sum k^2):
    # 100 Hz, N = 284: 11.36 - 9.64464 + 2.73425544 = 4.44961544
    (100.0, 2.84, 4.44961544, 1000),
    # 10 Hz, N = 29: 1.16 - 0.9744 + 0.277704 = 0.463304
    (10.0, 2.9, 0.463304, 100),
    # 1 Hz, N = 3: 0.04 + 0.14^2 + 0.08^2 = 0.066
    (1.0, 3.0, 0.066, 10),
])
def test_linear_interpolation_onto_the_rate_grid(rate_hz: float, settling_s: float,
                                                 sse_n2: float, n_samples: int) -> None:
    # the sensor only gives 1 Hz samples: 0, 0.06, 0.12, 0.18, then 0.2 N; linear
    # interpolation between them is the ramp 0.06 N/s up to 3 s
    t = START + np.arange(11.0)
    f = np.array([0.0, 0.06, 0.12, 0.18] + [0.2] * 7)
    m = level_metrics(t, f, START, END, TARGET, TOL, sample_rate_hz=rate_hz)
    assert m["settling_time_s"] == pytest.approx(settling_s, abs=1e-12)
    assert m["sse_n2"] == pytest.approx(sse_n2, rel=1e-9)
    assert m["n_samples"] == n_samples


def test_grid_excludes_the_end_despite_rounding() -> None:
    # 12.3 + 10000 / 100 rounds to 112.3 (or a hair below): still not part of the level
    assert len(level_grid(12.3, 112.3, 100.0)) == 10000
    assert len(level_grid(0.0, 0.05, 100.0)) == 5


def test_force_magnitude_is_the_norm_of_three_components() -> None:
    comp = np.array([[3.0, 4.0, 0.0], [1.0, 2.0, 2.0]])
    np.testing.assert_array_equal(force_magnitude(comp), [5.0, 3.0])
    with pytest.raises(AnalysisError, match=r"'components_n'.*\(n_samples, 3\).*\(2, 2\)"):
        force_magnitude(np.zeros((2, 2)))


T_OK, F_OK = _trace([(10.0, 0.2)])


@pytest.mark.parametrize("kwargs, message", [
    ({"force_n": F_OK[:-1]}, r"'force_n'.*as many samples as 't_s' \(1000\), but got 999"),
    ({"t_s": T_OK[::-1].copy()}, r"'t_s'.*strictly increasing.*t_s\[0\] = 19\.99"),
    ({"t_s": np.r_[T_OK[:5], T_OK[4], T_OK[6:]]}, r"'t_s'.*strictly increasing.*t_s\[4\]"),
    ({"tolerance_n": 0.0}, r"'tolerance_n'.*positive.*got 0\.0"),
    ({"tolerance_n": -0.03}, r"'tolerance_n'.*positive.*got -0\.03"),
    ({"end_s": 10.0}, r"'end_s'.*end after it starts \(start_s = 10\.0\), but got end_s = 10\.0"),
    ({"end_s": 5.0}, r"'end_s'.*got end_s = 5\.0"),
    ({"sample_rate_hz": 0.0}, r"'sample_rate_hz'.*positive rate in Hz, but got 0\.0"),
    ({"target_n": float("nan")}, r"'target_n'.*finite number, but got nan"),
    ({"force_n": np.r_[F_OK[:-1], np.nan]}, r"'force_n'.*finite forces.*1 non-finite"),
    ({"force_n": F_OK[:, None]}, r"'force_n'.*1-D array.*\(1000, 1\)"),
    ({"t_s": T_OK[:1], "force_n": F_OK[:1]}, r"'t_s'.*at least 2 samples.*got 1"),
    ({"end_s": 25.0}, r"does not cover the level.*end_s = 25\.0.*not extrapolated"),
    ({"start_s": 9.0}, r"does not cover the level from start_s = 9\.0"),
])
def test_input_errors_name_the_parameter_and_value(kwargs: dict, message: str) -> None:
    args = {"t_s": T_OK, "force_n": F_OK, "start_s": START, "end_s": END, "target_n": TARGET,
            "tolerance_n": TOL}
    args.update(kwargs)
    with pytest.raises(AnalysisError, match=message):
        level_metrics(**args)


def test_analysis_error_is_a_value_error() -> None:
    assert issubclass(AnalysisError, ValueError)
