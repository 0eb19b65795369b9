"""Report section of the ESF grasp sets (trial kind ``esf-grasp``).

Section ``esf-success-ratios``: how grasps are counted, the success ratio per object per
condition (NESF, WESF, WVM: those present in the data) for the healthy subjects pooled (the
paper's Fig. 9) and for the amputee(s) (Fig. 12), each as a table and a grouped bar chart, the
success ratio per subject, and for each group a paired test across objects of whether WESF
exceeds NESF (and how WESF compares with WVM).

The success ratio of an object under a condition is successes / grasps over its rows: every
grasp counts, whether it succeeded or not, and a retry after a slip is the next grasp.
A subject is in the amputee group when the simulated profile stored with the session says so,
or, for real subjects (no stored profile), when the pseudonymous id starts with ``amp``.
Only the rows of ``esf-grasp`` trials are read, and the objects are those of the data in
first-seen order; when the store holds several sessions, a subject is ``session/subject`` so
that runs with the same ids stay apart.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pandas as pd

from handlab.analysis.apa import format_p
from handlab.analysis.errors import AnalysisError
from handlab.analysis.render import Block, heading, paragraph
from handlab.analysis.sections import ReportContext
from handlab.analysis.stats import StatsError, paired_tests
from handlab.sessions.store import StoreReader

__all__ = ["esf_success_ratios_section", "CONDITIONS", "success_table", "amputee_subjects",
           "paired_sentence"]

_KIND = "esf-grasp"
#: The feedback conditions of an ``esf-grasp`` trial, in report order.
CONDITIONS = ("NESF", "WESF", "WVM")
_COLOURS = {"NESF": "#bbbbbb", "WESF": "#4477aa", "WVM": "#ee6677"}
_OTHER_COLOURS = ("#228833", "#ccbb44", "#66ccee", "#aa3377")


def _conditions(trials: pd.DataFrame) -> list[str]:
    """The conditions of the rows: those of :data:`CONDITIONS` first, then any other."""
    have = list(dict.fromkeys(trials["condition"].dropna()))
    return [c for c in CONDITIONS if c in have] + [c for c in have if c not in CONDITIONS]


def amputee_subjects(reader: StoreReader) -> set[tuple[str, str]]:
    """``(session, subject)`` pairs of the amputee group: ``profile["amputee"]`` when a
    simulated profile is stored, else an id starting with ``amp`` (any case)."""
    out = set()
    for s in reader.subjects():
        prof = s["profile"]
        if prof is not None and "amputee" in prof:
            if prof["amputee"]:
                out.add((s["session"], s["subject"]))
        elif s["subject"].lower().startswith("amp"):
            out.add((s["session"], s["subject"]))
    return out


def success_table(trials: pd.DataFrame,
                  conditions: Sequence[str] = CONDITIONS) -> pd.DataFrame:
    """Success ratio per object and condition.

    Parameters
    ----------
    trials : DataFrame
        ``esf-grasp`` rows of :func:`handlab.analysis.store_io.trials_table` (columns ``object,
        condition, success`` and ``grasp_type, target_grade``).
    conditions : sequence of str
        The conditions to give columns to (a condition without grasps gets zero counts).

    Returns
    -------
    DataFrame
        One row per object in first-seen order: ``object, grasp_type, target_grade``, then
        for each condition ``<C>_ratio`` (successes / grasps, NaN without grasps),
        ``<C>_successes`` and ``<C>_grasps``.
    """
    rows = []
    for obj in dict.fromkeys(trials["object"]):
        g = trials[trials["object"] == obj]
        row = {"object": obj, "grasp_type": g["grasp_type"].iloc[0],
               "target_grade": int(g["target_grade"].iloc[0])}
        for c in conditions:
            s = g.loc[g["condition"] == c, "success"].astype(int)
            row[f"{c}_ratio"] = float(s.mean()) if len(s) else float("nan")
            row[f"{c}_successes"] = int(s.sum())
            row[f"{c}_grasps"] = int(len(s))
        rows.append(row)
    return pd.DataFrame(rows)


def _cell(k: int, n: int) -> str:
    return "-" if n == 0 else f"{100.0 * k / n:.1f} % ({k}/{n})"


def _present(tab: pd.DataFrame, conditions: Sequence[str]) -> list[str]:
    return [c for c in conditions if tab[f"{c}_grasps"].sum() > 0]


def _table_block(tab: pd.DataFrame, conditions: Sequence[str], caption: str) -> Block:
    conds = _present(tab, conditions)
    header = ["object", "grasp type", "target grade"] + conds
    rows = [[r["object"], r["grasp_type"], str(r["target_grade"])]
            + [_cell(r[f"{c}_successes"], r[f"{c}_grasps"]) for c in conds]
            for _, r in tab.iterrows()]
    rows.append(["all objects", "", ""] + [_cell(int(tab[f"{c}_successes"].sum()),
                                                 int(tab[f"{c}_grasps"].sum())) for c in conds])
    return Block("table", text=caption, header=header, rows=rows)


def paired_sentence(tab: pd.DataFrame, a: str, b: str, group: str) -> str:
    """Whether condition ``a`` exceeds ``b`` over all grasps, with a paired t-test and a
    Wilcoxon signed-rank test across objects (one success ratio per object and condition)."""
    both = tab[(tab[f"{a}_grasps"] > 0) & (tab[f"{b}_grasps"] > 0)]
    if both.empty:
        return f"{group}: no object was grasped under both {a} and {b}; no comparison."
    ka, na = int(both[f"{a}_successes"].sum()), int(both[f"{a}_grasps"].sum())
    kb, nb = int(both[f"{b}_successes"].sum()), int(both[f"{b}_grasps"].sum())
    ra, rb = ka / na, kb / nb
    verdict = "exceeds" if ra > rb else ("equals" if ra == rb else "does not exceed")
    head = (f"{group}: the {a} success ratio over all grasps ({100 * ra:.1f} %, {ka}/{na}) "
            f"{verdict} the {b} one ({100 * rb:.1f} %, {kb}/{nb}).")
    x = both[f"{a}_ratio"].to_numpy(dtype=float)
    y = both[f"{b}_ratio"].to_numpy(dtype=float)
    n = len(x)
    if n < 2:
        return head + f" A paired test needs at least 2 objects; {n} was grasped under both."
    d = x - y
    if np.all(d == 0):
        return head + (f" Across the {n} objects the ratios are identical, so neither the paired "
                       "t-test nor the Wilcoxon test is defined.")
    try:
        r = paired_tests(x, y)
    except (StatsError, ValueError) as exc:
        return head + f" The paired tests across objects could not be computed ({exc})."
    sd_d = float(np.std(d, ddof=1))
    t_text = (f"t({r['df']}) = {r['t']:.2f}, p {_p(r['p_t'])}" if sd_d > 0 else
              "t undefined (every object differs by the same amount)")
    return head + (f" Across the {n} objects (one ratio per object), {a} M = "
                   f"{100 * r['mean_x']:.1f} % (SD {100 * r['sd_x']:.1f}), {b} M = "
                   f"{100 * r['mean_y']:.1f} % (SD {100 * r['sd_y']:.1f}); paired t-test "
                   f"{t_text}; Wilcoxon signed-rank W = {r['w_stat']:.1f}, "
                   f"p {_p(r['p_wilcoxon'])}.")


def _p(p: float) -> str:
    text = format_p(p)
    return text if text.startswith("<") else f"= {text}"


def _bar_figure(tab: pd.DataFrame, conditions: Sequence[str], path: Path, title: str) -> Path:
    from handlab.analysis.figures import new_figure, save_figure

    conds = _present(tab, conditions)
    n = len(tab)
    fig = new_figure(max(6.0, 0.75 * n + 1.5), 3.8, bottom_in=0.9)
    ax = fig.add_subplot(1, 1, 1)
    width = 0.8 / max(1, len(conds))
    xs = np.arange(n)
    for i, c in enumerate(conds):
        ax.bar(xs + (i - (len(conds) - 1) / 2) * width, 100.0 * tab[f"{c}_ratio"].to_numpy(),
               width, label=c, color=_COLOURS.get(c, _OTHER_COLOURS[i % len(_OTHER_COLOURS)]),
               edgecolor="#333333", linewidth=0.5)
    ax.set_xticks(xs)
    ax.set_xticklabels(list(tab["object"]))
    ax.set_ylim(0, 105)
    ax.set_ylabel("success ratio [%]")
    ax.set_xlabel("object (Table 4)")
    ax.set_title(title, fontsize=10)
    ax.legend(loc="lower center", bbox_to_anchor=(0.5, -0.33), ncol=len(conds), frameon=False,
              fontsize=9)
    ax.grid(axis="y", color="#dddddd", linewidth=0.6)
    ax.set_axisbelow(True)
    return save_figure(fig, path)


def esf_success_ratios_section(ctx: ReportContext) -> list[Block]:
    """Section ``esf-success-ratios``, from the rows of the completed ``esf-grasp`` trials.

    Raises
    ------
    AnalysisError
        No completed ``esf-grasp`` row with an object and a result.
    """
    trials = ctx.kind_rows(_KIND)
    if len(trials) and {"success", "condition", "object"} <= set(trials.columns):
        trials = trials[trials["condition"].notna() & trials["object"].notna()
                        & trials["success"].notna()]
    else:
        trials = trials.iloc[0:0]
    if trials.empty:
        raise AnalysisError(f"store {str(ctx.store_path)!r} has no completed {_KIND!r} trials "
                            "for the report section 'esf-success-ratios'")
    pairs = amputee_subjects(ctx.reader)
    amp_rows = [(se, su) in pairs for se, su in zip(trials["session"], trials["subject"])]
    trials = ctx.label_subjects(trials)
    amputees = set(trials.loc[amp_rows, "subject"])
    conditions = _conditions(trials)
    blocks: list[Block] = [heading(2, "Grasps and how they are counted"), paragraph(
        "One trial is one grasp of one object: preshape by the object's grasp type, close by "
        "flexor contraction, lift and hold. A grasp succeeds when the object is lifted with no "
        "slip; a slip (or no contact) is a failure, and the subject's next try is the next "
        "grasp of that object, so every grasp counts whether it succeeded or not. Success "
        "ratio = successes / grasps. NESF: vision only; WESF: each motor's base-joint torque "
        "coded as a stimulation grade on electrodes A (thumb), B (index), C (other three "
        "fingers); WVM: the same grades on three vibration motors.")]
    healthy = trials[~trials["subject"].isin(amputees)]
    amp = trials[trials["subject"].isin(amputees)]
    sentences: list[str] = []
    for label, part, fig_no, fname in (
            ("Healthy subjects (pooled)", healthy, "Fig. 9", "success_healthy.png"),
            ("Amputee", amp, "Fig. 12", "success_amputee.png")):
        if part.empty:
            blocks += [heading(2, label), paragraph("No subject of this group in the store.")]
            continue
        who = ", ".join(sorted(part["subject"].unique()))
        tab = success_table(part, conditions)
        shown = _present(tab, conditions)
        blocks += [heading(2, f"{label}: success ratio per object ({fig_no})"),
                   _table_block(tab, conditions, f"Success ratio per object and condition, "
                                f"{label.lower()} ({who}); % (successes/grasps)")]
        _bar_figure(tab, conditions, ctx.fig_dir / fname,
                    f"{fig_no}: grasp success, {label.lower()}")
        blocks.append(Block("figure", src=f"figures/{fname}", alt=f"{fig_no} {label}",
                            text=f"{fig_no}: success ratio per object, {' / '.join(shown)}, "
                                 f"{label.lower()}."))
        group_sentences = []
        if "WESF" in conditions and "NESF" in conditions:
            group_sentences.append(paired_sentence(tab, "WESF", "NESF", label))
        if "WESF" in conditions and "WVM" in conditions and tab["WVM_grasps"].sum() > 0:
            group_sentences.append(paired_sentence(tab, "WESF", "WVM", label))
        blocks += [paragraph(s) for s in group_sentences]
        sentences += group_sentences
    per_subject = []
    for sub in sorted(trials["subject"].unique()):
        g = trials[trials["subject"] == sub]
        row = [sub, "amputee" if sub in amputees else "healthy"]
        for c in conditions:
            s = g.loc[g["condition"] == c, "success"].astype(int)
            row.append(_cell(int(s.sum()), len(s)))
        per_subject.append(row)
    blocks += [heading(2, "Success ratio per subject"),
               Block("table", text="All objects pooled, per subject",
                     header=["subject", "group", *conditions], rows=per_subject),
               heading(2, "Summary")]
    blocks += [paragraph(s) for s in sentences]
    if not sentences:
        blocks.append(paragraph("No two conditions to compare (WESF with NESF or WVM)."))
    return blocks
