"""Report section of motion-pattern recognition with an SVM (trial kind ``motion-pattern-svm``).

Section ``motion-patterns``: the methods (pattern numbering, data sets, SVM, grid search and its
subsample size, the fitting subsample on which the training rows are measured), per subject
the paper's Table 6 layout for the recording session ``table6_session`` of the
``motion-pattern-svm`` step (default 5, the paper's Table 6 is the 5th session; a subject
without that session shows its last one, and the caption says so) with rows (I), (II),
(I,III), (II,III), columns the patterns of the data, blank where a data set has no sample of the
pattern (as for relaxation in Threshold data), and the transient-data proof rows (I,IV),
(II,IV) of Fig. 6b below it; the success ratios across sessions (mean over patterns,
Fig. 6a), the C and gamma chosen by the grid search, and two figures: the learning curve
(proof ratios over the sessions) and the per-pattern proof ratios of the session shown in
the tables. ``success_ratios.csv`` next to the report holds every ratio (the
``motion-pattern-svm`` rows of the trials table) with the float format of
:mod:`handlab.analysis.export`.

The paper's comparison of the clusterings ("testees could achieve higher training success
ratios with clustering II, [but] clustering II obtained lower proof ratios than clustering
I"), stated without a test, is decided here across subjects (:func:`clustering_comparison`):
each subject's mean success ratio over the patterns (unweighted, as in Fig. 6a) of the session
shown in the Table 6 layout, proof (I,III) against (II,III) and training (I) against (II), by a
paired t-test and a Wilcoxon signed-rank test (two-sided,
:func:`handlab.analysis.stats.paired_tests`); every subject of the store takes part (the
section does not split healthy subjects from amputees). The power analysis
(:mod:`handlab.analysis.power_tests`) repeats exactly these tests.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from handlab.analysis.errors import AnalysisError
from handlab.analysis.export import TABLE_FLOAT_FORMAT
from handlab.analysis.render import Block, heading, paragraph
from handlab.analysis.sections import ReportContext
from handlab.analysis.store_io import PATTERN_COLUMNS

__all__ = ["motion_patterns_section", "TABLE6_ROWS", "TRANSIENT_ROWS", "table6",
           "session_means", "table6_session", "COMPARISONS", "shown_row_means",
           "clustering_comparison"]

#: Rows of the paper's Table 6, in order.
TABLE6_ROWS = ("(I)", "(II)", "(I,III)", "(II,III)")
#: Proof on the Transient data (clustering IV, Fig. 6b).
TRANSIENT_ROWS = ("(I,IV)", "(II,IV)")
_KIND = "motion-pattern-svm"
_CALIBRATION_KIND = "motion-pattern-calibration"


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


def table6_session(trials: pd.DataFrame, subject: str, wanted: int) -> tuple[int, str]:
    """The session of ``subject`` to show in the Table 6 layout, and a note for the caption.

    Returns
    -------
    session : int
        ``wanted`` when the subject has it, otherwise the subject's last session.
    note : str
        Empty when ``wanted`` is shown; otherwise says which session was asked for and why
        another is shown.
    """
    t = _svm_rows(trials)
    have = sorted(set(t[t["subject"] == subject]["session_index"].tolist()))
    if not have:
        raise AnalysisError(f"no motion-pattern-svm rows for subject {subject!r}")
    if wanted in have:
        return wanted, ""
    last = have[-1]
    why = (f"this subject has only {len(have)} session(s)" if last < wanted
           else f"this subject has no session {wanted}")
    return last, (f"; table6_session = {wanted} was asked for, but {why}, so the last "
                  f"session ({last}) is shown")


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


#: The clusterings compared across subjects: (row, row, what the rows are).
COMPARISONS = (("(I,III)", "(II,III)", "proof"), ("(I)", "(II)", "training"))


def shown_row_means(trials: pd.DataFrame, wanted: int) -> pd.DataFrame:
    """Each subject's mean success ratio over the patterns (0-1, unweighted) per row, in the
    session :func:`table6_session` shows for it.

    Returns
    -------
    DataFrame
        Index: the subjects (sorted); columns: the rows present (NaN where a subject's shown
        session has no value of the row).
    """
    t = _svm_rows(trials)
    if t.empty:
        return pd.DataFrame()
    shown = {s: table6_session(t, s, wanted)[0] for s in t["subject"].unique()}
    t = t[t["session_index"] == t["subject"].map(shown)]
    return (t.groupby(["subject", "row"])["success_ratio"].mean().unstack("row")
            .reindex(index=sorted(shown)))


def clustering_comparison(trials: pd.DataFrame, wanted: int) -> list[str]:
    """One sentence per comparison of :data:`COMPARISONS`: the subjects' mean success ratios
    of the two rows in their shown session, a paired t-test and a Wilcoxon test."""
    from handlab.analysis.apa import p_clause as p
    from handlab.analysis.stats import StatsError, paired_tests

    means = shown_row_means(trials, wanted)
    out = []
    for a, b, what in COMPARISONS:
        if a not in means or b not in means:
            continue
        both = means[[a, b]].dropna()
        if len(both) < 2:
            out.append(f"{what.capitalize()} {a} against {b}: {len(both)} subject with both "
                       "rows; a paired test needs 2.")
            continue
        try:
            r = paired_tests(both[a].to_numpy(float), both[b].to_numpy(float))
        except (StatsError, ValueError) as exc:
            out.append(f"{what.capitalize()} {a} against {b}: the paired tests could not be "
                       f"computed ({exc}).")
            continue
        out.append(f"{what.capitalize()} {a} M = {100 * r['mean_x']:.2f} % (SD "
                   f"{100 * r['sd_x']:.2f}) against {b} M = {100 * r['mean_y']:.2f} % (SD "
                   f"{100 * r['sd_y']:.2f}), {r['n']} subjects: paired t-test t({r['df']}) = "
                   f"{r['t']:.2f}, {p(r['p_t'])}; Wilcoxon signed-rank W = "
                   f"{r['w_stat']:.1f}, {p(r['p_wilcoxon'])}.")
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


def _pattern_figure(trials: pd.DataFrame, shown: dict[str, int], path: Path) -> Path:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    t = _svm_rows(trials)
    pats = sorted(t["pattern"].unique())
    subjects = list(shown)
    fig = Figure(figsize=(10, 4.0))
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    width = 0.8 / max(1, len(subjects))
    x = np.arange(len(pats))
    for i, s in enumerate(subjects):
        tab = table6(trials, s, shown[s], rows=("(I,III)",))
        ax.bar(x + (i - (len(subjects) - 1) / 2) * width,
               [tab.loc["(I,III)"].get(p, np.nan) for p in pats], width,
               label=f"{s} (session {shown[s]})")
    ax.set_xticks(x, [str(p) for p in pats])
    ax.set_xlabel("pattern")
    ax.set_ylabel("proof success ratio (I,III) [%]")
    ax.set_ylim(0, 120)
    ax.legend(fontsize=8, loc="upper center", ncol=len(subjects))
    ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    return path


def _exponents(values: Sequence[int]) -> str:
    v = sorted(set(values))
    if len(v) > 1 and v == list(range(v[0], v[-1] + 1)):
        return f"2^{v[0]}..2^{v[-1]}"
    return ", ".join(f"2^{x}" for x in v)


def _groups(groups: Sequence[int]) -> str:
    g = sorted(set(groups))
    if len(g) > 2 and g == list(range(g[0], g[-1] + 1)):
        return f"{g[0]}-{g[-1]}"
    return ", ".join(str(x) for x in g)


def _one(values: list[Any]) -> str:
    """Distinct values of the protocol's steps: ``"0.5"`` or ``"0.5 / 0.6"``."""
    return " / ".join(f"{v:g}" if isinstance(v, float) else str(v)
                      for v in dict.fromkeys(values))


def _methods(specs: list[Any], patterns_i: int, patterns_ii: int,
             protocol: dict[str, Any]) -> str:
    """The methods paragraph, from the ``motion-pattern-svm`` step specs of the protocol and
    the number of patterns of the two training clusterings in the data."""
    n_train = max(len(spec.train_groups) for spec in specs)
    cells_i, cells_ii = patterns_i * n_train, patterns_ii * n_train

    def per_cell(n: int) -> str:
        return (f"{n} samples, i.e. {n // max(1, cells_i)} per (pattern, group) cell of "
                f"clustering I ({cells_i} cells) and {n // max(1, cells_ii)} per cell of "
                f"clustering II ({cells_ii} cells)")

    search = sorted({spec.search_max_samples for spec in specs})
    fit = sorted({spec.fit_max_samples for spec in specs},
                 key=lambda n: math.inf if n is None else n)
    search_text = " / ".join(per_cell(n) for n in search)
    fit_text = " / ".join("every training sample" if n is None else
                          f"at most {n} training samples spread evenly over the (pattern, "
                          "group) cells" for n in fit)
    train = _one([_groups(spec.train_groups) for spec in specs])
    proof = _one([spec.proof_group for spec in specs])
    n_groups = max(len(set(spec.train_groups) | {spec.proof_group}) for spec in specs)
    grid = _one([f"{_exponents(spec.c_exponents)} x {_exponents(spec.gamma_exponents)}"
                 for spec in specs])
    record = [float(t.get("record_s", 5.0)) for b in protocol.get("blocks", [])
              for t in b.get("trials", []) if t.get("kind") == _CALIBRATION_KIND]
    rate = protocol.get("roles", {}).get("emg", {}).get("rate_hz")
    return (
        "Patterns: state (thumb, index, other three fingers), each 0 relaxed, -1 extended, 1 "
        "flexed; the patterns and their numbers (the paper's Fig. 3 numbering, as "
        "handlab.models.patterns fixes it) are listed below. Each session records "
        f"{n_groups} groups; a group is one {_one(record) or '?'}-s recording of every "
        f"pattern{f' at {rate:g} Hz' if isinstance(rate, int | float) else ''} (relax, "
        "contract, hold, relax). Threshold data: the span from the first to the last sample in "
        "which any channel reaches the threshold "
        f"({_one([float(spec.threshold_v) for spec in specs])} V); Transient data: its first "
        f"and last L = {_one([spec.transient_samples for spec in specs])} samples; "
        "Steady data: the Threshold data without them; the relaxation of clustering II is the "
        "Raw data of the relaxation recordings. The SVM (RBF kernel, one-vs-one) classifies "
        "each sample from its electrode amplitudes (V). Training: clustering I (Threshold "
        f"data, {patterns_i} patterns) and II (Steady data, {patterns_ii} patterns) of groups "
        f"{train}, C "
        f"and gamma chosen by leave-one-group-out grid search over {grid} (gamma in V^-2) "
        f"on an even subsample of the training samples, at most {search_text}; the chosen "
        f"SVM is then fitted on {fit_text}. (I) and (II) are the training success ratios on "
        f"exactly the samples the SVM was fitted on. Proof on group {proof}, never used in the "
        "grid search or the fit: III its Threshold data, IV its Transient data, every sample. "
        "A success ratio is the share of a pattern's samples classified as that pattern.")


def _svm_specs(protocol: dict[str, Any]) -> list[Any]:
    """The ``motion-pattern-svm`` trial specs of a stored protocol, defaults filled in (the
    trial kind's own spec model)."""
    from handlab.protocols.kinds import kind_for

    model = kind_for(_KIND).spec_model
    out = []
    for b in protocol.get("blocks", []):
        for i, t in enumerate(b.get("trials", [])):
            if t.get("kind") != _KIND:
                continue
            try:
                out.append(model.model_validate(t))
            except ValueError as exc:
                raise AnalysisError(f"the stored protocol's block {b.get('id')!r} trial {i} is "
                                    f"not a valid {_KIND!r} trial ({exc})") from None
    return out


def motion_patterns_section(ctx: ReportContext) -> list[Block]:
    """Section ``motion-patterns``, from the rows of the completed ``motion-pattern-svm``
    trials; also writes ``success_ratios.csv`` next to the report.

    Raises
    ------
    AnalysisError
        No completed ``motion-pattern-svm`` row; the protocol's steps ask for different
        ``table6_session`` values, or it has no valid ``motion-pattern-svm`` step.
    """
    svm = _svm_rows(ctx.kind_rows(_KIND))
    if svm.empty:
        raise AnalysisError(f"store {str(ctx.store_path)!r} has no completed {_KIND!r} trial "
                            "to report in the section 'motion-patterns'")
    specs = _svm_specs(ctx.protocol)
    if not specs:
        raise AnalysisError(f"store {str(ctx.store_path)!r}: the stored protocol has no "
                            f"{_KIND!r} step, but its sessions recorded {_KIND!r} trials")
    wanted = sorted({spec.table6_session for spec in specs})
    if len(wanted) != 1:
        raise AnalysisError(f"store {str(ctx.store_path)!r}: the {_KIND!r} trials ask for "
                            f"different table6_session values {wanted}; the report shows one "
                            "session, so give every trial the same table6_session")
    wanted_session = wanted[0]
    svm = ctx.label_subjects(svm)
    from handlab.models.patterns import PATTERNS

    subjects = list(dict.fromkeys(svm["subject"]))
    chosen_sessions = {s: table6_session(svm, s, wanted_session) for s in subjects}
    shown = {s: k for s, (k, _) in chosen_sessions.items()}
    patterns = {c: len(set(svm[svm["training"] == c]["pattern"])) for c in ("I", "II")}
    methods = _methods(specs, patterns["I"], patterns["II"], ctx.protocol)
    blocks: list[Block] = [heading(2, "Methods"), paragraph(methods)]
    pats = sorted(svm["pattern"].unique())
    blocks.append(Block("table", text="The patterns (state: thumb, index, other three)",
                        header=["pattern"] + [str(p) for p in pats],
                        rows=[["state"] + [str(PATTERNS[p]) for p in pats]]))
    blocks.append(heading(2, f"Success ratios of session {wanted_session} (Table 6 layout)"))
    blocks.append(paragraph(f"The paper's Table 6 gives the 5th session; this report shows "
                            f"session {wanted_session} (table6_session of the "
                            f"{_KIND} step)."))
    for s in subjects:
        k, note = chosen_sessions[s]
        tab = table6(svm, s, k)
        blocks.append(_table_block(tab, f"Subject {s}, session {k}: success ratios (%){note}",
                                   "row"))
        trans = table6(svm, s, k, rows=TRANSIENT_ROWS)
        blocks.append(_table_block(trans, f"Subject {s}, session {k}: proof on the "
                                   f"Transient data (clustering IV, %){note}", "row"))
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
    comparison = clustering_comparison(svm, wanted_session)
    if comparison:
        blocks.append(heading(2, "Clusterings compared across subjects"))
        blocks.append(paragraph("Each subject's mean success ratio over the patterns in the "
                                "session shown in the Table 6 layout; paired t-test and "
                                "Wilcoxon signed-rank test across subjects."))
        blocks.append(Block("list", items=comparison))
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
    _learning_figure(means, ctx.fig_dir / "learning_curve.png")
    blocks.append(Block("figure", src="figures/learning_curve.png", alt="learning curve",
                        text="Fig. 6a: training and proof success ratios over the sessions "
                        "(mean over patterns)."))
    _pattern_figure(svm, shown, ctx.fig_dir / "proof_by_pattern.png")
    blocks.append(Block("figure", src="figures/proof_by_pattern.png", alt="proof by pattern",
                        text="Proof success ratio (I,III) per pattern, the session of each "
                        "subject shown in the Table 6 layout above."))
    cols = ["subject"] + PATTERN_COLUMNS
    svm[cols].to_csv(ctx.out_dir / "success_ratios.csv", index=False,
                     float_format=TABLE_FLOAT_FORMAT, na_rep="", lineterminator="\n")
    return blocks
