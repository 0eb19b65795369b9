"""Report sections of the cursor tasks: target acquisition and the balance test.

Section ``target-acquisition`` (trial kind ``reach-target``): mean ± SD over subjects per
decoder, with a paired t-test and a Wilcoxon test across subjects when there are two decoders,
for acquisition rate, path efficiency, completion time, overshoot and Fitts throughput (the
layout of the paper's Table I); the per-target acquisition map (every direction x distance of
the data, colour = fraction acquired); cursor paths of a few attempts.

Section ``balance`` (trial kind ``hold-posture``): mean distance of the cursor from the origin
± SD per forearm angle, compensation off and on, paired p (the layout of the paper's Table II),
and a figure.

Decoders, distances, targets and angles are those of the data, in the protocol's order where it
gives one; a decoder is named by its kind (``supervised-nmf`` -> NMF, ``nmf-lr`` -> NMF + LR)
or else by its name in the protocol.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
import pandas as pd

from handlab.analysis.apa import format_p
from handlab.analysis.errors import AnalysisError
from handlab.analysis.render import Block, heading, paragraph
from handlab.analysis.sections import ReportContext
from handlab.analysis.stats import StatsError, paired_tests
from handlab.sessions.store import StoreReader

__all__ = ["target_acquisition_section", "balance_section", "decoder_table", "balance_table"]

_REACH = "reach-target"
_HOLD = "hold-posture"
#: Display names of decoder kinds.
_DECODER_KIND_NAMES = {"supervised-nmf": "NMF", "nmf-lr": "NMF + LR"}
#: metric column -> (label, scale, decimals)
_TA_METRICS = {"acquisition_rate": ("Acquisition rate (%)", 100.0, 2),
               "path_efficiency": ("Path efficiency (%)", 100.0, 2),
               "completion_time_s": ("Completion time (s)", 1.0, 2),
               "overshoots": ("Overshoot", 1.0, 2),
               "throughput_bps": ("Throughput (bit/s)", 1.0, 2)}


def _mean_sd(v: pd.Series | np.ndarray, scale: float, decimals: int) -> str:
    x = np.asarray(v, dtype=float) * scale
    x = x[np.isfinite(x)]
    if len(x) == 0:
        return "-"
    if len(x) == 1:
        return f"{x[0]:.{decimals}f}"
    return f"{x.mean():.{decimals}f} ± {x.std(ddof=1):.{decimals}f}"


def _p_text(x: np.ndarray, y: np.ndarray) -> tuple[str, str]:
    try:
        res = paired_tests(x, y)
    except (StatsError, ValueError) as exc:
        return f"not computable ({exc})", "-"
    pt, pw = res["p_t"], res["p_wilcoxon"]
    return (format_p(pt) if pt == pt else "-", format_p(pw) if pw == pw else "-")


def _ordered(preferred: Sequence, present: Sequence) -> list:
    """The values of ``present`` (each once), those of ``preferred`` first in its order, then
    the others in first-seen order."""
    have = list(dict.fromkeys(present))
    return [v for v in preferred if v in have] + [v for v in have if v not in preferred]


def decoder_table(trials: pd.DataFrame, decoders: Sequence[str] | None = None,
                  names: Mapping[str, str] | None = None) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Per subject x decoder means of the target-acquisition metrics, and the Table I rows.

    Parameters
    ----------
    trials : DataFrame
        ``reach-target`` rows of :func:`handlab.analysis.store_io.trials_table` (``subject, decoder,
        acquired, path_efficiency, completion_time_s, overshoots, throughput_bps``).
    decoders : sequence of str, optional
        Column order of the decoders (e.g. the protocol's factor order); decoders of the data
        not listed follow in first-seen order.
    names : mapping, optional
        Decoder -> name in the table header (default: the decoder itself).

    Returns
    -------
    per_subject : DataFrame
        Columns ``subject, decoder, acquisition_rate`` (fraction), ``path_efficiency``
        (fraction, acquired attempts), ``completion_time_s`` (acquired), ``overshoots``
        (acquired), ``throughput_bps`` (acquired), ``n_attempts``.
    table : DataFrame
        One row per metric: ``metric``, one ``mean ± SD`` column per decoder and, with exactly
        two decoders, ``p (t-test)`` and ``p (Wilcoxon)`` — paired across subjects.

    Raises
    ------
    AnalysisError
        ``trials`` is empty.
    """
    if trials.empty:
        raise AnalysisError("the store has no completed target-acquisition (reach-target) "
                            "attempts")
    names = dict(names or {})
    ta = trials
    acq = ta[ta["acquired"] == 1]
    per = ta.groupby(["subject", "decoder"]).agg(acquisition_rate=("acquired", "mean"),
                                                 n_attempts=("acquired", "size"))
    means = acq.groupby(["subject", "decoder"])[["path_efficiency", "completion_time_s",
                                                 "overshoots", "throughput_bps"]].mean()
    per = per.join(means).reset_index()
    order = _ordered(list(decoders or []), list(ta["decoder"]))
    rows = []
    for col, (label, scale, dec) in _TA_METRICS.items():
        row = {"metric": label}
        wide = per.pivot(index="subject", columns="decoder", values=col)
        for d in order:
            row[names.get(d, d)] = _mean_sd(wide[d], scale, dec)
        if len(order) == 2:
            both = wide[order].dropna()
            row["p (t-test)"], row["p (Wilcoxon)"] = _p_text(both[order[0]].to_numpy(),
                                                             both[order[1]].to_numpy())
        rows.append(row)
    return per, pd.DataFrame(rows)


def balance_table(trials: pd.DataFrame) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Per subject x angle x compensation mean distance, and the Table II rows.

    Parameters
    ----------
    trials : DataFrame
        ``hold-posture`` rows of :func:`handlab.analysis.store_io.trials_table` (``subject,
        angle_rad, compensation, mean_distance``).

    Returns
    -------
    per_subject : DataFrame
        Columns ``subject, angle_rad, compensation, mean_distance``.
    table : DataFrame
        One row per forearm angle present, increasing: ``forearm angle``, ``compensation
        off``, ``compensation on`` (mean ± SD over subjects) and, where both were measured,
        ``p (t-test)``, ``p (Wilcoxon)`` paired across subjects.

    Raises
    ------
    AnalysisError
        No row has a mean distance.
    """
    holds = trials.dropna(subset=["mean_distance"]) if "mean_distance" in trials else trials
    if holds.empty:
        raise AnalysisError("the store has no completed hold-posture attempts")
    per = holds.groupby(["subject", "angle_rad", "compensation"], as_index=False)[
        "mean_distance"].mean()
    rows = []
    for angle in sorted(per["angle_rad"].unique()):
        w = per[per["angle_rad"] == angle].pivot(index="subject", columns="compensation",
                                                 values="mean_distance")
        row = {"forearm angle": f"γ ≈ {_angle_text(angle)}",
               "compensation off": _mean_sd(w.get("off", pd.Series(dtype=float)), 1.0, 2),
               "compensation on": _mean_sd(w.get("on", pd.Series(dtype=float)), 1.0, 2)}
        if {"off", "on"} <= set(w.columns):
            both = w[["off", "on"]].dropna()
            row["p (t-test)"], row["p (Wilcoxon)"] = _p_text(both["off"].to_numpy(),
                                                             both["on"].to_numpy())
        rows.append(row)
    return per, pd.DataFrame(rows)


def _angle_text(a: float) -> str:
    for frac, text in ((0.0, "0"), (0.25, "π/4"), (0.5, "π/2")):
        if abs(a - frac * math.pi) < 1e-3:
            return text
    return f"{a:.2f} rad"


def _table_block(df: pd.DataFrame, caption: str) -> Block:
    return Block("table", text=caption, header=list(df.columns),
                 rows=[[str(v) for v in r] for r in df.itertuples(index=False)])


def _acquisition_map(ta: pd.DataFrame, decoders: list[str], names: Mapping[str, str],
                     path: Path) -> Path:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.patches import Circle

    fig = Figure(figsize=(5.2 * len(decoders), 5.0))
    FigureCanvasAgg(fig)
    for i, d in enumerate(decoders):
        ax = fig.add_subplot(1, len(decoders), i + 1)
        g = ta[ta["decoder"] == d].groupby(["target_angle_rad", "distance"])["acquired"].mean()
        x = [r * math.cos(a) for a, r in g.index]
        y = [r * math.sin(a) for a, r in g.index]
        sc = ax.scatter(x, y, c=g.to_numpy(), cmap="RdYlGn", vmin=0, vmax=1, s=120,
                        edgecolors="k", linewidths=0.5)
        ax.add_patch(Circle((0, 0), 1.0, fill=False, ls=":", color="grey"))
        ax.set_xlim(-1.15, 1.15)
        ax.set_ylim(-1.15, 1.15)
        ax.set_aspect("equal")
        ax.set_title(f"{names.get(d, d)}")
        ax.set_xlabel("DoF 1 (fraction of range)")
        if i == 0:
            ax.set_ylabel("DoF 2 (fraction of range)")
    fig.colorbar(sc, ax=fig.axes, shrink=0.8, label="fraction acquired")
    fig.suptitle(f"Fig. 7 - acquisition per target ({ta['target_angle_rad'].nunique()} "
                 f"directions x {ta['distance'].nunique()} distances)")
    fig.savefig(path, dpi=110)
    return path


def _paths_figure(reader: StoreReader, decoders: list[str], names: Mapping[str, str],
                  path: Path, n_attempts: int = 6) -> tuple[Path, float]:
    """Cursor paths of the first trial per decoder at the largest distance; returns the path
    of the figure and that distance."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.patches import Circle

    atts = [a for a in reader.attempts("completed") if a["kind"] == _REACH]
    results = {a["id"]: reader.results(a["id"]) for a in atts}
    atts = [a for a in atts if results[a["id"]]]
    farthest = max(float(res["distance"]) for a in atts for res in results[a["id"]])
    first = {}
    for a in atts:  # the first subject's trial at the largest distance, per decoder
        res0 = results[a["id"]][0]
        key = a["conditions"].get("decoder", res0.get("decoder"))
        if key not in first and math.isclose(float(res0["distance"]), farthest):
            first[key] = a
    fig = Figure(figsize=(5.2 * max(1, len(first)), 5.0))
    FigureCanvasAgg(fig)
    shown = [(d, first[d]) for d in _ordered(decoders, list(first))]
    for i, (dec, a) in enumerate(shown):
        ax = fig.add_subplot(1, len(first), i + 1)
        cur = reader.stream(a["id"], "cursor")
        for res in results[a["id"]][:n_attempts]:
            m = (cur.t_s >= res["onset_s"]) & (cur.t_s <= res["end_s"])
            ax.plot(cur.data[m, 0], cur.data[m, 1], lw=0.8)
            tx = res["distance"] * math.cos(res["target_angle_rad"])
            ty = res["distance"] * math.sin(res["target_angle_rad"])
            ax.add_patch(Circle((tx, ty), res["target_radius"], fill=False,
                                color="green" if res["acquired_online"] else "red"))
        ax.add_patch(Circle((0, 0), 1.0, fill=False, ls=":", color="grey"))
        ax.set_xlim(-1.15, 1.15)
        ax.set_ylim(-1.15, 1.15)
        ax.set_aspect("equal")
        ax.set_title(f"{names.get(dec, dec)}, subject {a['subject']}, "
                     f"{100 * farthest:g} % distance")
    fig.suptitle("Cursor paths of the first attempts (green: acquired, red: failed)")
    fig.savefig(path, dpi=110)
    return path, farthest


def _balance_figure(per: pd.DataFrame, path: Path) -> Path:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(6.5, 4.2))
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    angles = sorted(per["angle_rad"].unique())
    for j, (comp, colour) in enumerate((("off", "#c44"), ("on", "#48a"))):
        sub = per[per["compensation"] == comp].groupby("angle_rad")["mean_distance"]
        m = [sub.mean().get(a, np.nan) for a in angles]
        sd = [sub.std().get(a, np.nan) for a in angles]
        xs = np.arange(len(angles)) + (j - 0.5) * 0.35
        ax.bar(xs, m, width=0.35, yerr=sd, color=colour, label=f"compensation {comp}",
               capsize=3)
    ax.set_xticks(range(len(angles)), [f"γ ≈ {_angle_text(a)}" for a in angles])
    ax.set_ylabel("mean distance from the origin (range = 1)")
    ax.legend()
    ax.set_title("Balance test: cursor drift with the hand relaxed")
    fig.savefig(path, dpi=110)
    return path


def _count(n: int, word: str) -> str:
    return f"{n} {word}" + ("" if n == 1 else "s")


def _decoder_names(ctx: ReportContext, decoders: Sequence[str]) -> dict[str, str]:
    """Decoder -> display name: by the kind the protocol's ``[decoders.<name>]`` gives it."""
    specs = ctx.protocol.get("decoders", {})
    out = {}
    for d in decoders:
        kind = specs.get(d, {}).get("kind") if isinstance(specs.get(d), dict) else None
        out[d] = _DECODER_KIND_NAMES.get(kind, d) if kind else d
    names = list(out.values())
    return {d: (n if names.count(n) == 1 else d) for d, n in out.items()}


def _timing(ctx: ReportContext, kind: str, key: str, default: float) -> str:
    """The protocol's ``key`` of its ``kind`` trials (``default`` where a trial leaves it out),
    e.g. ``"0.5"`` or ``"0.5 / 1"``."""
    values = sorted({float(t.get(key, default)) for _b, t in ctx.trial_specs(kind)}) or [
        default]
    return " / ".join(f"{v:g}" for v in values)


def target_acquisition_section(ctx: ReportContext) -> list[Block]:
    """Section ``target-acquisition``: Table I per decoder, the acquisition map and cursor
    paths, from the completed ``reach-target`` trials (their rows and ``cursor`` streams).

    Raises
    ------
    AnalysisError
        No completed ``reach-target`` row.
    """
    ta = ctx.label_subjects(ctx.kind_rows(_REACH))
    if ta.empty:
        raise AnalysisError(f"store {str(ctx.store_path)!r} has no completed {_REACH!r} trial "
                            "with result rows for the report section 'reach-targets'")
    decoders = _ordered([str(d) for d in ctx.factor_levels(_REACH, "decoder")],
                        list(ta["decoder"]))
    names = _decoder_names(ctx, decoders)
    _per, table = decoder_table(ta, decoders, names)
    dwell = _timing(ctx, _REACH, "dwell_s", 0.5)
    timeout = _timing(ctx, _REACH, "timeout_s", 10.0)
    blocks = [heading(2, "Target acquisition"), paragraph(
        f"{len(ta)} target attempts ({_count(ta['subject'].nunique(), 'subject')} x "
        f"{_count(len(decoders), 'decoder')} x {_count(ta['distance'].nunique(), 'distance')} "
        f"x {_count(ta['target'].nunique(), 'target')}). An attempt is acquired after {dwell} s of "
        f"continuous overlap within the timeout ({timeout} s from target onset); completion "
        "time runs from target onset to the start of the successful dwell; path efficiency is "
        "the straight-line distance over the path length; overshoot counts exits from the "
        "target before acquisition; throughput is log2(D/W + 1) over the completion time. "
        "Completion time, path efficiency, overshoot and throughput are averaged over acquired "
        "attempts; values are mean ± SD over subjects"
        + ("; p-values are paired across subjects." if len(decoders) == 2 else
           "; paired tests need exactly two decoders, so none is given.")),
        _table_block(table, "Table I: target acquisition per decoder")]
    _acquisition_map(ta, decoders, names, ctx.fig_dir / "acquisition_map.png")
    blocks.append(Block("figure", src="figures/acquisition_map.png", alt="acquisition map",
                        text="Fig. 7: fraction of attempts acquired per target direction and "
                        "distance, per decoder."))
    _path, farthest = _paths_figure(ctx.reader, decoders, names,
                                    ctx.fig_dir / "cursor_paths.png")
    blocks.append(Block("figure", src="figures/cursor_paths.png", alt="cursor paths",
                        text="Cursor paths of the first attempts of one subject at "
                        f"{100 * farthest:g} % distance, per decoder."))
    return blocks


def balance_section(ctx: ReportContext) -> list[Block]:
    """Section ``balance``: Table II (mean distance from the origin per forearm angle,
    compensation off and on) and its figure, from the completed ``hold-posture`` trials.

    Raises
    ------
    AnalysisError
        No completed ``hold-posture`` row with a mean distance.
    """
    holds = ctx.label_subjects(ctx.kind_rows(_HOLD))
    per_b, table_b = balance_table(holds)
    _balance_figure(per_b, ctx.fig_dir / "balance.png")
    hold = _timing(ctx, _HOLD, "duration_s", 5.0)
    return [heading(2, "Balance test"), paragraph(
        f"Mean distance of the cursor from the origin over the {hold} s hold with the hand "
        "relaxed and no visual feedback (0 best, 1 worst), mean ± SD over subjects, paired "
        "across subjects."),
        _table_block(table_b, "Table II: balance test, compensation off and on"),
        Block("figure", src="figures/balance.png", alt="balance test",
              text="Mean distance from the origin per forearm angle, compensation off and on "
              "(error bars: SD over subjects).")]
