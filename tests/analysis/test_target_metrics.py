"""Tests for analysis.target_acquisition against hand-computed cursor traces (paper 004, V-VI)."""

from __future__ import annotations

import doctest
import math

import numpy as np
import pandas as pd
import pytest
from scipy import stats

import handlab.analysis.target_acquisition
from handlab.analysis.errors import AnalysisError
from handlab.analysis.stats import StatsError
from handlab.analysis.target_acquisition import (
    ATTEMPT_KEYS,
    COMPARISON_COLUMNS,
    SUMMARY_COLUMNS,
    attempt_metrics,
    compare_decoders,
    hold_metrics,
    summarise_attempts,
)

TARGET = (0.5, 0.0)
RADIUS = 0.1


def _times(n: int, dt: float = 0.1, t0: float = 0.0) -> np.ndarray:
    return t0 + np.arange(n) * dt


def _on_x(xs) -> np.ndarray:
    xs = np.asarray(xs, dtype=float)
    return np.column_stack([xs, np.zeros_like(xs)])


# --------------------------------------------------------------------------- attempts


def test_two_overshoots_then_acquired():
    # t:  0.0  0.1  0.2   0.3  0.4   0.5  0.6 ... 1.5
    # x:  0.0  0.2  0.45  0.7  0.55  0.3  0.5 ... 0.5
    #               in    out  in    out  in (stays): two exits before the final entry
    xs = [0.0, 0.2, 0.45, 0.7, 0.55, 0.3] + [0.5] * 10
    m = attempt_metrics(_times(len(xs)), _on_x(xs), TARGET, RADIUS, onset_s=0.0)
    assert set(m) == set(ATTEMPT_KEYS)
    assert m["acquired"] is True
    assert m["overshoots"] == 2
    assert m["completion_time_s"] == pytest.approx(0.6, abs=1e-12)
    assert m["acquired_at_s"] == pytest.approx(1.1, abs=1e-12)
    assert m["duration_s"] == pytest.approx(1.1, abs=1e-12)
    # path to the entry at 0.6 s: 0.2 + 0.25 + 0.25 + 0.15 + 0.25 + 0.2 = 1.3; D - r = 0.4
    assert m["path_efficiency"] == pytest.approx(0.4 / 1.3, abs=1e-12)
    # Fitts: ID = log2(D / W + 1) = log2(0.5 / 0.2 + 1) = log2(3.5) bits over 0.6 s
    assert m["throughput_bps"] == pytest.approx(math.log2(3.5) / 0.6, abs=1e-12)


def _wander(n: int = 101) -> np.ndarray:
    """0 -> (0.3, 0) in the first second, up to y = 0.2 during [5, 6) s, never in the target."""
    t = _times(n)
    xy = np.column_stack([0.3 * np.minimum(t, 1.0), np.where((t >= 5.0) & (t < 6.0), 0.2, 0.0)])
    return xy


def test_timeout_not_acquired_path_efficiency_over_the_10_s():
    m = attempt_metrics(_times(101), _wander(), TARGET, RADIUS, onset_s=0.0)
    assert m["acquired"] is False
    assert m["completion_time_s"] is None and m["acquired_at_s"] is None
    assert m["throughput_bps"] is None
    assert m["overshoots"] == 0
    assert m["duration_s"] == 10.0
    # path: 0.3 along x, 0.2 up, 0.2 down = 0.7; ends at (0.3, 0), 0.2 from the centre:
    # progress = D - max(d_end, r) = 0.5 - 0.2 = 0.3
    assert m["path_efficiency"] == pytest.approx(0.3 / 0.7, abs=1e-12)


def test_samples_after_the_timeout_are_ignored():
    t = _times(121)  # 12 s
    xy = _wander(121)
    xy[t >= 10.2] = TARGET  # enters at 10.2 s and stays: too late
    m = attempt_metrics(t, xy, TARGET, RADIUS, onset_s=0.0)
    assert m["acquired"] is False
    assert m["path_efficiency"] == pytest.approx(0.3 / 0.7, abs=1e-12)


@pytest.mark.parametrize(("rule", "acquired"),
                         [(None, False), ("acquisition", False), ("dwell_start", True)],
                         ids=["default", "acquisition", "dwell_start"])
def test_dwell_that_starts_before_the_timeout_and_ends_after_it(rule, acquired):
    t = _times(121)
    xy = _wander(121)
    xy[t >= 9.8 - 1e-9] = TARGET  # entry at 9.8 s, dwell complete at 10.3 s
    kwargs = {} if rule is None else {"timeout_applies_to": rule}
    m = attempt_metrics(t, xy, TARGET, RADIUS, onset_s=0.0, **kwargs)
    assert m["acquired"] is acquired
    if acquired:
        assert m["completion_time_s"] == pytest.approx(9.8, abs=1e-9)
    else:
        assert m["completion_time_s"] is None and m["duration_s"] == 10.0


def test_straight_line_acquisition_has_path_efficiency_one():
    t = _times(21)
    xy = _on_x(0.5 * np.minimum(t, 1.0))  # straight to the centre at 0.5 / s
    m = attempt_metrics(t, xy, TARGET, RADIUS, onset_s=0.0)
    assert m["acquired"] is True
    assert m["completion_time_s"] == pytest.approx(0.8, abs=1e-12)  # x = 0.4: on the edge
    assert m["path_efficiency"] == pytest.approx(1.0, abs=1e-12)
    assert m["overshoots"] == 0


def test_straight_line_in_any_direction():
    angle = 3 * math.pi / 8
    target = (0.75 * math.cos(angle), 0.75 * math.sin(angle))
    t = _times(31)
    s = np.minimum(t, 1.0)[:, None]
    m = attempt_metrics(t, s * np.array(target), target, 0.15, onset_s=0.0)
    assert m["path_efficiency"] == pytest.approx(1.0, abs=1e-12)
    assert m["throughput_bps"] == pytest.approx(math.log2(0.75 / 0.3 + 1) / 0.8, abs=1e-9)


def test_dwell_interrupted_at_0_4_s_then_completed():
    # inside 1.0-1.3 s, outside at 1.4 s (0.4 s of dwell), back inside from 2.0 s
    t = _times(31)
    xy = np.zeros((31, 2))
    xy[(t > 0.95) & (t < 1.35)] = TARGET
    xy[t > 1.95] = TARGET
    m = attempt_metrics(t, xy, TARGET, RADIUS, onset_s=0.0)
    assert m["acquired"] is True
    assert m["completion_time_s"] == pytest.approx(2.0, abs=1e-12)
    assert m["acquired_at_s"] == pytest.approx(2.5, abs=1e-12)
    assert m["overshoots"] == 1
    # path: 0.5 in, 0.5 out, 0.5 in = 1.5; D - r = 0.4
    assert m["path_efficiency"] == pytest.approx(0.4 / 1.5, abs=1e-12)


@pytest.mark.parametrize("rule", ["acquisition", "dwell_start"])
def test_dwell_completed_exactly_at_the_timeout(rule):
    t = _times(31)
    xy = np.zeros((31, 2))
    xy[t > 1.45] = TARGET  # entry at 1.5 s, complete at 2.0 s = the deadline
    m = attempt_metrics(t, xy, TARGET, RADIUS, onset_s=0.0, timeout_s=2.0,
                        timeout_applies_to=rule)
    assert m["acquired"] is True and m["acquired_at_s"] == pytest.approx(2.0, abs=1e-12)


def test_dwell_is_checked_at_both_ends():
    # inside at 1.0 .. 1.4 s and outside at 1.5 s: inside at the entry but not at entry + 0.5 s
    t = _times(21)
    xy = np.zeros((21, 2))
    xy[(t > 0.95) & (t < 1.45)] = TARGET
    m = attempt_metrics(t, xy, TARGET, RADIUS, onset_s=0.0, timeout_s=2.0)
    assert m["acquired"] is False and m["overshoots"] == 1
    # one more inside sample (1.5 s) completes it
    xy[(t > 0.95) & (t < 1.55)] = TARGET
    m = attempt_metrics(t, xy, TARGET, RADIUS, onset_s=0.0, timeout_s=2.0)
    assert m["acquired"] is True and m["completion_time_s"] == pytest.approx(1.0, abs=1e-12)
    assert m["acquired_at_s"] == pytest.approx(1.5, abs=1e-12) and m["overshoots"] == 0


@pytest.mark.parametrize("last_inside", [True, False])
def test_irregular_samples_complete_the_dwell_at_the_first_sample_after_dwell_s(last_inside):
    # inside from 0.3 s; the first sample at or after 0.3 + 0.5 s is at 0.8 s
    t = np.array([0.0, 0.3, 0.55, 0.8, 1.2, 1.5])
    xy = _on_x([0.0, 0.5, 0.5, 0.5 if last_inside else 0.0, 0.0, 0.0])
    m = attempt_metrics(t, xy, TARGET, RADIUS, onset_s=0.0, timeout_s=1.5)
    assert m["acquired"] is last_inside
    if last_inside:
        assert m["acquired_at_s"] == 0.8 and m["duration_s"] == pytest.approx(0.8)


@pytest.mark.parametrize(
    ("position", "inside"),
    [((0.35, 0.0), True),       # 0.5 - 0.35 = 0.15000000000000002: the edge, inclusive
     ((0.5, 0.15), True),       # straight above the centre, exactly r
     ((0.3499, 0.0), False)],   # 0.1501 from the centre
    ids=["edge-x", "edge-y", "just-outside"],
)
def test_radius_edge_is_inside(position, inside):
    t = _times(101)
    xy = np.zeros((101, 2))
    xy[t > 0.15] = position
    m = attempt_metrics(t, xy, TARGET, 0.15, onset_s=0.0)
    assert m["acquired"] is inside
    if inside:
        assert m["completion_time_s"] == pytest.approx(0.2, abs=1e-12)


def test_onset_between_samples_and_samples_before_onset():
    # the cursor is at (0.1, 0) at 0.2 s (held at the onset 0.25 s); earlier samples ignored
    t = _times(20)
    xs = np.where(t < 0.15, -0.5, 0.1)
    xs[t > 0.55] = 0.5
    m = attempt_metrics(t, _on_x(xs), TARGET, RADIUS, onset_s=0.25)
    assert m["completion_time_s"] == pytest.approx(0.6 - 0.25, abs=1e-12)
    assert m["path_efficiency"] == pytest.approx((0.4 - 0.1) / 0.4, abs=1e-12)  # D = 0.4
    assert m["throughput_bps"] == pytest.approx(math.log2(0.4 / 0.2 + 1) / 0.35, abs=1e-12)


def test_inside_at_onset():
    t = _times(10)
    xy = np.tile(TARGET, (10, 1))
    m = attempt_metrics(t, xy, TARGET, RADIUS, onset_s=0.0)
    assert m["acquired"] is True and m["completion_time_s"] == 0.0
    assert m["path_efficiency"] is None and m["throughput_bps"] is None


def test_trace_ending_during_the_dwell_is_not_an_acquisition():
    t = _times(21)  # to 2.0 s
    xy = np.zeros((21, 2))
    xy[t > 1.75] = TARGET  # enters at 1.8 s, trace ends at 2.0 s
    m = attempt_metrics(t, xy, TARGET, RADIUS, onset_s=0.0, timeout_s=2.0)
    assert m["acquired"] is False and m["overshoots"] == 0


# --------------------------------------------------------------------------- attempt errors


def _ok() -> dict:
    return {"t_s": _times(101), "xy": _wander(), "target_xy": TARGET, "target_radius": RADIUS,
            "onset_s": 0.0}


@pytest.mark.parametrize(
    ("change", "match"),
    [
        ({"t_s": np.zeros((101, 1))}, r"'t_s' parameter: expected a non-empty 1-D array of times, but got shape \(101, 1\)"),
        ({"t_s": np.array([])}, r"but got shape \(0,\)"),
        ({"xy": np.zeros((101, 3))}, r"'xy' parameter: expected shape \(n_samples, 2\), but got \(101, 3\)"),
        ({"xy": np.zeros((100, 2))}, r"expected as many samples as 't_s' \(101\), but got 100"),
        ({"t_s": np.r_[np.nan, _times(100, t0=0.1)]}, r"expected finite times, but got 1 non-finite"),
        ({"xy": np.r_[[[np.inf, 0.0]], np.zeros((100, 2))]}, r"expected finite positions, but got 1 sample"),
        ({"t_s": np.r_[0.0, 0.0, _times(99, t0=0.2)]}, r"strictly increasing times, but t_s\[0\] = 0.0 is followed by t_s\[1\] = 0.0"),
        ({"target_xy": (0.5,)}, r"'target_xy' parameter: expected a finite \(x, y\) pair, but got \(0.5,\)"),
        ({"target_radius": 0.0}, r"'target_radius' parameter: expected a positive radius in cursor units, but got 0.0"),
        ({"target_radius": "big"}, r"'target_radius' parameter: expected a finite number, but got 'big'"),
        ({"onset_s": math.nan}, r"'onset_s' parameter: expected a finite number, but got nan"),
        ({"dwell_s": -0.5}, r"'dwell_s' parameter: expected a positive duration in s, but got -0.5"),
        ({"timeout_s": 0}, r"'timeout_s' parameter: expected a positive duration in s, but got 0"),
        ({"timeout_applies_to": "end"}, r"'timeout_applies_to' parameter: allowed values are 'acquisition', 'dwell_start', but got 'end'"),
        ({"onset_s": -1.0}, r"trace starts at 0.0 s, after the attempt starts \(-1.0 s\); include the last sample before it"),
        ({"timeout_s": 12.0}, r"trace ends at 10.0 s, before the attempt ends \(12.0 s\); pass the whole attempt or leave it out"),
    ],
    ids=["t-2d", "t-empty", "xy-3", "length", "t-nan", "xy-inf", "t-repeat", "target", "radius",
         "radius-str", "onset-nan", "dwell", "timeout", "rule", "starts-late", "ends-early"],
)
def test_attempt_errors(change, match):
    kwargs = {**_ok(), **change}
    with pytest.raises(AnalysisError, match=match):
        attempt_metrics(**kwargs)


# --------------------------------------------------------------------------- hold


def test_hold_with_known_mean_distance():
    t = _times(51)  # 0 .. 5.0 s
    xy = np.where((t < 2.45)[:, None], [0.06, 0.08], [0.0, -0.3])  # |xy| = 0.1, then 0.3
    m = hold_metrics(t, xy, 0.0, 5.0)
    assert m["mean_distance"] == pytest.approx(0.2, abs=1e-12)  # 2.5 s at 0.1, 2.5 s at 0.3
    assert m["max_distance"] == pytest.approx(0.3, abs=1e-15)
    assert m["duration_s"] == 5.0 and m["n_samples"] == 50


def test_hold_time_weighted_for_irregular_samples():
    # 0.1 for [0, 1) s, 0.2 for [1, 4) s, 0.4 for [4, 5] s: (0.1 + 0.6 + 0.4) / 5 = 0.22
    m = hold_metrics([0.0, 1.0, 4.0], [[0.1, 0.0], [0.0, 0.2], [-0.4, 0.0]], 0.0, 5.0)
    assert m["mean_distance"] == pytest.approx(0.22, abs=1e-12)
    assert m["max_distance"] == pytest.approx(0.4)


def test_hold_inside_a_longer_trace():
    t = _times(101)  # 0..10 s; hold 2.05..4.05: samples 2.0 (held), 2.1 .. 4.0
    xy = np.column_stack([t, np.zeros_like(t)])  # |xy| = t
    m = hold_metrics(t, xy, 2.05, 4.05)
    # piecewise constant: 2.0 for 0.05 s, 2.1..3.9 for 0.1 s each, 4.0 for 0.05 s
    expected = (2.0 * 0.05 + sum(2.0 + k / 10 for k in range(1, 20)) * 0.1 + 4.0 * 0.05) / 2.0
    assert m["mean_distance"] == pytest.approx(expected, abs=1e-9)
    assert m["max_distance"] == pytest.approx(4.0)


@pytest.mark.parametrize(
    ("start", "end", "match"),
    [(3.0, 3.0, r"'end_s' parameter: the hold must end after it starts \(start_s = 3.0\), but got end_s = 3.0"),
     (-1.0, 2.0, r"trace starts at 0.0 s, after the hold starts \(-1.0 s\)"),
     (0.0, 7.0, r"trace ends at 5.0 s, before the hold ends \(7.0 s\)"),
     (None, 2.0, r"'start_s' parameter: expected a finite number, but got None")],
    ids=["empty", "starts-late", "ends-early", "none"],
)
def test_hold_errors(start, end, match):
    with pytest.raises(AnalysisError, match=match):
        hold_metrics(_times(51), np.zeros((51, 2)), start, end)


# --------------------------------------------------------------------------- summary


def _attempts() -> pd.DataFrame:
    rows = []
    # S01 / nmf: 3 of 4 acquired; S01 / nmf-lr: 4 of 4; S02 / nmf: 1 of 2
    for subject, decoder, outcomes in [
        ("S01", "nmf", [(1.0, 0.4, 1, 2.0), (2.0, 0.6, 0, 1.0), (3.0, 0.5, 2, 0.5), None]),
        ("S01", "nmf-lr", [(1.0, 0.5, 0, 2.0), (1.0, 0.5, 1, 2.0), (2.0, 0.3, 0, 1.0), (2.0, 0.3, 1, 1.0)]),
        ("S02", "nmf", [(4.0, 0.2, 3, 0.25), None]),
    ]:
        for o in outcomes:
            if o is None:  # a timeout: path efficiency 0.1 and 5 overshoots
                rows.append({"subject": subject, "decoder": decoder, "acquired": False,
                             "completion_time_s": None, "path_efficiency": 0.1, "overshoots": 5,
                             "throughput_bps": None})
            else:
                rows.append({"subject": subject, "decoder": decoder, "acquired": True,
                             "completion_time_s": o[0], "path_efficiency": o[1],
                             "overshoots": o[2], "throughput_bps": o[3]})
    return pd.DataFrame(rows)


def test_summarise_attempts_by_hand():
    s = summarise_attempts(_attempts())
    assert list(s.columns) == ["subject", "decoder", *SUMMARY_COLUMNS]
    assert s[["subject", "decoder"]].values.tolist() == [["S01", "nmf"], ["S01", "nmf-lr"], ["S02", "nmf"]]
    np.testing.assert_array_equal(s["n_attempts"], [4, 4, 2])
    np.testing.assert_array_equal(s["n_acquired"], [3, 4, 1])
    np.testing.assert_allclose(s["acquisition_rate_pct"], [75.0, 100.0, 50.0])
    np.testing.assert_allclose(s["completion_time_s"], [2.0, 1.5, 4.0])
    np.testing.assert_allclose(s["path_efficiency_pct"], [50.0, 40.0, 20.0])
    np.testing.assert_allclose(s["overshoots"], [1.0, 0.5, 3.0])
    np.testing.assert_allclose(s["throughput_bps"], [3.5 / 3, 1.5, 0.25])


def test_summarise_attempts_including_failed():
    s = summarise_attempts(_attempts(), include_failed=True)
    np.testing.assert_allclose(s["path_efficiency_pct"], [40.0, 40.0, 15.0])  # (1.5 + 0.1) / 4
    np.testing.assert_allclose(s["overshoots"], [2.0, 0.5, 4.0])
    np.testing.assert_allclose(s["completion_time_s"], [2.0, 1.5, 4.0])  # acquired only anyway


def test_summarise_by_decoder_only_and_all_failed_group():
    df = _attempts()
    df.loc[df["subject"] == "S02", "acquired"] = False
    s = summarise_attempts(df, by="subject")
    assert s["subject"].tolist() == ["S01", "S02"]
    assert s["acquisition_rate_pct"].tolist() == [87.5, 0.0]
    assert math.isnan(s.loc[1, "completion_time_s"]) and math.isnan(s.loc[1, "throughput_bps"])


def test_summarise_from_attempt_metrics_output():
    m = attempt_metrics(_times(101), _wander(), TARGET, RADIUS, onset_s=0.0)
    s = summarise_attempts(pd.DataFrame([{"subject": "S01", "decoder": "nmf", **m}]))
    assert s.loc[0, "acquisition_rate_pct"] == 0.0 and s.loc[0, "n_attempts"] == 1


@pytest.mark.parametrize(
    ("df", "match"),
    [
        ([1, 2], r"'df' parameter: expected a pandas DataFrame of attempts, but got list"),
        (_attempts().drop(columns=["overshoots", "subject"]),
         r"lacks the column\(s\) \['subject', 'overshoots'\]"),
        (_attempts().iloc[:0], "The attempts table has no rows"),
        (_attempts().assign(acquired=["yes"] * 10), r"'acquired' column: expected True or False, but got \['yes', 'yes', 'yes'\]"),
        (_attempts().assign(overshoots=["two"] * 10), r"Invalid values in the 'overshoots' column: expected numbers or None"),
    ],
    ids=["not-df", "missing", "empty", "acquired", "metric"],
)
def test_summarise_errors(df, match):
    with pytest.raises(AnalysisError, match=match):
        summarise_attempts(df)


# --------------------------------------------------------------------------- comparison


def _five_subjects() -> pd.DataFrame:
    # acquisition rate: nmf-lr beats nmf by 1..5 points; differences by hand below
    nmf = [70.0, 72.0, 74.0, 76.0, 78.0]
    lr = [71.0, 74.0, 77.0, 80.0, 83.0]
    rows = [{"subject": f"S0{i + 1}", "decoder": "nmf", "acquisition_rate_pct": a,
             "completion_time_s": 3.0 - 0.1 * i} for i, a in enumerate(nmf)]
    rows += [{"subject": f"S0{i + 1}", "decoder": "nmf-lr", "acquisition_rate_pct": a,
              "completion_time_s": 2.0 + 0.2 * i} for i, a in enumerate(lr)]
    return pd.DataFrame(rows)


def test_compare_decoders_hand_computed():
    out = compare_decoders(_five_subjects(), "acquisition_rate_pct")
    assert list(out.columns) == list(COMPARISON_COLUMNS) and len(out) == 1
    row = out.iloc[0]
    assert (row["decoder_x"], row["decoder_y"], row["n"], row["df"]) == ("nmf", "nmf-lr", 5, 4)
    assert row["mean_x"] == pytest.approx(74.0) and row["mean_y"] == pytest.approx(77.0)
    # d = x - y = -(1, 2, 3, 4, 5): mean -3, SD sqrt(2.5), t = -3 / sqrt(2.5 / 5) = -3 sqrt(2)
    assert row["t"] == pytest.approx(-3 * math.sqrt(2), rel=1e-12)
    assert row["p_t"] == pytest.approx(2 * stats.t.sf(3 * math.sqrt(2), 4), rel=1e-9)
    # Wilcoxon, all 5 differences of one sign: W = 0, exact two-sided p = 2 / 2^5
    assert row["w_stat"] == 0.0 and row["p_wilcoxon"] == pytest.approx(0.0625)


def test_compare_decoders_table_i_layout_and_order():
    out = compare_decoders(_five_subjects(), ["acquisition_rate_pct", "completion_time_s"],
                           decoders=("nmf-lr", "nmf"))
    assert out["metric"].tolist() == ["acquisition_rate_pct", "completion_time_s"]
    assert out["decoder_x"].tolist() == ["nmf-lr"] * 2 and out["decoder_y"].tolist() == ["nmf"] * 2
    assert out.loc[0, "t"] == pytest.approx(3 * math.sqrt(2), rel=1e-12)


def test_compare_decoders_from_summary():
    summary = summarise_attempts(_attempts().assign(subject="S01"))  # one subject only
    with pytest.raises(StatsError, match="need at least 2 pairs, got 1"):
        compare_decoders(summary, "acquisition_rate_pct")


@pytest.mark.parametrize(
    ("summary", "kwargs", "match"),
    [
        ("x", {}, r"'summary' parameter: expected a pandas DataFrame, but got str"),
        (_five_subjects(), {"metric": "overshoot"}, r"lacks the column\(s\) \['overshoot'\]"),
        (pd.concat([_five_subjects(), _five_subjects().assign(decoder="lda")]), {},
         r"Column 'decoder' must hold exactly two decoders to compare, but it holds \['lda', 'nmf', 'nmf-lr'\]; pass decoders=\(x, y\)"),
        (_five_subjects(), {"decoders": ("nmf", "nmf")}, r"'decoders' parameter: expected two different levels"),
        (_five_subjects(), {"decoders": ("nmf", "svm")}, r"among \['nmf', 'nmf-lr'\], but got \('nmf', 'svm'\)"),
        (pd.concat([_five_subjects(), _five_subjects().iloc[:1]]), {},
         r"several rows for subject 'S01' and decoder 'nmf'; summarise with by=\('subject', 'decoder'\) first"),
        (_five_subjects().iloc[:-1], {}, r"Subject\(s\) \['S05'\] have no 'acquisition_rate_pct' value"),
        (_five_subjects().assign(acquisition_rate_pct=[np.nan] + [1.0] * 9), {},
         r"Subject\(s\) \['S01'\] have no 'acquisition_rate_pct' value for one of the decoders"),
    ],
    ids=["not-df", "metric", "three", "same", "unknown", "duplicate", "missing-row", "nan"],
)
def test_compare_errors(summary, kwargs, match):
    kwargs = {"metric": "acquisition_rate_pct", **kwargs}
    with pytest.raises(AnalysisError, match=match):
        compare_decoders(summary, **kwargs)


def test_docstring_examples_run():
    result = doctest.testmod(handlab.analysis.target_acquisition, optionflags=doctest.NORMALIZE_WHITESPACE)
    assert result.attempted >= 1 and result.failed == 0
