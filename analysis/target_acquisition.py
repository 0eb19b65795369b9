"""Metrics of the target-acquisition and balance tasks (paper 004, V-A, V-B, VI).

The cursor trace of an attempt is a sequence of samples ``(t_s[i], xy[i])`` on the session
clock, the instants at which the control loop computed and showed the cursor. A dwell is
checked at the samples, as the live ``reach-target`` trial kind checks it: it starts at the
first sample inside the target and is complete at the first later sample at least ``dwell_s``
after it, provided that this sample and every sample in between are inside (so a 0.5 s dwell
at 50 Hz takes 26 inside samples); the online and the offline decisions therefore agree.
Between samples the position is held (the screen shows the last one): the position at the
onset is the last sample at or before it, the path travelled is the sum of the jumps between
consecutive samples, and time averages weigh each sample by the time until the next one.

Distances are in the units of the cursor plane (the control range is the unit circle), times
in seconds. A position is *inside* the target when its distance from the target centre is at
most ``target_radius`` (the edge counts as inside, within 1e-9 to absorb rounding).

Ambiguities settled here (the paper defines none of its metrics precisely):

* Deadline. The paper's target disappears when it is "not acquired during the first 10 s",
  and the live trial kind stops the attempt at ``onset + timeout``: the successful dwell must
  be *complete* by then (default, ``timeout_applies_to="acquisition"``). The looser reading
  in which the dwell need only *start* before the deadline is ``"dwell_start"``. The two
  differ only for traces that continue past the deadline, as a whole trial's trace does (the
  cursor keeps moving during the rest between targets); there the default agrees with the
  online decision.
* Dwell boundary. Because both ends are checked, an overlap the screen *showed* for exactly
  ``dwell_s`` (inside samples from ``start`` to ``start + dwell_s - dt``, outside at
  ``start + dwell_s``) is not an acquisition: it takes one sample more. This is the live
  loop's rule; change both or neither.
* Path efficiency. A dwell starts at the target's edge, so the path to it can be shorter than
  the distance to the centre; the straight-line distance used is therefore the one to the
  nearest point of the target, ``D - r``, which keeps the efficiency in [0, 1] and gives 1.0
  for a straight path (see :func:`attempt_metrics`).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from typing import Any, Literal

import numpy as np
import pandas as pd

from handlab.analysis.errors import AnalysisError
from handlab.analysis.stats import paired_tests

__all__ = [
    "ATTEMPT_KEYS",
    "COMPARISON_COLUMNS",
    "SUMMARY_COLUMNS",
    "attempt_metrics",
    "compare_decoders",
    "hold_metrics",
    "summarise_attempts",
]

logger = logging.getLogger(__name__)

#: Keys of the dict returned by :func:`attempt_metrics`.
ATTEMPT_KEYS: tuple[str, ...] = (
    "acquired", "completion_time_s", "acquired_at_s", "path_efficiency", "overshoots",
    "throughput_bps", "duration_s",
)
#: Metric columns of :func:`summarise_attempts` (after the grouping columns).
SUMMARY_COLUMNS: tuple[str, ...] = (
    "n_attempts", "n_acquired", "acquisition_rate_pct", "completion_time_s",
    "path_efficiency_pct", "overshoots", "throughput_bps",
)
#: Columns of :func:`compare_decoders`.
COMPARISON_COLUMNS: tuple[str, ...] = (
    "metric", "decoder_x", "decoder_y", "n", "mean_x", "sd_x", "mean_y", "sd_y", "t", "df",
    "p_t", "w_stat", "p_wilcoxon",
)

#: Distances within this of the target radius count as on the edge (inside).
_EDGE_EPS = 1e-9
#: Times closer than this (s) count as equal (rounding of ``t0 + i / rate``).
_TIME_EPS_S = 1e-9
_DEADLINE_RULES = ("acquisition", "dwell_start")


# --------------------------------------------------------------------------- validation


def _check_finite(name: str, value: Any) -> float:
    try:
        out = float(value)
        ok = math.isfinite(out) and not isinstance(value, bool)
    except (TypeError, ValueError):
        ok = False
    if not ok:
        raise AnalysisError(f"Invalid value for the {name!r} parameter: expected a finite "
                            f"number, but got {value!r}.")
    return out


def _check_positive(name: str, value: Any, unit: str) -> float:
    out = _check_finite(name, value)
    if out <= 0:
        raise AnalysisError(f"Invalid value for the {name!r} parameter: expected a positive "
                            f"{unit}, but got {value!r}.")
    return out


def _check_trace(t_s: Any, xy: Any) -> tuple[np.ndarray, np.ndarray, float]:
    """Validated times, positions and the median sampling interval (0 for one sample)."""
    t = np.asarray(t_s, dtype=np.float64)
    p = np.asarray(xy, dtype=np.float64)
    if t.ndim != 1 or len(t) < 1:
        raise AnalysisError(f"Invalid value for the 't_s' parameter: expected a non-empty 1-D "
                            f"array of times, but got shape {t.shape}.")
    if p.ndim != 2 or p.shape[1] != 2:
        raise AnalysisError(f"Invalid value for the 'xy' parameter: expected shape "
                            f"(n_samples, 2), but got {p.shape}.")
    if len(p) != len(t):
        raise AnalysisError(f"Invalid value for the 'xy' parameter: expected as many samples "
                            f"as 't_s' ({len(t)}), but got {len(p)}.")
    if not np.all(np.isfinite(t)):
        raise AnalysisError("Invalid value for the 't_s' parameter: expected finite times, "
                            f"but got {int(np.sum(~np.isfinite(t)))} non-finite value(s).")
    if not np.all(np.isfinite(p)):
        raise AnalysisError("Invalid value for the 'xy' parameter: expected finite positions, "
                            f"but got {int(np.sum(~np.isfinite(p).all(axis=1)))} sample(s) "
                            "with non-finite values.")
    dt = np.diff(t)
    if np.any(dt <= 0):
        i = int(np.argmax(dt <= 0))
        raise AnalysisError(f"Invalid value for the 't_s' parameter: expected strictly "
                            f"increasing times, but t_s[{i}] = {float(t[i])!r} is followed by "
                            f"t_s[{i + 1}] = {float(t[i + 1])!r}.")
    return t, p, float(np.median(dt)) if len(dt) else 0.0


def _check_covers(t: np.ndarray, dt: float, start_s: float, end_s: float, what: str) -> None:
    """The trace must start by ``start_s`` and end by ``end_s``, each within one sample."""
    tol = dt + _TIME_EPS_S
    if t[0] > start_s + tol:
        raise AnalysisError(f"The cursor trace starts at {float(t[0])!r} s, after the {what} "
                            f"starts ({start_s!r} s); include the last sample before it.")
    if t[-1] < end_s - tol:
        raise AnalysisError(f"The cursor trace ends at {float(t[-1])!r} s, before the {what} "
                            f"ends ({end_s!r} s); pass the whole {what} or leave it out.")


# --------------------------------------------------------------------------- one attempt


def attempt_metrics(
    t_s: np.ndarray,
    xy: np.ndarray,
    target_xy: Sequence[float] | np.ndarray,
    target_radius: float,
    onset_s: float,
    *,
    dwell_s: float = 0.5,
    timeout_s: float = 10.0,
    timeout_applies_to: Literal["acquisition", "dwell_start"] = "acquisition",
) -> dict[str, Any]:
    """Outcome of one target-acquisition attempt from its cursor trace.

    Parameters
    ----------
    t_s : ndarray, shape (n_samples,)
        Sample times on the session clock, s, strictly increasing. The trace must start no
        later than one (median) sampling interval after ``onset_s`` (the last sample before
        the onset gives the position at the onset) and, unless the target is acquired, end
        no earlier than one interval before ``onset_s + timeout_s``. Samples before the onset
        are ignored except for that position.
    xy : ndarray, shape (n_samples, 2)
        Cursor position, units of the control plane (range = unit circle).
    target_xy : array_like, shape (2,)
        Target centre, same units.
    target_radius : float
        Target radius r, > 0, same units.
    onset_s : float
        Time the target appeared, s.
    dwell_s : float, default 0.5
        Continuous time inside the target that acquires it, s, > 0.
    timeout_s : float, default 10.0
        Time after the onset by which the attempt must succeed, s, > 0.
    timeout_applies_to : {"acquisition", "dwell_start"}, default "acquisition"
        Whether the successful dwell must be *complete* by ``onset_s + timeout_s`` (the paper
        and the live task, where the target disappears at the timeout) or only *start*
        before it (see the module notes).

    Returns
    -------
    dict
        ``acquired`` : bool
            The cursor was inside the target (distance <= r) at every sample from an entry
            (at or after the onset) to a sample at least ``dwell_s`` later, within the
            deadline (see ``timeout_applies_to``).
        ``completion_time_s`` : float or None
            Onset to the *start* of the successful dwell, s (the paper's completion time;
            the dwell itself is not included). None if not acquired.
        ``acquired_at_s`` : float or None
            End of the successful dwell on the session clock, s: the first sample at or after
            ``start + dwell_s`` (exactly ``start + dwell_s`` on a regular grid), the tick at
            which the live loop declares the acquisition.
        ``path_efficiency`` : float or None
            Net progress towards the target divided by the path length L, in [0, 1]. L is the
            sum of the cursor's jumps from its position at the onset to the first sample of
            the successful dwell, or, if not acquired, to the last sample at or before the
            deadline. The progress is ``max(D - max(d_end, r), 0)``, with D the distance from
            the onset position to the target centre and d_end that of the last position of
            the path: for an acquired target it is ``D - r``, the straight-line distance to the
            target's nearest point (a straight path scores 1.0); for a failed attempt, how
            much closer to the target the cursor ended. None when L = 0.
        ``overshoots`` : int
            Number of times the cursor left the target, from the onset to the start of the
            successful dwell (or to the deadline): entering then leaving counts one; the final
            entry that completes the dwell is not an overshoot.
        ``throughput_bps`` : float or None
            Fitts throughput ID / completion time in bits/s, with the Shannon index of
            difficulty ID = log2(D / W + 1), D the distance from the onset position to the
            target centre and W = 2 r. None if not acquired or the completion time is 0.
        ``duration_s`` : float
            Onset to the end of the attempt, s: ``acquired_at_s - onset_s`` if acquired, else
            ``timeout_s``.

    Raises
    ------
    AnalysisError
        Malformed or unsorted trace, non-finite or non-positive parameters, an unknown
        ``timeout_applies_to``, or a trace that does not cover the attempt.

    Examples
    --------
    >>> t = np.arange(0.0, 3.0, 0.1)
    >>> xy = np.column_stack([np.minimum(t, 1.0) * 0.5, np.zeros_like(t)])  # straight to (0.5, 0)
    >>> m = attempt_metrics(t, xy, (0.5, 0.0), 0.1, onset_s=0.0)
    >>> m["acquired"], round(m["completion_time_s"], 3), round(m["path_efficiency"], 3)
    (True, 0.8, 1.0)
    """
    t, p, dt = _check_trace(t_s, xy)
    target = np.asarray(target_xy, dtype=np.float64)
    if target.shape != (2,) or not np.all(np.isfinite(target)):
        raise AnalysisError(f"Invalid value for the 'target_xy' parameter: expected a finite "
                            f"(x, y) pair, but got {target_xy!r}.")
    radius = _check_positive("target_radius", target_radius, "radius in cursor units")
    onset = _check_finite("onset_s", onset_s)
    dwell = _check_positive("dwell_s", dwell_s, "duration in s")
    timeout = _check_positive("timeout_s", timeout_s, "duration in s")
    if timeout_applies_to not in _DEADLINE_RULES:
        raise AnalysisError(f"Invalid value for the 'timeout_applies_to' parameter: allowed "
                            f"values are 'acquisition', 'dwell_start', but got "
                            f"{timeout_applies_to!r} instead.")
    deadline = onset + timeout
    _check_covers(t, dt, onset, onset, "attempt")  # the start; the end is checked below

    i0 = max(int(np.searchsorted(t, onset + _TIME_EPS_S, side="right")) - 1, 0)
    times = t[i0:].copy()
    times[0] = onset  # sample and hold: the position at the onset
    pos = p[i0:]
    dist = np.hypot(pos[:, 0] - target[0], pos[:, 1] - target[1])
    inside = dist <= radius + _EDGE_EPS
    found = _successful_dwell(times, inside, dwell, deadline, timeout_applies_to)
    start_idx = None if found is None else found[0]
    d0 = float(dist[0])
    if start_idx is None:
        _check_covers(t, dt, onset, deadline, "attempt")
        last = int(np.searchsorted(times, deadline + _TIME_EPS_S, side="right")) - 1
        end_idx, acquired = last, False
    else:
        end_idx, acquired = start_idx, True

    steps = np.hypot(np.diff(pos[: end_idx + 1, 0]), np.diff(pos[: end_idx + 1, 1]))
    length = float(np.sum(steps))
    progress = max(d0 - max(float(dist[end_idx]), radius), 0.0)
    efficiency = min(progress / length, 1.0) if length > 0 else None  # min: rounding only
    exits = int(np.count_nonzero(inside[: end_idx] & ~inside[1 : end_idx + 1]))

    if not acquired:
        logger.debug("target at %s not acquired within %s s of %s s", target, timeout, onset)
        return {"acquired": False, "completion_time_s": None, "acquired_at_s": None,
                "path_efficiency": efficiency, "overshoots": exits, "throughput_bps": None,
                "duration_s": timeout}
    start = float(times[start_idx])
    completion = start - onset
    index_of_difficulty = math.log2(d0 / (2.0 * radius) + 1.0)
    acquired_at = float(times[found[1]])
    return {"acquired": True, "completion_time_s": completion, "acquired_at_s": acquired_at,
            "path_efficiency": efficiency, "overshoots": exits,
            "throughput_bps": index_of_difficulty / completion if completion > 0 else None,
            "duration_s": acquired_at - onset}


def _successful_dwell(times: np.ndarray, inside: np.ndarray, dwell: float, deadline: float,
                      rule: str) -> tuple[int, int] | None:
    """(first sample, completing sample) of the first complete dwell, or None."""
    entries = np.flatnonzero(inside & ~np.concatenate([[False], inside[:-1]]))
    for j in entries:
        start = float(times[j])
        if start >= deadline - _TIME_EPS_S:
            return None
        k = j + int(np.searchsorted(times[j:], start + dwell - _TIME_EPS_S))
        if k >= len(times):
            return None  # the trace ends before this (or any later) dwell could complete
        if not np.all(inside[j : k + 1]):
            continue  # a sample up to start + dwell is outside: interrupted
        if rule == "acquisition" and times[k] > deadline + _TIME_EPS_S:
            return None
        return int(j), int(k)
    return None


# --------------------------------------------------------------------------- balance test


def hold_metrics(t_s: np.ndarray, xy: np.ndarray, start_s: float, end_s: float) -> dict[str, Any]:
    """Distance of the cursor from the origin while the subject holds it there (balance test).

    Parameters
    ----------
    t_s : ndarray, shape (n_samples,)
        Sample times, s, strictly increasing; the trace must cover ``[start_s, end_s]`` to
        within one (median) sampling interval at each end.
    xy : ndarray, shape (n_samples, 2)
        Cursor position, units of the control plane (range = unit circle: 0 best, 1 worst).
    start_s, end_s : float
        The hold, s, ``end_s > start_s`` (the paper: 5 s).

    Returns
    -------
    dict
        ``mean_distance`` : float
            Time-weighted mean of ``|xy|`` over ``[start_s, end_s]`` with the sample-and-hold
            reading of the trace (each sample weighs the time until the next sample, clipped
            to the hold); for a regular trace starting at ``start_s`` this is the plain mean
            of the samples in ``[start_s, end_s)``.
        ``max_distance`` : float
            Largest ``|xy|`` shown during the hold.
        ``duration_s`` : float
            ``end_s - start_s``.
        ``n_samples`` : int
            Number of samples that are shown during the hold.

    Raises
    ------
    AnalysisError
        Malformed trace, non-finite bounds, ``end_s <= start_s``, or a trace that does not
        cover the hold.
    """
    t, p, dt = _check_trace(t_s, xy)
    start = _check_finite("start_s", start_s)
    end = _check_finite("end_s", end_s)
    if not end > start:
        raise AnalysisError(f"Invalid value for the 'end_s' parameter: the hold must end after "
                            f"it starts (start_s = {start_s!r}), but got end_s = {end_s!r}.")
    _check_covers(t, dt, start, end, "hold")
    i0 = max(int(np.searchsorted(t, start + _TIME_EPS_S, side="right")) - 1, 0)
    i1 = int(np.searchsorted(t, end - _TIME_EPS_S, side="left"))  # first sample at/after end
    i1 = max(i1, i0 + 1)
    shown_from = np.clip(t[i0:i1], start, end)
    shown_from[0] = start
    shown_to = np.append(shown_from[1:], end)
    weights = shown_to - shown_from
    dist = np.hypot(p[i0:i1, 0], p[i0:i1, 1])
    return {"mean_distance": float(np.sum(dist * weights) / (end - start)),
            "max_distance": float(np.max(dist)), "duration_s": end - start,
            "n_samples": int(i1 - i0)}


# --------------------------------------------------------------------------- tables


def summarise_attempts(
    df: pd.DataFrame,
    *,
    by: Sequence[str] = ("subject", "decoder"),
    include_failed: bool = False,
) -> pd.DataFrame:
    """Per-subject x decoder summary of the attempts (the rows of the paper's Table I).

    Parameters
    ----------
    df : pandas.DataFrame
        One row per attempt: the ``by`` columns and the keys of :func:`attempt_metrics`
        (``acquired`` bool; ``completion_time_s``, ``path_efficiency``, ``overshoots``,
        ``throughput_bps`` numbers, None/NaN where undefined).
    by : sequence of str, default ("subject", "decoder")
        Grouping columns. ``("decoder", "angle_rad", "distance")`` gives the per-target
        acquisition map of the paper's Fig. 7.
    include_failed : bool, default False
        Average path efficiency and overshoots over every attempt rather than over the
        acquired ones only (completion time and throughput exist only for acquired ones).

    Returns
    -------
    pandas.DataFrame
        One row per group, sorted by the ``by`` columns, with those columns then
        :data:`SUMMARY_COLUMNS`: ``n_attempts``, ``n_acquired``, ``acquisition_rate_pct``
        (100 n_acquired / n_attempts), and the means ``completion_time_s`` (s),
        ``path_efficiency_pct`` (%), ``overshoots`` and ``throughput_bps`` (bits/s); NaN
        where a group has no acquired attempt.

    Raises
    ------
    AnalysisError
        Not a DataFrame, no rows, missing columns, or an ``acquired`` column that is not
        boolean.
    """
    if not isinstance(df, pd.DataFrame):
        raise AnalysisError(f"Invalid value for the 'df' parameter: expected a pandas "
                            f"DataFrame of attempts, but got {type(df).__name__}.")
    by = [by] if isinstance(by, str) else list(by)
    metrics = ["completion_time_s", "path_efficiency", "overshoots", "throughput_bps"]
    missing = [c for c in [*by, "acquired", *metrics] if c not in df.columns]
    if missing:
        raise AnalysisError(f"The attempts table lacks the column(s) {missing}; it has "
                            f"{list(map(str, df.columns))}.")
    if len(df) == 0:
        raise AnalysisError("The attempts table has no rows.")
    acquired = df["acquired"]
    if not pd.api.types.is_bool_dtype(acquired):
        bad = acquired[~acquired.isin([True, False])]
        if len(bad) or acquired.isna().any():
            raise AnalysisError(f"Invalid values in the 'acquired' column: expected True or "
                                f"False, but got {bad.head(3).tolist()}.")
        acquired = acquired.astype(bool)
    data = pd.DataFrame({c: df[c] for c in by})
    data["acquired"] = acquired.to_numpy()
    for c in metrics:
        try:
            data[c] = pd.to_numeric(df[c], errors="raise").astype(float).to_numpy()
        except (TypeError, ValueError) as err:
            raise AnalysisError(f"Invalid values in the {c!r} column: expected numbers or "
                                f"None, but {err}.") from err
    acquired_only = ["completion_time_s", "throughput_bps"]
    if not include_failed:
        acquired_only += ["path_efficiency", "overshoots"]
    data.loc[~data["acquired"], acquired_only] = np.nan
    grouped = data.groupby(by, sort=True, observed=True, dropna=False)
    out = grouped.agg(n_attempts=("acquired", "size"), n_acquired=("acquired", "sum"),
                      completion_time_s=("completion_time_s", "mean"),
                      path_efficiency=("path_efficiency", "mean"),
                      overshoots=("overshoots", "mean"),
                      throughput_bps=("throughput_bps", "mean")).reset_index()
    out["n_acquired"] = out["n_acquired"].astype(int)
    out["acquisition_rate_pct"] = 100.0 * out["n_acquired"] / out["n_attempts"]
    out["path_efficiency_pct"] = 100.0 * out["path_efficiency"]
    return out[[*by, *SUMMARY_COLUMNS]]


def compare_decoders(
    summary: pd.DataFrame,
    metric: str | Sequence[str],
    *,
    decoders: Sequence[Any] | None = None,
    subject: str = "subject",
    decoder: str = "decoder",
) -> pd.DataFrame:
    """Paired comparison of two decoders across subjects (the paper's Table I layout).

    Parameters
    ----------
    summary : pandas.DataFrame
        One row per subject x decoder, e.g. from :func:`summarise_attempts`.
    metric : str or sequence of str
        Column(s) to compare, e.g. ``"acquisition_rate_pct"``; one output row each.
    decoders : pair, optional
        ``(x, y)``: the two levels of the ``decoder`` column, in the order of the output.
        Default: the two levels present, sorted.
    subject, decoder : str
        Names of the subject and condition columns. ``decoder="compensation"`` compares
        posture compensation off/on in the balance test the same way.

    Returns
    -------
    pandas.DataFrame
        Columns :data:`COMPARISON_COLUMNS`: ``metric``, ``decoder_x``, ``decoder_y`` and the
        fields of :func:`handlab.analysis.stats.paired_tests` (``n`` subjects, mean and sample SD of
        each decoder, paired t-test ``t``, ``df``, ``p_t``, Wilcoxon signed-rank ``w_stat``,
        ``p_wilcoxon``; all two-sided). With 5 subjects the exact Wilcoxon p-value cannot be
        below 0.0625.

    Raises
    ------
    AnalysisError
        Missing columns, not exactly two decoders, several rows per subject x decoder, or a
        subject without a value for one of the decoders.
    analysis.stats.StatsError
        From :func:`~handlab.analysis.stats.paired_tests`, e.g. fewer than 2 subjects.
    """
    if not isinstance(summary, pd.DataFrame):
        raise AnalysisError(f"Invalid value for the 'summary' parameter: expected a pandas "
                            f"DataFrame, but got {type(summary).__name__}.")
    metrics = [metric] if isinstance(metric, str) else list(metric)
    missing = [c for c in [subject, decoder, *metrics] if c not in summary.columns]
    if missing:
        raise AnalysisError(f"The summary table lacks the column(s) {missing}; it has "
                            f"{list(map(str, summary.columns))}.")
    present = sorted(pd.unique(summary[decoder]).tolist(), key=str)
    if decoders is None:
        if len(present) != 2:
            raise AnalysisError(f"Column {decoder!r} must hold exactly two decoders to compare, "
                                f"but it holds {present}; pass decoders=(x, y).")
        pair = present
    else:
        pair = list(decoders)
        absent = [d for d in pair if d not in present]
        if len(pair) != 2 or pair[0] == pair[1] or absent:
            raise AnalysisError(f"Invalid value for the 'decoders' parameter: expected two "
                                f"different levels of {decoder!r} among {present}, but got "
                                f"{decoders!r}.")
    rows = summary[summary[decoder].isin(pair)]
    dup = rows.duplicated([subject, decoder])
    if dup.any():
        first = rows.loc[dup, [subject, decoder]].iloc[0].tolist()
        raise AnalysisError(f"The summary has several rows for {subject} {first[0]!r} and "
                            f"{decoder} {first[1]!r}; summarise with by=({subject!r}, "
                            f"{decoder!r}) first.")
    results = []
    for m in metrics:
        wide = rows.pivot(index=subject, columns=decoder, values=m).reindex(columns=pair)
        incomplete = wide.index[wide.isna().any(axis=1)].tolist()
        if incomplete:
            raise AnalysisError(f"Subject(s) {incomplete} have no {m!r} value for one of the "
                                f"decoders {pair}; a paired test needs both (drop them "
                                "explicitly if that is intended).")
        tests = paired_tests(wide[pair[0]].to_numpy(float), wide[pair[1]].to_numpy(float))
        results.append({"metric": m, "decoder_x": pair[0], "decoder_y": pair[1], **tests})
    return pd.DataFrame(results, columns=list(COMPARISON_COLUMNS))
