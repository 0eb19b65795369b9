"""Report sections of gesture recognition (trial kinds ``gesture-calibration`` and ``gesture``).

Section ``gesture-accuracy``: the methods, the ELM training recordings (training and testing
accuracy per user), the paper's Table I layout (recognition accuracy per user per gesture, and
overall) with the per-sample accuracy over the hold windows beside it, the paper's values for
comparison, the comparison of the gestures across users and the confusion matrix (table and
figure). Section ``gripper-commands``: the
gripper command log (what the recognised gestures asked the gripper to do, what was sent and
what the rate limit held back).

The comparison across users (:func:`gesture_anova`), which paper 003 does not make (its
Table I only describes) but which the section's "least accurate gesture" claims: for the trial
accuracy and for the sample accuracy, a one-way repeated-measures ANOVA over the gestures on
each user's accuracy per gesture (mean over the user's trials of that gesture), users without a
trial of every gesture left out (listwise); with more than 1 df the Greenhouse-Geisser-corrected
p decides where Mauchly's test rejects sphericity at ``[analysis] alpha`` (default 0.05) or
cannot be computed, else the uncorrected p (the force-tracking section's rule). The power
analysis (:mod:`handlab.analysis.power_tests`) repeats exactly this test.

The gestures are the protocol's ``[gesture] gestures`` (their labels are their positions), then
any other gesture of the data. When a store holds several sessions, a subject is
``<session>/<subject>`` throughout, so that runs with the same subject ids stay apart.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from handlab.analysis.errors import AnalysisError
from handlab.analysis.render import Block, heading, paragraph
from handlab.analysis.sections import ReportContext
from handlab.sessions.store import StoreReader

__all__ = ["gesture_accuracy_section", "gripper_commands_section", "accuracy_table",
           "confusion_matrix", "gripper_log", "PAPER_TABLE_I", "ACCURACY_MEASURES",
           "subject_accuracy", "gesture_anova"]

_KIND = "gesture"
#: Paper 003, Table I: recognition accuracy (%) per user (rows) and gesture.
PAPER_TABLE_I = {"relaxed": (69.17, 52.62, 72.92), "fist": (91.33, 100.0, 100.0),
                 "pinch": (100.0, 100.0, 100.0)}


def _pct(x: float) -> str:
    return "-" if x is None or not np.isfinite(x) else f"{100 * x:.2f} %"


def _gestures(ctx: ReportContext, trials: pd.DataFrame) -> list[str]:
    """The gesture names by label: the protocol's ``[gesture] gestures``, else the ``gesture``
    factor levels, then any other gesture of the data in first-seen order."""
    named = [str(g) for g in ctx.protocol.get("gesture", {}).get("gestures", [])] or [
        str(g) for g in ctx.factor_levels(_KIND, "gesture")]
    return named + [g for g in dict.fromkeys(trials["gesture"].dropna().astype(str))
                    if g not in named]


def _subject_key(several: bool) -> Any:
    """``attempt -> subject`` as the report names it: ``session/subject`` when ``several``."""
    return (lambda a: f"{a['session']}/{a['subject']}") if several else (lambda a: a["subject"])


def accuracy_table(trials: pd.DataFrame, gestures: list[str],
                   column: str = "correct") -> pd.DataFrame:
    """Table I: accuracy per user (rows) per gesture (columns) and overall.

    Parameters
    ----------
    trials : DataFrame
        Rows of ``gesture`` trials (``subject, gesture, correct, sample_accuracy``).
    gestures : list of str
        Gesture names by label.
    column : {"correct", "sample_accuracy"}
        Trial accuracy (majority vote correct, 0/1) or the fraction of correctly classified
        samples of each hold window.

    Returns
    -------
    DataFrame
        Columns ``user``, one ``"<GESTURE> - <label>"`` column per gesture, ``overall``,
        ``trials``; one row per subject (in order of appearance) and a last row ``all users``.
        Accuracies as text, ``"xx.xx %"``.
    """
    rows = []
    subjects = list(dict.fromkeys(trials["subject"]))
    for k, subject in enumerate(subjects + [None]):
        sel = trials if subject is None else trials[trials["subject"] == subject]
        name = "all users" if subject is None else f"USER {k + 1} ({subject})"
        row: dict[str, str] = {"user": name}
        for label, g in enumerate(gestures):
            v = sel.loc[sel["gesture"] == g, column].astype(float)
            row[f"{g.upper()} - {label}"] = _pct(v.mean() if len(v) else float("nan"))
        row["overall"] = _pct(sel[column].astype(float).mean() if len(sel) else float("nan"))
        row["trials"] = str(len(sel))
        rows.append(row)
    return pd.DataFrame(rows)


#: The per-trial accuracy columns compared across users: column -> how the text names it.
ACCURACY_MEASURES = {"correct": "trial accuracy", "sample_accuracy": "sample accuracy"}


def subject_accuracy(trials: pd.DataFrame, gestures: list[str],
                     column: str = "correct") -> pd.DataFrame:
    """Each user's accuracy per gesture: the mean of ``column`` over the user's trials of the
    gesture (NaN where the user has none, or no value).

    Returns
    -------
    DataFrame
        Index: the subjects (sorted), columns: ``gestures`` in order.
    """
    t = trials[trials["gesture"].astype(str).isin(gestures)]
    means = t.assign(_v=pd.to_numeric(t[column], errors="coerce").astype(float)).groupby(
        ["subject", t["gesture"].astype(str)])["_v"].mean()
    wide = means.unstack("gesture") if len(means) else pd.DataFrame()
    return wide.reindex(index=sorted(trials["subject"].unique()), columns=gestures)


def gesture_anova(trials: pd.DataFrame, gestures: list[str],
                  column: str = "correct") -> pd.DataFrame:
    """One-way repeated-measures ANOVA over the gestures of each user's accuracy per gesture
    (:func:`subject_accuracy`), users missing a gesture left out (listwise).

    Returns
    -------
    DataFrame
        :func:`handlab.analysis.stats.rm_anova`'s table (one row, effect ``gesture``).

    Raises
    ------
    StatsError
        Fewer than 2 gestures or 2 complete users, or no error variance (every user shows the
        same accuracies).
    """
    from handlab.analysis.stats import StatsError, rm_anova

    wide = subject_accuracy(trials, gestures, column)
    present = [g for g in gestures if wide[g].notna().any()]
    if len(present) < 2:
        raise StatsError(f"{len(present)} gesture(s) with trials; comparing gestures needs 2")
    long = (wide[present].rename_axis(index="subject").reset_index()
            .melt(id_vars="subject", var_name="gesture", value_name="accuracy"))
    return rm_anova(long, dv="accuracy", subject="subject", within="gesture",
                    missing="listwise")


def confusion_matrix(trials: pd.DataFrame, gestures: list[str]) -> pd.DataFrame:
    """Counts of trials by prompted gesture (rows) and recognised gesture (columns)."""
    m = pd.DataFrame(0, index=pd.Index(gestures, name="prompted"),
                     columns=pd.Index(gestures, name="recognised"), dtype=int)
    for g, p in zip(trials["gesture"], trials["predicted"]):
        if g in m.index and p in m.columns:
            m.loc[g, p] += 1
    return m


def gripper_log(reader: StoreReader, sessions: set[str] | None = None,
                several: bool = False) -> pd.DataFrame:
    """Every gripper command the gesture trials asked for.

    Parameters
    ----------
    reader : sessions.store.StoreReader
    sessions : set of str, optional
        Session names to include (default: all).
    several : bool
        Name subjects ``session/subject`` (several sessions in one report).

    Returns
    -------
    DataFrame
        Columns ``subject, plan_index, t_s, command, status`` (``sent`` or
        ``rate-limited``), ``recognised`` (the gesture that asked for it).
    """
    rows = []
    subject = _subject_key(several)
    for a in reader.attempts("completed"):
        if a["kind"] != "gesture" or (sessions is not None and a["session"] not in sessions):
            continue
        for e in reader.events(a["id"]):
            if e["kind"] == "gripper":
                d = e["data"] or {}
                rows.append({"subject": subject(a), "plan_index": a["plan_index"],
                             "t_s": e["t_s"], "command": e["text"],
                             "status": d.get("status", ""), "recognised": d.get("gesture", "")})
    return pd.DataFrame(rows, columns=["subject", "plan_index", "t_s", "command", "status",
                                       "recognised"])


def _table(df: pd.DataFrame, caption: str) -> Block:
    return Block("table", text=caption, header=[str(c) for c in df.columns],
                 rows=[[str(v) for v in r] for r in df.itertuples(index=False)])


def _confusion_figure(trials: pd.DataFrame, gestures: list[str], path: Path) -> Path:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    subjects = list(dict.fromkeys(trials["subject"]))
    panels = [("all users", trials)] + [(s, trials[trials["subject"] == s]) for s in subjects]
    fig = Figure(figsize=(3.4 * len(panels), 3.6))
    FigureCanvasAgg(fig)
    for i, (title, sel) in enumerate(panels):
        ax = fig.add_subplot(1, len(panels), i + 1)
        m = confusion_matrix(sel, gestures).to_numpy(dtype=float)
        share = m / np.maximum(m.sum(axis=1, keepdims=True), 1)
        ax.imshow(share, vmin=0, vmax=1, cmap="Blues")
        for r in range(len(gestures)):
            for c in range(len(gestures)):
                ax.text(c, r, f"{int(m[r, c])}\n{100 * share[r, c]:.0f} %", ha="center",
                        va="center", fontsize=8, color="white" if share[r, c] > 0.6 else "black")
        ax.set_xticks(range(len(gestures)), gestures, fontsize=8)
        ax.set_yticks(range(len(gestures)), gestures if i == 0 else [], fontsize=8)
        ax.set_xlabel("recognised")
        if i == 0:
            ax.set_ylabel("prompted")
        ax.set_title(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    return path


def _training_table(reader: StoreReader, sessions: set[str], several: bool) -> pd.DataFrame:
    rows = []
    subject = _subject_key(several)
    for a in reader.attempts("completed"):
        if a["kind"] != "gesture-calibration" or a["session"] not in sessions:
            continue
        s = a["summary"]
        held = s.get("test_repetitions")
        rows.append({"subject": subject(a), "samples": str(sum(s.get("samples_by_gesture",
                                                                     {}).values())),
                     "train / test": f"{s.get('n_train')} / {s.get('n_test')}",
                     "held-out repetitions": ("-" if held is None else
                                              ", ".join(str(r + 1) for r in held) or "none"),
                     "hidden nodes": str(s.get("n_hidden")),
                     "training accuracy": _pct(s.get("train_accuracy", float("nan"))),
                     "testing accuracy": _pct(s.get("test_accuracy", float("nan")))})
    return pd.DataFrame(rows)


def _methods(proto: dict[str, Any], gestures: list[str], trials: pd.DataFrame) -> Block:
    g = proto.get("gesture", {})
    trial = next((t for b in proto.get("blocks", []) for t in b.get("trials", [])
                  if t.get("kind") == _KIND), {})
    commands = g.get("commands", {})
    mapping = ", ".join(f"{k} -> {v}" for k, v in commands.items())
    counts = trials.groupby(["subject", "gesture"]).size()
    n = int(counts.max()) if len(counts) else 0
    per = (f"{n}" if counts.min() == n else f"up to {n}") if n else "no"
    grain = f"multiples of {100 / n:.4g} % (or coarser)" if n else "undefined"
    return paragraph(
        f"Features: the raw ADC codes of one glove sample (index and middle flex sensors, "
        f"thumb FSR){', standardised' if g.get('scaling', 'standard') == 'standard' else ''}. "
        f"ELM: {g.get('n_hidden', '?')} sigmoid hidden nodes, input weights and biases uniform "
        "in [-1, 1], output weights beta = pinv(H) T, class = argmax. Each gesture trial: "
        f"{trial.get('settle_s', 1.5):g} s to form the prompted gesture, then every sample "
        f"of a {trial.get('hold_s', 2.0):g} s hold window is classified and the gesture with "
        "most votes is the trial's prediction (ties: the larger summed ELM score). Trial "
        "accuracy is the share of trials whose prediction is the prompted gesture; sample "
        f"accuracy the share of hold-window samples classified correctly. With {per} trials "
        f"per user and gesture, trial accuracies here are {grain}; the paper's Table I values "
        "(e.g. 91.33, 69.17, 52.62 %) are not multiples of 2 % and so cannot be shares of the "
        "paper's 50 trials per gesture: they point to per-sample accuracy, and the "
        "sample-accuracy table is the one "
        "to compare with the paper. The ELM's testing accuracy is on whole training "
        "repetitions held out (every gesture's hold of them), never on samples of a hold "
        "whose neighbours were trained on. Gripper: "
        f"{mapping or 'none'}; in a hand-over trial the {g.get('handover_release_on', 'pinch')} "
        "sends release.")


def _gesture_rows(ctx: ReportContext) -> pd.DataFrame:
    """The rows of the completed ``gesture`` trials that have a prediction, subjects labelled
    ``session/subject`` when the store holds several sessions."""
    trials = ctx.kind_rows(_KIND)
    if len(trials) and "predicted" in trials:
        trials = trials[trials["predicted"].notna()]
    if trials.empty or "predicted" not in trials:
        raise AnalysisError(f"store {str(ctx.store_path)!r} has no completed {_KIND!r} trial "
                            "with a prediction for the gesture report sections")
    return ctx.label_subjects(trials)


def _comparison_blocks(trials: pd.DataFrame, gestures: list[str], alpha: float) -> list[Block]:
    """The comparison of the gestures across users (:func:`gesture_anova`), one paragraph per
    accuracy measure."""
    from handlab.analysis.apa import anova_sentences
    from handlab.analysis.stats import StatsError

    blocks: list[Block] = [heading(2, "Gestures compared across users"), paragraph(
        "One-way repeated-measures ANOVA over the gestures of each user's accuracy per gesture "
        "(users without a trial of every gesture left out); Greenhouse-Geisser-corrected where "
        f"Mauchly's test rejects sphericity at alpha = {alpha:g} or cannot be computed.")]
    for column, label in ACCURACY_MEASURES.items():
        if column not in trials:
            continue
        try:
            table = gesture_anova(trials, gestures, column)
        except StatsError as exc:
            blocks.append(paragraph(f"{label.capitalize()}: not computed ({exc})."))
            continue
        n = table.attrs["n_subjects"]
        left = table.attrs["excluded_subjects"]
        who = f"{n} users" + (f"; left out (a gesture missing): {', '.join(left)}" if left else "")
        blocks.append(paragraph(f"{label.capitalize()} ({who}): "
                                + " ".join(anova_sentences(table, label, alpha))))
    return blocks


def gesture_accuracy_section(ctx: ReportContext) -> list[Block]:
    """Section ``gesture-accuracy``: methods, the ELM training and testing accuracy per user
    (``gesture-calibration`` summaries), Table I (trial and sample accuracy per user and
    gesture), the least accurate gesture and the confusion matrix (table and figure), from the
    completed ``gesture`` trials.

    Raises
    ------
    AnalysisError
        No completed ``gesture`` row with a prediction.
    """
    reader, figs = ctx.reader, ctx.fig_dir
    trials = _gesture_rows(ctx)
    several = ctx.several_sessions
    sessions = ctx.sessions
    proto = ctx.protocol
    gestures = _gestures(ctx, trials)
    planned = sum(1 for s in sessions if s["name"] in set(trials["session"])
                  for e in s["plan"] if e["kind"] == _KIND)
    blocks: list[Block] = [heading(2, "Methods"),
                           paragraph(f"Gesture trials: {planned} planned, {len(trials)} with a "
                                     "result row."),
                           _methods(proto, gestures, trials)]
    train = _training_table(reader, set(trials["session"]), several)
    blocks += [heading(2, "ELM training"), paragraph(
        "Each user's labelled training recording; the ELM is fitted on the training "
        "repetitions and the testing accuracy is on the samples of the held-out "
        "repetitions, whole holds of every gesture that the fit never saw (paper 003: "
        "nearly 94 % at best).")]
    if len(train):
        blocks.append(_table(train, "Training and testing accuracy per user"))
    blocks += [heading(2, "Gesture recognition"), paragraph(
        "Two tables: the trial accuracy in the layout of Table I (one decision per "
        "trial) and, next to it, the sample accuracy, the measure comparable with the "
        "paper's Table I (see Methods)."),
               _table(accuracy_table(trials, gestures),
                      "Table I: gesture recognition results (trial accuracy, majority vote "
                      "over the hold window)"),
               _table(accuracy_table(trials, gestures, "sample_accuracy"),
                      "Sample accuracy (comparable with the paper's Table I): share of "
                      "hold-window samples classified correctly")]
    if any(g in PAPER_TABLE_I for g in gestures):
        paper = pd.DataFrame([{"user": f"USER {k + 1}", **{
            f"{g.upper()} - {i}": f"{PAPER_TABLE_I[g][k]:.2f} %"
            for i, g in enumerate(gestures) if g in PAPER_TABLE_I}} for k in range(3)])
        blocks.append(_table(paper, "Paper 003, Table I, for comparison (its gestures only)"))
    acc = trials.groupby("gesture")["correct"].mean()
    sacc = trials.groupby("gesture")["sample_accuracy"].mean()
    worst = min(gestures, key=lambda g: acc.get(g, np.inf))
    sworst = min(gestures, key=lambda g: sacc.get(g, np.inf))
    blocks.append(paragraph(f"Least accurate gesture over all users: {worst} "
                            f"({_pct(acc.get(worst, float('nan')))} of trials); by sample "
                            f"accuracy: {sworst} "
                            f"({_pct(sacc.get(sworst, float('nan')))} of samples)."))
    blocks += _comparison_blocks(trials, gestures,
                                 float(proto.get("analysis", {}).get("alpha", 0.05)))
    cm = confusion_matrix(trials, gestures)
    cm_rows = []
    for g in gestures:
        n = int(cm.loc[g].sum())
        cm_rows.append([g] + [f"{int(cm.loc[g, p])} ({_pct(cm.loc[g, p] / n) if n else '-'})"
                              for p in gestures] + [str(n)])
    blocks += [heading(2, "Confusion matrix"),
               Block("table", text="Trials by prompted (rows) and recognised (columns) "
                     "gesture, all users (row %)", header=["prompted"] + gestures + ["n"],
                     rows=cm_rows)]
    _confusion_figure(trials, gestures, figs / "confusion_matrix.png")
    blocks.append(Block("figure", src="figures/confusion_matrix.png",
                        alt="confusion matrices", text="Confusion matrices: all users and "
                        "each user (count and row %)."))
    return blocks


def gripper_commands_section(ctx: ReportContext) -> list[Block]:
    """Section ``gripper-commands``: what the recognised gestures asked the gripper to do,
    what was sent and what the rate limit held back (the ``gripper`` events of the completed
    ``gesture`` trials).

    Raises
    ------
    AnalysisError
        No completed ``gesture`` row with a prediction.
    """
    trials = _gesture_rows(ctx)
    reader, several = ctx.reader, ctx.several_sessions
    blocks: list[Block] = []
    log = gripper_log(reader, set(trials["session"]), several)
    blocks.append(heading(2, "Gripper commands"))
    if log.empty:
        blocks.append(paragraph("No gripper command was asked for."))
    else:
        summary = (log.groupby(["recognised", "command", "status"]).size()
                   .rename("count").reset_index())
        blocks.append(paragraph(
            f"{len(log)} commands asked for, {int((log['status'] == 'sent').sum())} sent, "
            f"{int((log['status'] == 'rate-limited').sum())} held back by the rate limit; "
            f"by command: " + ", ".join(f"{c} {n}" for c, n in
                                        log["command"].value_counts().items()) + "."))
        blocks.append(_table(summary, "Gripper commands by recognised gesture"))
        blocks.append(_table(log.head(12).assign(t_s=lambda d: d["t_s"].map("{:.2f}".format)),
                             "The first commands of the log (session time, s)"))
    return blocks
