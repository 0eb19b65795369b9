"""Report section of the assist-as-needed glove (trial kinds ``estimator-calibration``,
``grasp-estimate``, ``reference-force`` and ``aan-grasp``).

Section ``aan-grasp``: the estimator calibration (hold-out MSE of the RBF and BP networks),
the paper's Table 2 layout (MSE of RBF and BP per object of the ``comparison`` phase, over
subjects), the inter-session verification (F_EMG next to F_FSR per object of the
``verification`` phase; the paper's Fig. 6), the reference forces, and the AAN trials (F_FSR,
F_EMG, F_ref and the per-finger assistive force; the paper's Fig. 9) with the share of the
reference force the glove supplied. Objects are those of the data, in first-seen order.

The paper's comparison (Table 2: "RBFNN is more precise than BPNN"), which the paper states
from the MSE values without a test, is decided here across subjects
(:func:`estimator_comparison`): per object of the ``comparison`` phase, and over all its
objects, each subject's RBF MSE against its BP MSE (the mean over the subject's trials of the
object; for "all objects" the mean over the subject's objects) by a paired t-test and a
Wilcoxon signed-rank test (two-sided, :func:`handlab.analysis.stats.paired_tests`). The power
analysis (:mod:`handlab.analysis.power_tests`) repeats exactly these tests.
"""

from __future__ import annotations

from pathlib import Path

import pandas as pd

from handlab.analysis.errors import AnalysisError
from handlab.analysis.render import Block, heading, paragraph
from handlab.analysis.sections import ReportContext
from handlab.sessions.store import StoreReader

__all__ = ["aan_grasp_section", "mse_table", "mse_by_subject", "estimator_comparison",
           "ALL_OBJECTS"]

_KINDS = ("estimator-calibration", "grasp-estimate", "reference-force", "aan-grasp")


def _ms(v: pd.Series, d: int = 3) -> str:
    x = pd.to_numeric(v, errors="coerce").dropna().to_numpy(dtype=float)
    if len(x) == 0:
        return "-"
    return f"{x[0]:.{d}f}" if len(x) == 1 else f"{x.mean():.{d}f} ± {x.std(ddof=1):.{d}f}"


def mse_table(trials: pd.DataFrame, phase: str) -> pd.DataFrame:
    """Per object: MSE of the RBF and the BP network (N^2, mean ± SD over subjects) and the
    mean F_FSR and F_EMG (N) of the phase's trials."""
    t = trials[trials["phase"] == phase]
    rows = []
    for obj in dict.fromkeys(t["object"]):
        g = t[t["object"] == obj]
        rows.append({"object": obj, "RBF MSE (N²)": _ms(g["mse_rbf_n2"]),
                     "BP MSE (N²)": _ms(g["mse_bp_n2"]),
                     "mean F_FSR (N)": _ms(g["mean_f_fsr_n"], 2),
                     "mean F_EMG (N)": _ms(g["mean_f_emg_n"], 2), "n": str(len(g))})
    return pd.DataFrame(rows)


#: The ``object`` label of the comparison over all objects of a phase.
ALL_OBJECTS = "all objects"


def mse_by_subject(trials: pd.DataFrame, phase: str = "comparison") -> pd.DataFrame:
    """Each subject's MSE of the RBF and of the BP network per object of ``phase`` (mean over
    the subject's trials of the object), and over all objects (mean of the subject's objects).

    Returns
    -------
    DataFrame
        Columns ``object`` (the phase's objects in first-seen order, then
        :data:`ALL_OBJECTS`), ``subject``, ``rbf``, ``bp`` (N^2); no row without both values.
    """
    t = trials[trials["phase"] == phase] if "phase" in trials else trials.iloc[0:0]
    cols = ["object", "subject", "rbf", "bp"]
    if t.empty:
        return pd.DataFrame(columns=cols)
    t = t.assign(rbf=pd.to_numeric(t["mse_rbf_n2"], errors="coerce"),
                 bp=pd.to_numeric(t["mse_bp_n2"], errors="coerce")).dropna(subset=["rbf", "bp"])
    per = t.groupby(["object", "subject"], sort=False)[["rbf", "bp"]].mean().reset_index()
    order = list(dict.fromkeys(t["object"]))
    per["object"] = pd.Categorical(per["object"], categories=order)
    per = per.sort_values(["object", "subject"]).assign(object=lambda d: d["object"].astype(str))
    overall = (per.groupby("subject")[["rbf", "bp"]].mean().reset_index()
               .assign(object=ALL_OBJECTS))
    return pd.concat([per, overall], ignore_index=True)[cols]


def estimator_comparison(trials: pd.DataFrame, phase: str = "comparison") -> list[str]:
    """One sentence per object of ``phase`` (and over all objects): the subjects' mean RBF and
    BP MSE and the paired t-test and Wilcoxon test across subjects."""
    from handlab.analysis.apa import p_clause as p
    from handlab.analysis.stats import StatsError, paired_tests

    per = mse_by_subject(trials, phase)
    out = []
    for obj, g in per.groupby("object", sort=False):
        if len(g) < 2:
            out.append(f"{obj}: {len(g)} subject with both MSEs; a paired test needs 2.")
            continue
        try:
            r = paired_tests(g["rbf"].to_numpy(float), g["bp"].to_numpy(float))
        except (StatsError, ValueError) as exc:
            out.append(f"{obj}: the paired tests could not be computed ({exc}).")
            continue
        verdict = "lower" if r["mean_x"] < r["mean_y"] else "not lower"
        out.append(f"{obj} ({r['n']} subjects): RBF MSE M = {r['mean_x']:.3f} N² "
                   f"(SD {r['sd_x']:.3f}) is {verdict} than BP M = {r['mean_y']:.3f} N² "
                   f"(SD {r['sd_y']:.3f}); paired t-test t({r['df']}) = {r['t']:.2f}, "
                   f"{p(r['p_t'])}; Wilcoxon signed-rank W = {r['w_stat']:.1f}, "
                   f"{p(r['p_wilcoxon'])}.")
    return out


def _table(df: pd.DataFrame, caption: str) -> Block:
    return Block("table", text=caption, header=list(df.columns),
                 rows=[[str(v) for v in r] for r in df.itertuples(index=False)])


def _traces_figure(reader: StoreReader, kind: str, path: Path, title: str) -> Path | None:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    atts = [a for a in reader.attempts("completed") if a["kind"] == kind]
    if not atts:
        return None
    first = atts[0]["subject"]
    atts = [a for a in atts if a["subject"] == first]
    fig = Figure(figsize=(11, 3.2 * len(atts)))
    FigureCanvasAgg(fig)
    for i, a in enumerate(atts):
        ax = fig.add_subplot(len(atts), 1, i + 1)
        fsr = reader.stream(a["id"], "fsr")
        t0 = a["started_s"]
        ax.plot(fsr.t_s - t0, fsr.data.sum(axis=1), "o-", ms=3, label="F_FSR (sum of FSRs)")
        names = reader.stream_names(a["id"])
        if "estimate" in names:
            est = reader.stream(a["id"], "estimate")
            ax.plot(est.t_s - t0, est.data[:, 1], label="F_EMG (RBF)")
            ax.plot(est.t_s - t0, est.data[:, 2], label="F_EMG (BP)", alpha=0.7)
        if "assist" in names:
            s = reader.stream(a["id"], "assist")
            res = reader.results(a["id"])[0]
            ax.plot(s.t_s - t0, s.data[:, 0], label="F_EMG (RBF)")
            for j, finger in enumerate(("thumb", "index", "middle")):
                ax.plot(s.t_s - t0, s.data[:, 2 + j], lw=0.8, label=f"assist {finger}")
            ax.axhline(res["f_ref_n"], color="k", ls="--", lw=1, label="F_ref")
        ax.set_ylabel("force [N]")
        ax.set_title(f"subject {a['subject']}, {a['conditions'].get('object', '')}")
        ax.legend(loc="upper right", fontsize=8, ncol=3)
    fig.axes[-1].set_xlabel("time since the trial started [s]")
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    return path


def _calibration_text(ctx: ReportContext) -> str:
    est = ctx.protocol.get("estimator", {})
    cal = [t for _b, t in ctx.trial_specs("estimator-calibration")]
    n_train = " / ".join(dict.fromkeys(str(t.get("n_train", 900)) for t in cal)) or "?"
    n_hold = " / ".join(dict.fromkeys(str(t.get("n_holdout", 100)) for t in cal)) or "?"
    hidden = [str(n) for n in est.get("bp_hidden", [50, 10])]
    layers = (f"a hidden layer of {hidden[0]} nodes" if len(hidden) == 1 else
              f"hidden layers of {', '.join(hidden[:-1])} and {hidden[-1]} nodes")
    rates = [r["fsr_rate_hz"] for r in ctx.protocol.get("roles", {}).values()
             if isinstance(r, dict) and isinstance(r.get("fsr_rate_hz"), int | float)]
    rate = f" ({' / '.join(f'{x:g}' for x in dict.fromkeys(rates))} Hz)" if rates else ""
    return (f"EMG RMS over {est.get('rms_window_samples', 100)} samples paired with F_FSR = "
            f"F_thumb + F_index + F_middle at the FSR rate{rate}; the first "
            f"{n_train} pairs train the networks, the next {n_hold} (recorded after them) are "
            f"the hold-out. RBF: {est.get('rbf_centers', 60)} Gaussian nodes, every parameter "
            f"trained by gradient descent, centres initialised by k-means; BP: {layers}, "
            "linear output.")


def aan_grasp_section(ctx: ReportContext) -> list[Block]:
    """Section ``aan-grasp``: estimator calibration (hold-out MSE), comparison (Table 2),
    inter-session verification, reference forces and the assist-as-needed trials, from the
    rows and streams of the completed glove trials.

    Raises
    ------
    AnalysisError
        No completed row of the glove kinds.
    """
    reader, figs = ctx.reader, ctx.fig_dir
    trials = ctx.label_subjects(ctx.kind_rows(*_KINDS))
    if trials.empty:
        raise AnalysisError(f"store {str(ctx.store_path)!r} has no completed glove trials "
                            f"({', '.join(_KINDS)}) for the report section 'glove-assistance'")
    cal = trials[trials["phase"] == "calibration"]
    blocks: list[Block] = [
        heading(2, "Estimator calibration"), paragraph(_calibration_text(ctx)),
        _table(pd.DataFrame([{"subject": r.subject, "object": r.object,
                              "RBF hold-out MSE (N²)": f"{r.mse_rbf_n2:.3f}",
                              "BP hold-out MSE (N²)": f"{r.mse_bp_n2:.3f}"}
                             for r in cal.itertuples()]), "Hold-out MSE per subject")]
    blocks += [heading(2, "Estimator comparison"),
               _table(mse_table(trials, "comparison"),
                      "Table 2: MSE of the RBF and BP networks per object (online, "
                      "against F_FSR; mean ± SD over subjects)")]
    comparison = estimator_comparison(trials, "comparison")
    if comparison:
        blocks.append(paragraph("RBF against BP across subjects (paired t-test and Wilcoxon "
                                "signed-rank test of each subject's MSE):"))
        blocks.append(Block("list", items=comparison))
    blocks += [heading(2, "Inter-session verification"),
               _table(mse_table(trials, "verification"),
                      "F_EMG against F_FSR while grasping; where the FSR contact is poor, "
                      "F_FSR stays far below F_EMG")]
    if _traces_figure(reader, "grasp-estimate", figs / "online_estimation.png",
                      "Online estimation: F_EMG and F_FSR (first subject)"):
        blocks.append(Block("figure", src="figures/online_estimation.png",
                            alt="online estimation", text="Fig. 6: online estimation, "
                            "F_EMG of both networks next to F_FSR."))
    ref = trials[trials["phase"] == "reference"]
    blocks += [heading(2, "Reference force"), _table(pd.DataFrame([
        {"subject": r.subject, "object": r.object, "F_ref (N)": f"{r.f_ref_n:.2f}",
         "measured by": r.source, "F_FSR (N)": f"{r.mean_f_fsr_n:.2f}",
         "F_EMG (N)": f"{r.mean_f_emg_n:.2f}"} for r in ref.itertuples()]),
        "Reference force per object (by FSR, or by EMG where the FSR contact is poor)")]
    aan = trials[trials["phase"] == "aan"]
    blocks += [heading(2, "Assist-as-needed trials"), paragraph(
        "F_assist = F_ref - F_EMG, clipped to [0, glove maximum] and split palmar (thumb "
        "1/2, index 1/4, middle 1/4) or pincer. The share is the mean assistive force over "
        "the trial (after the first 3 s) divided by F_ref."),
        _table(pd.DataFrame([{"subject": r.subject, "object": r.object, "grasp": r.grasp,
                              "F_ref (N)": f"{r.f_ref_n:.2f}",
                              "mean F_EMG (N)": f"{r.mean_f_emg_n:.2f}",
                              "mean F_assist (N)": f"{r.mean_assist_n:.2f}",
                              "share by the glove": f"{100 * r.assist_share:.1f} %"}
                             for r in aan.itertuples()]), "AAN trials")]
    if len(aan):
        blocks.append(paragraph(
            "Share of the reference force supplied by the glove, over all AAN trials: "
            f"{_ms(aan['assist_share'] * 100, 1)} %."))
    if _traces_figure(reader, "aan-grasp", figs / "aan_traces.png",
                      "AAN trials: F_FSR, F_EMG, F_ref and the assistive force per finger"):
        blocks.append(Block("figure", src="figures/aan_traces.png", alt="AAN traces",
                            text="Fig. 9: AAN control, first subject."))
    return blocks
