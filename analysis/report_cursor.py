"""Reports of the armband studies (paper 004): target acquisition and the balance test.

Target acquisition: the paper's Table I (mean +- SD over subjects per decoder, paired t-test
and Wilcoxon across subjects) for acquisition rate, path efficiency, completion time,
overshoot and Fitts throughput; the per-target acquisition map (16 directions x 3 distances,
colour = fraction acquired; the paper's Fig. 7); cursor paths of a few attempts.
Balance test: the paper's Table II (mean distance of the cursor from the origin +- SD per
forearm angle, compensation off and on, paired p) and a figure.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pandas as pd

from handlab.analysis.apa import format_p
from handlab.analysis.errors import AnalysisError
from handlab.analysis.render import Block, heading, paragraph, render_html, render_md
from handlab.analysis.report import _data_source
from handlab.analysis.stats import StatsError, paired_tests
from handlab.analysis.store_io import study_tables
from handlab.sessions.store import StoreReader

__all__ = ["write_cursor_report", "PROTOCOL_IDS", "decoder_table", "balance_table", "header_blocks"]

PROTOCOL_IDS = ("target-acquisition", "balance")
_DECODER_NAMES = {"nmf": "NMF", "nmf-lr": "NMF + LR"}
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


def decoder_table(trials: pd.DataFrame) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Per subject x decoder means of the target-acquisition metrics, and the Table I rows.

    Returns
    -------
    per_subject : DataFrame
        Columns ``subject, decoder, acquisition_rate`` (fraction), ``path_efficiency``
        (fraction, acquired attempts), ``completion_time_s`` (acquired), ``overshoots``
        (acquired), ``throughput_bps`` (acquired), ``n_attempts``.
    table : DataFrame
        One row per metric: ``metric``, one ``mean ± SD`` column per decoder, ``p (t-test)``,
        ``p (Wilcoxon)`` — paired across subjects.
    """
    ta = trials[trials["protocol"] == "target-acquisition"]
    if ta.empty:
        raise AnalysisError("the store has no completed target-acquisition attempts")
    acq = ta[ta["acquired"] == 1]
    per = ta.groupby(["subject", "decoder"]).agg(acquisition_rate=("acquired", "mean"),
                                                 n_attempts=("acquired", "size"))
    means = acq.groupby(["subject", "decoder"])[["path_efficiency", "completion_time_s",
                                                 "overshoots", "throughput_bps"]].mean()
    per = per.join(means).reset_index()
    decoders = [d for d in ("nmf", "nmf-lr") if d in set(per["decoder"])] or sorted(
        set(per["decoder"]))
    rows = []
    for col, (label, scale, dec) in _TA_METRICS.items():
        row = {"metric": label}
        wide = per.pivot(index="subject", columns="decoder", values=col)
        for d in decoders:
            row[_DECODER_NAMES.get(d, d)] = _mean_sd(wide[d], scale, dec)
        if len(decoders) == 2:
            both = wide[decoders].dropna()
            row["p (t-test)"], row["p (Wilcoxon)"] = _p_text(both[decoders[0]].to_numpy(),
                                                             both[decoders[1]].to_numpy())
        rows.append(row)
    return per, pd.DataFrame(rows)


def balance_table(trials: pd.DataFrame) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Per subject x angle x compensation mean distance, and the Table II rows
    (``angle``, ``compensation off``, ``compensation on``, ``p (t-test)``, ``p (Wilcoxon)``)."""
    holds = trials[trials["protocol"] == "balance"].dropna(subset=["mean_distance"])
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


def header_blocks(sessions: list[dict], trials: pd.DataFrame,
                  attempts: pd.DataFrame) -> list[Block]:
    """Sessions (protocol hash, seed, status), subjects, attempt counts, software, and where
    the data came from: the opening of the armband and glove reports."""
    counts = attempts["status"].value_counts()
    items = [
        "Session(s): " + "; ".join(f"{s['name']} (protocol {s['protocol_id']}, sha256 "
                                   f"{s['protocol_sha256'][:12]}, status {s['status']}, "
                                   f"seed {s['seed']})" for s in sessions),
        f"Subjects: {trials['subject'].nunique()} "
        f"({', '.join(sorted(trials['subject'].unique()))})",
        f"Attempts: {len(attempts)}, {int(counts.get('completed', 0))} completed, "
        f"{int(counts.get('aborted', 0))} aborted, {int(counts.get('failed', 0))} failed",
        "Software: " + ", ".join(sorted({f"{k} {v}" for s in sessions
                                         for k, v in s["software"].items()}))]
    return [Block("list", items=items), paragraph(_data_source(sessions))]


def _angle_text(a: float) -> str:
    for frac, text in ((0.0, "0"), (0.25, "π/4"), (0.5, "π/2")):
        if abs(a - frac * math.pi) < 1e-3:
            return text
    return f"{a:.2f} rad"


def _table_block(df: pd.DataFrame, caption: str) -> Block:
    return Block("table", text=caption, header=list(df.columns),
                 rows=[[str(v) for v in r] for r in df.itertuples(index=False)])


def _acquisition_map(trials: pd.DataFrame, path: Path) -> Path:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from matplotlib.patches import Circle

    ta = trials[trials["protocol"] == "target-acquisition"]
    decoders = [d for d in ("nmf", "nmf-lr") if d in set(ta["decoder"])]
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
        ax.set_title(f"{_DECODER_NAMES.get(d, d)}")
        ax.set_xlabel("DoF 1 (fraction of range)")
        if i == 0:
            ax.set_ylabel("DoF 2 (fraction of range)")
    fig.colorbar(sc, ax=fig.axes, shrink=0.8, label="fraction acquired")
    fig.suptitle("Fig. 7 - acquisition per target (16 directions x 3 distances)")
    fig.savefig(path, dpi=110)
    return path


def _paths_figure(reader: StoreReader, path: Path, n_attempts: int = 6) -> Path:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.patches import Circle

    atts = [a for a in reader.attempts("completed") if a["kind"] == "reach-target"
            and a["protocol"] == "target-acquisition"]
    first = {}
    for a in atts:  # the first subject's trial at full distance, per decoder
        key = a["conditions"].get("decoder")
        if key not in first and float(a["conditions"].get("distance", 0)) == 1.0:
            first[key] = a
    fig = Figure(figsize=(5.2 * max(1, len(first)), 5.0))
    FigureCanvasAgg(fig)
    for i, (dec, a) in enumerate(sorted(first.items())):
        ax = fig.add_subplot(1, len(first), i + 1)
        cur = reader.stream(a["id"], "cursor")
        for res in reader.results(a["id"])[:n_attempts]:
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
        ax.set_title(f"{_DECODER_NAMES.get(dec, dec)}, subject {a['subject']}, 100 % distance")
    fig.suptitle("Cursor paths of the first attempts (green: acquired, red: failed)")
    fig.savefig(path, dpi=110)
    return path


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


def write_cursor_report(store_path: str | Path, out_dir: str | Path) -> Path:
    """Write ``report.html``, ``report.md`` and ``figures/`` for a target-acquisition and/or
    balance store; return the HTML path."""
    out = Path(out_dir)
    with StoreReader(store_path) as reader:
        sessions, trials, attempts = study_tables(reader, store_path)
        fig_dir = out / "figures"
        fig_dir.mkdir(parents=True, exist_ok=True)
        ids = sorted({s["protocol_id"] for s in sessions})
        blocks: list[Block] = [heading(1, "Report: " + ", ".join(ids))]
        blocks += header_blocks(sessions, trials, attempts)
        if "target-acquisition" in ids:
            per, table = decoder_table(trials)
            ta = trials[trials["protocol"] == "target-acquisition"]
            blocks += [heading(2, "Target acquisition"), paragraph(
                f"{len(ta)} target attempts ({ta['subject'].nunique()} subjects x decoders x "
                "distances x 16 targets). An attempt is acquired after 500 ms of continuous "
                "overlap within the timeout; completion time runs from target onset to the "
                "start of the successful dwell; path efficiency is the straight-line distance "
                "over the path length; overshoot counts exits from the target before "
                "acquisition; throughput is log2(D/W + 1) over the completion time. Completion "
                "time, path efficiency, overshoot and throughput are averaged over acquired "
                "attempts; values are mean ± SD over subjects; p-values are paired across "
                "subjects."),
                _table_block(table, "Table I: target acquisition per decoder")]
            blocks.append(Block("figure", src="figures/acquisition_map.png",
                                alt="acquisition map", text="Fig. 7: fraction of attempts "
                                "acquired per target direction and distance, per decoder."))
            _acquisition_map(trials, fig_dir / "acquisition_map.png")
            _paths_figure(reader, fig_dir / "cursor_paths.png")
            blocks.append(Block("figure", src="figures/cursor_paths.png", alt="cursor paths",
                                text="Cursor paths of the first attempts of one subject at 100 % "
                                "distance, per decoder."))
        if "balance" in ids:
            per_b, table_b = balance_table(trials)
            blocks += [heading(2, "Balance test"), paragraph(
                "Mean distance of the cursor from the origin over the 5 s hold with the hand "
                "relaxed and no visual feedback (0 best, 1 worst), mean ± SD over subjects, "
                "paired across subjects."),
                _table_block(table_b, "Table II: balance test, compensation off and on")]
            _balance_figure(per_b, fig_dir / "balance.png")
            blocks.append(Block("figure", src="figures/balance.png", alt="balance test",
                                text="Mean distance from the origin per forearm angle, "
                                "compensation off and on (error bars: SD over subjects)."))
        title = "handlab report: " + ", ".join(ids)
        (out / "report.md").write_text(render_md(blocks))
        html_path = out / "report.html"
        html_path.write_text(render_html(blocks, title))
    return html_path


