"""Report of the motion-pattern SVM study (paper 001, sections 4.1 and 4.4).

Sections: the header, the methods (pattern numbering, data sets, SVM and grid search), per
subject the paper's Table 6 layout for the last recording session (rows (I), (II), (I,III),
(II,III), columns the ten patterns, blank where a data set has no sample of the pattern, as
for relaxation in Threshold data) with the transient-data proof rows (I,IV), (II,IV) of
Fig. 6b below it, the success ratios across sessions (mean over patterns, Fig. 6a), the C and
gamma chosen by the grid search, and two figures: the learning curve (proof ratios over the
sessions) and the per-pattern proof ratios of the last session. ``success_ratios.csv`` next
to the report holds every ratio (the ``motion-pattern-svm`` rows of the trials table) with
the float format of :mod:`analysis.export`.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pandas as pd

from analysis.errors import AnalysisError
from analysis.export import TABLE_FLOAT_FORMAT
from analysis.render import Block, heading, paragraph, render_html, render_md
from analysis.report_cursor import header_blocks
from analysis.store_io import PATTERN_COLUMNS, study_tables
from sessions.store import StoreReader

__all__ = ["write_patterns_report", "PROTOCOL_ID", "TABLE6_ROWS", "table6", "session_means"]

PROTOCOL_ID = "motion-patterns-svm"
#: Rows of the paper's Table 6, in order.
TABLE6_ROWS = ("(I)", "(II)", "(I,III)", "(II,III)")
#: Proof on the Transient data (clustering IV, Fig. 6b).
TRANSIENT_ROWS = ("(I,IV)", "(II,IV)")
_KIND = "motion-pattern-svm"


def _pct(x: float) -> str:
    return "" if x is None or not math.isfinite(x) else f"{100 * x:.2f}"


def _svm_rows(trials: pd.DataFrame) -> pd.DataFrame:
    if "row" not in trials or "success_ratio" not in trials:
        return trials.iloc[0:0]
    t = trials[trials["row"].notna() & trials["success_ratio"].notna()].copy()
    t["session_index"] = t["session_index"].astype(int)
    t["pattern"] = t["pattern"].astype(int)
    return t


def table6(trials: pd.DataFrame, subject: str, session_index: int,
           rows: tuple[str, ...] = TABLE6_ROWS) -> pd.DataFrame:
    """Success ratios (%) of one subject and session in the layout of the paper's Table 6.

    Returns
    -------
    DataFrame
        Index: the row labels; columns: the pattern numbers present in the session, in
        increasing order; values in percent, NaN where the data set has no sample of the
        pattern (e.g. relaxation in Threshold data).
    """
    t = _svm_rows(trials)
    t = t[(t["subject"] == subject) & (t["session_index"] == session_index)]
    if t.empty:
        raise AnalysisError(f"no motion-pattern-svm rows for subject {subject!r} in session "
                            f"{session_index}")
    pv = t.pivot_table(index="row", columns="pattern", values="success_ratio", aggfunc="first")
    pats = sorted(t["pattern"].unique())
    return (pv.reindex(index=list(rows), columns=pats) * 100.0)


def session_means(trials: pd.DataFrame) -> pd.DataFrame:
    """Mean success ratio over the patterns (unweighted), per subject x session x row (%).

    Columns: ``subject, session_index, row, mean_success_pct, n_patterns``.
    """
    t = _svm_rows(trials)
    g = t.groupby(["subject", "session_index", "row"], sort=True)["success_ratio"]
    out = g.agg(["mean", "count"]).reset_index()
    out = out.rename(columns={"mean": "mean_success_pct", "count": "n_patterns"})
    out["mean_success_pct"] *= 100.0
    return out


def _table_block(df: pd.DataFrame, caption: str, first: str) -> Block:
    header = [first] + [str(c) for c in df.columns]
    rows = [[str(idx)] + [_pct(v / 100.0) for v in r] for idx, r in zip(df.index,
                                                                         df.to_numpy())]
    return Block("table", text=caption, header=header, rows=rows)


def _learning_figure(means: pd.DataFrame, path: Path) -> Path:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    subjects = list(dict.fromkeys(means["subject"]))
    fig = Figure(figsize=(10, 4.2))
    FigureCanvasAgg(fig)
    for i, (label, rows) in enumerate((("training", ("(I)", "(II)")),
                                       ("proof", ("(I,III)", "(II,III)")))):
        ax = fig.add_subplot(1, 2, i + 1)
        for k, s in enumerate(subjects):
            for row, style in zip(rows, ("o-", "s--")):
                m = means[(means["subject"] == s) & (means["row"] == row)]
                ax.plot(m["session_index"], m["mean_success_pct"], style, color=f"C{k % 10}",
                        label=f"{s}{row}")
        ax.set_xticks(sorted(means["session_index"].unique()))
        ax.set_xlabel("session")
        ax.set_ylabel("success ratio, mean over patterns [%]")
        ax.set_title(f"{label} success ratios")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    return path


def _pattern_figure(trials: pd.DataFrame, last: dict[str, int], path: Path) -> Path:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    t = _svm_rows(trials)
    pats = sorted(t["pattern"].unique())
    subjects = list(last)
    fig = Figure(figsize=(10, 4.0))
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    width = 0.8 / max(1, len(subjects))
    x = np.arange(len(pats))
    for i, s in enumerate(subjects):
        tab = table6(trials, s, last[s], rows=("(I,III)",))
        ax.bar(x + (i - (len(subjects) - 1) / 2) * width,
               [tab.loc["(I,III)"].get(p, np.nan) for p in pats], width,
               label=f"{s} (session {last[s]})")
    ax.set_xticks(x, [str(p) for p in pats])
    ax.set_xlabel("pattern")
    ax.set_ylabel("proof success ratio (I,III) [%]")
    ax.set_ylim(0, 120)
    ax.legend(fontsize=8, loc="upper center", ncol=len(subjects))
    ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    return path


_METHODS = (
    "Patterns: state (thumb, index, other three fingers), each 0 relaxed, -1 extended, 1 "
    "flexed; the ten patterns and their numbers (the paper's Fig. 3 numbering as fixed in "
    "models/patterns.py) are listed below. Each session records five groups; a group is one "
    "5-s recording of every pattern at 100 Hz (relax, contract, hold, relax). Threshold data: "
    "the span from the first to the last sample in which any channel reaches the threshold "
    "(0.5 V); Transient data: its first and last L = 25 samples; Steady data: the Threshold "
    "data without them; the relaxation of clustering II is the Raw data of the relaxation "
    "recordings. The SVM (RBF kernel, one-vs-one) classifies each sample from its six "
    "electrode amplitudes (V). Training: clustering I (Threshold data, nine patterns) and II "
    "(Steady data, ten patterns) of groups 1-4, C and gamma chosen by leave-one-group-out "
    "grid search over 2^2..2^8 x 2^-4..2^2 (gamma in V^-2); (I) and (II) are the training "
    "success ratios. Proof on group 5, never used in training: III its Threshold data, IV its "
    "Transient data. A success ratio is the share of a pattern's samples classified as that "
    "pattern.")


def write_patterns_report(store_path: str | Path, out_dir: str | Path) -> Path:
    """Write ``report.html``, ``report.md``, ``success_ratios.csv`` and ``figures/`` for a
    motion-patterns-svm store.

    Raises
    ------
    AnalysisError
        The store holds no session or no completed motion-pattern-svm trial.
    """
    out = Path(out_dir)
    with StoreReader(store_path) as reader:
        sessions, trials, attempts = study_tables(reader, store_path)
    svm = _svm_rows(trials[trials["protocol"] == PROTOCOL_ID]) if len(trials) else trials
    if svm.empty:
        raise AnalysisError(f"store {str(store_path)!r} has no completed {_KIND!r} trial to "
                            "report")
    if svm["session"].nunique() > 1:          # several runs in one store: keep them apart
        svm = svm.assign(subject=svm["session"] + "/" + svm["subject"])
    figs = out / "figures"
    figs.mkdir(parents=True, exist_ok=True)
    from models.patterns import PATTERNS

    subjects = list(dict.fromkeys(svm["subject"]))
    last = {s: int(svm[svm["subject"] == s]["session_index"].max()) for s in subjects}
    blocks: list[Block] = [heading(1, "Report: hand motion-pattern recognition with an SVM")]
    blocks += header_blocks(sessions, svm, attempts)
    blocks += [heading(2, "Methods"), paragraph(_METHODS)]
    pats = sorted(svm["pattern"].unique())
    blocks.append(Block("table", text="The patterns (state: thumb, index, other three)",
                        header=["pattern"] + [str(p) for p in pats],
                        rows=[["state"] + [str(PATTERNS[p]) for p in pats]]))
    blocks.append(heading(2, "Success ratios of the last session (Table 6 layout)"))
    for s in subjects:
        tab = table6(svm, s, last[s])
        blocks.append(_table_block(tab, f"Subject {s}, session {last[s]}: success ratios (%)",
                                   "row"))
        trans = table6(svm, s, last[s], rows=TRANSIENT_ROWS)
        blocks.append(_table_block(trans, f"Subject {s}, session {last[s]}: proof on the "
                                   "Transient data (clustering IV, %)", "row"))
    means = session_means(svm)
    blocks.append(heading(2, "Across sessions"))
    blocks.append(paragraph("Mean success ratio over the patterns (each pattern weighted "
                            "equally), per session; training rows (I), (II) and proof rows "
                            "(I,III), (II,III), (I,IV), (II,IV)."))
    for s in subjects:
        m = means[means["subject"] == s]
        pv = m.pivot_table(index="row", columns="session_index", values="mean_success_pct")
        pv = pv.reindex(index=[r for r in (*TABLE6_ROWS, *TRANSIENT_ROWS) if r in pv.index])
        blocks.append(_table_block(pv, f"Subject {s}: mean success ratio (%) by session",
                                   "row"))
    chosen = (svm.groupby(["subject", "session_index", "training"], sort=True)
              [["C", "gamma", "cv_accuracy"]].first().reset_index())
    blocks.append(heading(2, "SVM parameters chosen by the grid search"))
    blocks.append(Block("table", text="C and gamma (V^-2) per subject, session and clustering "
                        "(paper: C = 2^6, gamma = 2^-3)",
                        header=["subject", "session", "clustering", "C", "gamma",
                                "CV accuracy (%)"],
                        rows=[[r.subject, str(r.session_index), r.training,
                               f"2^{math.log2(r.C):g}", f"2^{math.log2(r.gamma):g}",
                               f"{100 * r.cv_accuracy:.2f}"] for r in chosen.itertuples()]))
    _learning_figure(means, figs / "learning_curve.png")
    blocks.append(Block("figure", src="figures/learning_curve.png", alt="learning curve",
                        text="Fig. 6a: training and proof success ratios over the sessions "
                        "(mean over patterns)."))
    _pattern_figure(svm, last, figs / "proof_by_pattern.png")
    blocks.append(Block("figure", src="figures/proof_by_pattern.png", alt="proof by pattern",
                        text="Proof success ratio (I,III) per pattern, last session of each "
                        "subject."))
    cols = ["subject"] + PATTERN_COLUMNS
    svm[cols].to_csv(out / "success_ratios.csv", index=False, float_format=TABLE_FLOAT_FORMAT,
                     na_rep="", lineterminator="\n")
    (out / "report.md").write_text(render_md(blocks))
    path = out / "report.html"
    path.write_text(render_html(blocks, f"handlab report: {PROTOCOL_ID}"))
    return path
