"""Calibration of a simulated population against the papers: every published figure of a
study beside the population's value of it.

:data:`FIGURES` holds, per report section (a section that a protocol's ``[analysis] report``
names to report its study's measures: a registry by section, as the report and the power
tests have), the figures the study's paper publishes (a mean and SD, or a range where the
paper gives per-user values or a bound), each with its unit, its
source (paper, table / figure / section) and a ``note`` the report prints (why a figure is
not comparable, or how the simulation departs from it). :func:`calibration_table` computes the
population's value of each figure from the trials table with the per-trial metrics the report
sections use, as a mean over subjects of each subject's value, with the between-subject SD,
and says whether it lies within the paper's SD (``|sim - paper| <= SD``), inside the
paper's range, or on the side of zero the paper states (a direction: one condition better than
another, where the paper prints no number or to check that its direction holds).

Figures the simulation cannot produce (``compute = None``) are listed with their reason; a
figure the population has no trials for is listed as not computable, with what is missing.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd

from handlab.analysis.errors import AnalysisError

__all__ = ["Figure", "FIGURES", "CALIBRATION_COLUMNS", "calibration_table", "known_study",
           "subject_values"]

#: Columns of :func:`calibration_table` (calibration.csv).
CALIBRATION_COLUMNS = ["study", "section", "measure", "condition", "unit", "paper_mean",
                       "paper_sd", "paper_low", "paper_high", "paper_direction", "sim_mean",
                       "sim_sd", "n_subjects", "within_sd", "status", "source", "note"]


@dataclass(frozen=True)
class Figure:
    """One published figure of a study.

    ``mean``/``sd`` as printed (``sd`` None when the paper gives none); ``low``/``high`` a
    range (per-user values, or a bound such as "larger than 95 %") that decides ``within_sd``
    when given. ``compute`` names the per-subject value (see :func:`subject_values`), None when
    the simulation does not produce the figure (``note`` says why). ``direction`` +1 or -1:
    the paper states only the sign of the figure (a difference between conditions), which
    then decides ``within_sd``.
    """

    measure: str
    condition: str
    unit: str
    source: str
    mean: float | None = None
    sd: float | None = None
    low: float | None = None
    high: float | None = None
    compute: str | None = None
    note: str = ""
    direction: int = 0


_P2 = "paper 002"
_P4 = "paper 004"
_F = "force tracking: subjects' mean over the 9 object x level transients"
_G3 = "paper 003, Table I (users 1-3)"


def _gesture(g: str, users: tuple[float, float, float], note: str = "") -> Figure:
    return Figure("accuracy", g, "%", _G3, mean=float(np.mean(users)),
                  sd=float(np.std(users, ddof=1)), low=min(users), high=max(users),
                  compute=f"gesture:{g}", note=note or "range: the three users' accuracies")


def _diff(a: str, va: tuple[float, ...], b: str, vb: tuple[float, ...], note: str) -> Figure:
    d = np.subtract(va, vb)
    return Figure(f"accuracy, {a} minus {b}", "per user", "points", _G3, mean=float(d.mean()),
                  sd=float(d.std(ddof=1)), low=float(d.min()), high=float(d.max()),
                  compute=f"gesture-diff:{a}:{b}", note=note)


_ESF_NOTES = {
    ("grasp", "WVM", "WESF"): (
        " The simulated healthy user feels grades 3-6 (the power grasps' targets) by vibration "
        "at least as well as by ESF (handlab.devices.sim.esf, calibrated for this figure), but "
        "with ESF power grasps already succeed near the ceiling, so vibration can hardly come "
        "out ahead"),
    ("hook", "WESF", "WVM"): (
        " The steel stick is a hook with a grade-5 target, the grade of the power grasps, and "
        "the simulated perception is per grade, not per grasp type; not changed further"),
    ("pinch", "WVM", "NESF"): (
        " The simulated pinch (the coin, grade 2) gains nothing from vibration: grade 2 is felt "
        "poorly by vibration ('skin is more sensitive to stimulation'); felt better it did not "
        "change the pinch, so nothing is changed for it"),
}


def _esf_direction(grasp_type: str, a: str, b: str, why: str) -> Figure:
    return Figure(f"success ratio, {a} minus {b}", f"{grasp_type} objects, per subject",
                  "points", "paper 001, section 4.2 (Fig. 9)", direction=1,
                  compute=f"esf-diff:{grasp_type}:{a}:{b}",
                  note=f"a direction only (the paper prints no ratio): '{why}'; within: "
                       "the simulated difference is positive."
                       + _ESF_NOTES.get((grasp_type, a, b), ""))


_NO_CAUSE = ("The paper gives no cause of its values (only the decoder comparison), so the "
             "simulated armband user is not changed for it")


def _reach(measure: str, unit: str, values: dict[str, tuple[float, float]], col: str,
           note: str = _NO_CAUSE) -> list[Figure]:
    return [Figure(measure, dec, unit, f"{_P4}, Table I", mean=m, sd=s,
                   compute=f"reach:{dec}:{col}", note=note)
            for dec, (m, s) in values.items()]


_AAN = (("soft bottle", 1.1628, 2.0669), ("thin book", 0.7776, 1.8848),
        ("bottle", 2.8387, 3.8784), ("thick box", 1.1364, 1.4585))
_BAL = {0.0: ("γ ≈ 0", (0.06, 0.03), (0.05, 0.03)),
        math.pi / 4: ("γ ≈ π/4", (0.15, 0.05), (0.05, 0.02)),
        math.pi / 2: ("γ ≈ π/2", (0.25, 0.05), (0.03, 0.02))}
_BAL_NOTES = {
    (math.pi / 2, "off"): (
        "the paper puts the drift down to the rest activity a sensor picks up when the forearm "
        "is held against gravity (section II-A, Fig. 5), the simulated user's posture load; "
        "a larger load matched this figure but lowered NMF+LR's acquisition rate in the "
        "target study, which runs with the forearm horizontal too, so it was not kept "
        "(handlab.devices.sim.armband)"),
    (math.pi / 4, "off"): (
        "the simulated posture offset grows as (1 - cos γ), the law the paper's compensation "
        "assumes (section II-A), so at π/4 it is 29 % of that at π/2, where the paper's 0.15 "
        "is 60 % of its 0.25; matching both would need another posture law in the world, "
        "not another trait of the subject, so it is not changed"),
    (math.pi / 2, "on"): (
        "the paper's compensated hold at π/2 is steadier than its holds at γ ≈ 0 (0.05-0.06); "
        "in the simulation the rest noise of a relaxed hand keeps every hold near 0.04, and "
        "the compensation removes the mean posture offset but not its fluctuation; the paper "
        "gives no cause for its steadier horizontal hold, so nothing is changed for it"),
}

#: Published figures per report section (the section that reports the study's measures, as
#: a protocol's ``[analysis] report`` names it), checked against the papers' text.
FIGURES: dict[str, tuple[Figure, ...]] = {
    "force-tracking": (
        Figure("settling time", "all objects and levels (pooled)", "s",
               f"{_P2}, section III-B / Fig. 8(c)", mean=23.28, sd=8.04,
               compute="force:settling_time_s",
               note="the paper's SD is over the pooled transients (4 subjects x 9); the "
                    "simulated SD is between subjects (each subject's mean). Where the simulated "
                    "subjects settle faster than the paper's: the paper names no cause of its "
                    "settling times beyond the subjects being naive, so the simulated subject "
                    "is not changed for it"),
        Figure("SSE", "all objects and levels (pooled)", "N²",
               f"{_P2}, section III-B / Fig. 8(c)", mean=25.92, sd=20.17,
               compute="force:sse_n2",
               note="the paper's SD is over the pooled transients; the simulated one between "
                    "subjects"),
    ),
    "reach-targets": (
        *_reach("acquisition rate", "%", {"nmf": (77.08, 0.13), "nmf-lr": (92.08, 5.39)},
                "acquisition_rate",
                note="the paper's NMF SD (0.13) is implausibly small beside its NMF+LR SD "
                     "(5.39); likely a fraction or a misprint. NMF+LR's higher rate (p = 0.02) "
                     "the paper puts down to the decoder (the regression), not to the "
                     "subjects. " + _NO_CAUSE),
        *_reach("path efficiency", "%", {"nmf": (43.16, 6.54), "nmf-lr": (44.63, 5.99)},
                "path_efficiency"),
        *_reach("completion time", "s", {"nmf": (2.68, 0.30), "nmf-lr": (2.17, 0.10)},
                "completion_time_s",
                note="NMF+LR's shorter completion time (p = 0.04) is the decoder's, not the "
                     "subjects'; where the simulated decoders complete equally fast the "
                     "paper's direction does not hold, and the cause would lie in the "
                     "decoders (handlab.models), not in the simulated subject. " + _NO_CAUSE),
        Figure("acquisition rate, NMF+LR minus NMF", "per subject", "points",
               f"{_P4}, Table I", mean=92.08 - 77.08, direction=1,
               compute="reach-diff:acquisition_rate",
               note="the paper's direction (p = 0.02): NMF+LR acquires more targets"),
        Figure("completion time, NMF+LR minus NMF", "per subject", "s", f"{_P4}, Table I",
               mean=2.17 - 2.68, direction=-1, compute="reach-diff:completion_time_s",
               note="the paper's direction (p = 0.04): NMF+LR completes faster; it is the "
                    "decoder's, not the subjects' (see completion time)"),
        *_reach("overshoot", "count", {"nmf": (0.55, 0.28), "nmf-lr": (0.61, 0.10)},
                "overshoots",
                note="the paper defines overshoot only by citation ([24], [31]); handlab counts "
                     "every exit of the cursor from the target before the 500 ms dwell "
                     "completes, which a cursor jittering at the target's edge makes often. "
                     + _NO_CAUSE),
    ),
    "posture-balance": tuple(
        Figure("mean distance from the origin", f"{label}, compensation {comp}", "range",
               f"{_P4}, Table II", mean=v[0], sd=v[1], compute=f"hold:{angle!r}:{comp}",
               note=_BAL_NOTES.get((angle, comp), ""))
        for angle, (label, off, on) in _BAL.items()
        for comp, v in (("off", off), ("on", on))),
    "gesture-accuracy": (
        _gesture("relaxed", (69.17, 52.62, 72.92), note=(
            "range: the three users' accuracies. The paper: a relaxed hand is straight for "
            "some users and slightly bent for others, and 'minimal to no movement' varies the "
            "strip readings; the simulated user's hold-to-hold spread of the relaxed curl was "
            "widened for it (handlab.devices.sim.smart_glove), but not so far that fists and "
            "pinches are lost to it. The paper's remedy, more training data from different "
            "users, points to a model that had not seen the user's own relaxed hand; the "
            "protocol trains one ELM per user, so a gap that remains lies in the training "
            "design, not in the simulated user")),
        _gesture("fist", (91.33, 100.0, 100.0)),
        _gesture("pinch", (100.0, 100.0, 100.0),
                 note="every pinch of the three users recognised (150 of 150); a simulated "
                      "pinch is now and then taken for another gesture by a model trained on "
                      "a few holds (7 per gesture; the paper does not say how many it used)"),
        _diff("relaxed", (69.17, 52.62, 72.92), "fist", (91.33, 100.0, 100.0),
               "the paper's direction: relaxed recognised far less often than the fist by "
               "every user (range over the users)"),
    ),
    "motion-patterns": (
        Figure("proof success ratio, trained testee (M)", "(I,III), mean over the 10 patterns",
               "%", "paper 001, section 4.1 / Fig. 6", low=95.0, high=100.0,
               compute="patterns:(I,III)",
               note="the paper: M's proof ratios 'larger than 95 % and very stable'; every "
                    "population subject is the first healthy subject of its session, i.e. "
                    "trained (testee M)"),
        Figure("proof success ratio, trained testee (M)", "(II,III), mean over the 10 patterns",
               "%", "paper 001, section 4.1 / Fig. 6", low=95.0, high=100.0,
               compute="patterns:(II,III)", note="as (I,III)"),
        Figure("proof success ratio, (I,III) minus (II,III)", "per subject", "points",
               "paper 001, section 4.1 / Fig. 6", direction=1,
               compute="patterns-diff:(I,III):(II,III)",
               note="a direction only: 'clustering II obtained lower proof ratios than "
                    "clustering I'; within: the simulated difference is positive"),
        Figure("training success ratio, (II) minus (I)", "per subject", "points",
               "paper 001, section 4.1 / Fig. 6", direction=1,
               compute="patterns-diff:(II):(I)",
               note="a direction only: 'testees could achieve higher training success ratios "
                    "with clustering II'; within: the simulated difference is positive. The "
                    "simulated trained testee classifies its own training data perfectly with "
                    "either clustering, so there is no difference to show; not changed (the "
                    "paper's Fig. 6 gives no cause beyond the clusterings themselves)"),
        *(Figure("success ratio, amputee, 5th session", f"{row}, mean over the patterns "
                 "printed", "%", "paper 001, Table 6", mean=float(np.mean(v)), compute=None,
                 note="the population has no amputee (its ids are pop-NNNNNN; the amputee "
                      "profile needs an id starting with 'amp')")
          for row, v in (("(I)", (73.85, 98.85, 94.81, 82.34, 96.38, 97.51, 94.58, 96.76,
                                  93.71)),
                         ("(II)", (94.7, 74.75, 99.25, 95.05, 82.85, 97.05, 97.55, 95.03,
                                   97.27, 93.88)),
                         ("(I,III)", (69.07, 91.29, 93.71, 74.75, 93.02, 94.23, 94.08,
                                      95.21, 92.14)),
                         ("(II,III)", (68.09, 99.35, 92.70, 73.85, 92.65, 94.81, 94.49,
                                       94.72, 90.01)))),
    ),
    "esf-success-ratios": (
        Figure("success ratio", "per object x NESF / WESF / WVM", "%",
               "paper 001, section 4.2 / Figs. 9, 12", compute=None,
               note="the paper shows the success ratios only as bar charts; no number is "
                    "printed, so only the directions it states are compared (below)"),
        *(_esf_direction(gt, a, b, why) for gt, a, b, why in (
            ("grasp", "WESF", "NESF", "more successful in power grasp with sensory feedback"),
            ("hook", "WESF", "NESF", "more successful in light circular 'hook' with feedback"),
            ("pinch", "WESF", "NESF", "more successful in 'pinch' with sensory feedback"),
            ("grasp", "WVM", "NESF", "more successful in power grasp with sensory feedback"),
            ("hook", "WVM", "NESF", "more successful in light circular 'hook' with feedback"),
            ("pinch", "WVM", "NESF", "more successful in 'pinch' with sensory feedback"),
            ("hook", "WESF", "WVM", "healthy subject: ESF worked better in 'hook'"),
            ("pinch", "WESF", "WVM", "healthy subject: ESF worked better in 'pinch'"),
            ("grasp", "WVM", "WESF", "healthy subject: vibrotactile feedback worked better in "
             "power grasp (higher frequencies easier to distinguish)"))),
    ),
    "glove-assistance": tuple(
        Figure("MSE of the EMG force estimate", f"{obj}, {net}", "N²", "paper 000, Table 2",
               mean=v,
               compute=f"aan:{obj}:{net.lower()}",
               note="one subject in the paper: no SD, so within_sd is not decided")
        for obj, rbf, bp in _AAN
        for net, v in (("RBF", rbf), ("BP", bp))) + (
        Figure("MSE, RBF minus BP", "mean over the 4 objects, per subject", "N²",
               "paper 000, Table 2", mean=float(np.mean([r - b for _o, r, b in _AAN])),
               direction=-1, compute="aan-diff",
               note="a direction only: the paper's RBF network estimates the force better than "
                    "its BP network on every object; within: the simulated difference is "
                    "negative. The paper explains it by the networks (the RBF's local Gaussian "
                    "nodes), not by the subject; where the simulated BP network does better, "
                    "the cause would lie in the estimators (handlab.models) or in a simulated "
                    "EMG-force relation smoother than a real one, and the subject is not "
                    "changed for it"),),
}


def _sections(protocol: dict[str, Any]) -> list[str]:
    return [str(s) for s in protocol.get("analysis", {}).get("report", [])]


def known_study(protocol: dict[str, Any]) -> bool:
    """Whether any of the protocol's ``[analysis] report`` sections has published figures in
    :data:`FIGURES`."""
    return any(s in FIGURES for s in _sections(protocol))


def _kind(trials: pd.DataFrame, kind: str) -> pd.DataFrame:
    return trials[trials["kind"] == kind] if "kind" in trials else trials.iloc[0:0]


def _per_subject(rows: pd.DataFrame, col: str, scale: float = 1.0) -> pd.Series:
    v = pd.to_numeric(rows[col], errors="coerce") if col in rows else pd.Series(dtype=float)
    return (v * scale).groupby(rows["subject"]).mean().dropna() if len(v) else v


def _force(trials: pd.DataFrame, col: str) -> pd.Series:
    return _per_subject(_kind(trials, "track-force-levels"), col)


def _reach_values(trials: pd.DataFrame, decoder: str, col: str) -> pd.Series:
    from handlab.analysis.report_cursor import decoder_table

    rows = _kind(trials, "reach-target")
    if rows.empty:
        return pd.Series(dtype=float)
    per, _ = decoder_table(rows)
    per = per[per["decoder"] == decoder]
    scale = 100.0 if col in ("acquisition_rate", "path_efficiency") else 1.0
    return (per.set_index("subject")[col].astype(float) * scale).dropna()


def _reach_diff(trials: pd.DataFrame, col: str) -> pd.Series:
    return (_reach_values(trials, "nmf-lr", col) - _reach_values(trials, "nmf", col)).dropna()


def _balance_values(trials: pd.DataFrame, angle: str, comp: str) -> pd.Series:
    rows = _kind(trials, "hold-posture")
    if rows.empty or "mean_distance" not in rows:
        return pd.Series(dtype=float)
    a = pd.to_numeric(rows["angle_rad"], errors="coerce")
    sel = rows[np.isclose(a, float(angle)) & (rows["compensation"].astype(str) == comp)]
    return _per_subject(sel, "mean_distance")


def _gesture_values(trials: pd.DataFrame, gesture: str) -> pd.Series:
    rows = _kind(trials, "gesture")
    return _per_subject(rows[rows["gesture"] == gesture], "correct", 100.0) if len(rows) \
        else pd.Series(dtype=float)


def _gesture_diff(trials: pd.DataFrame, a: str, b: str) -> pd.Series:
    return (_gesture_values(trials, a) - _gesture_values(trials, b)).dropna()


def _esf_diff(trials: pd.DataFrame, grasp_type: str, a: str, b: str) -> pd.Series:
    rows = _kind(trials, "esf-grasp")
    if rows.empty or not {"success", "condition", "grasp_type"} <= set(rows.columns):
        return pd.Series(dtype=float)
    rows = rows[rows["grasp_type"] == grasp_type]

    def ratio(c: str) -> pd.Series:
        return _per_subject(rows[rows["condition"] == c], "success", 100.0)

    return (ratio(a) - ratio(b)).dropna()


def _pattern_values(trials: pd.DataFrame, row: str) -> pd.Series:
    from handlab.analysis.report_patterns import session_means

    if "row" not in trials or "success_ratio" not in trials:
        return pd.Series(dtype=float)
    m = session_means(trials)
    m = m[m["row"] == row]
    return m.groupby("subject")["mean_success_pct"].mean().dropna()


def _pattern_diff(trials: pd.DataFrame, a: str, b: str) -> pd.Series:
    return (_pattern_values(trials, a) - _pattern_values(trials, b)).dropna()


def _aan_diff(trials: pd.DataFrame) -> pd.Series:
    from handlab.analysis.report_glove import ALL_OBJECTS, mse_by_subject

    per = mse_by_subject(trials, "comparison")
    per = per[per["object"] == ALL_OBJECTS].set_index("subject")
    return (per["rbf"].astype(float) - per["bp"].astype(float)).dropna()


def _aan_values(trials: pd.DataFrame, obj: str, net: str) -> pd.Series:
    from handlab.analysis.report_glove import mse_by_subject

    per = mse_by_subject(trials, "comparison")
    per = per[per["object"].astype(str).str.replace("_", " ").str.replace("-", " ") == obj]
    return per.set_index("subject")[net].astype(float).dropna()


_COMPUTE: dict[str, Callable[..., pd.Series]] = {
    "force": _force, "reach": _reach_values, "reach-diff": _reach_diff,
    "hold": _balance_values,
    "gesture": _gesture_values, "gesture-diff": _gesture_diff, "patterns": _pattern_values,
    "esf-diff": _esf_diff, "patterns-diff": _pattern_diff, "aan-diff": _aan_diff,
    "aan": _aan_values}


def subject_values(trials: pd.DataFrame, compute: str) -> pd.Series:
    """Each subject's value of the figure ``compute`` (``"<kind>:<args>"``, e.g.
    ``"reach:nmf:completion_time_s"``): a Series indexed by subject, NaN-free.

    Raises
    ------
    AnalysisError
        ``compute`` names no known computation.
    """
    head, *args = compute.split(":")
    if head not in _COMPUTE:
        raise AnalysisError(f"calibration compute {compute!r}: unknown; expected one of "
                            f"{sorted(_COMPUTE)} followed by its arguments")
    return _COMPUTE[head](trials, *args)


def calibration_table(protocol: dict[str, Any], trials: pd.DataFrame) -> pd.DataFrame:
    """The calibration table of a study on a population's (or a pilot's) trials.

    Parameters
    ----------
    protocol : dict
        The study's protocol (as loaded from its TOML); the figures are those of its
        ``[analysis] report`` sections found in :data:`FIGURES`.
    trials : DataFrame
        The trials table with its ``kind`` column
        (:func:`handlab.analysis.store_io.trials_table` ``with_kind=True``, or
        :func:`handlab.analysis.power.population_trials`).

    Returns
    -------
    DataFrame
        Columns :data:`CALIBRATION_COLUMNS`: the figure (``study`` — the protocol id —,
        ``section, measure, condition, unit``), the paper's ``paper_mean, paper_sd`` and
        ``paper_low, paper_high`` (NaN where not given), ``paper_direction`` (+1 / -1 where
        the paper states only a sign, else 0), the population's ``sim_mean`` and
        between-subject ``sim_sd`` (ddof 1) over ``n_subjects``, ``within_sd`` (True/False;
        None where undecidable), ``status`` ("ok", or why the value is missing), ``source``
        and ``note``.

    Raises
    ------
    AnalysisError
        None of the protocol's report sections has published figures.
    """
    sections = [s for s in _sections(protocol) if s in FIGURES]
    if not sections:
        raise AnalysisError(f"calibration: analysis.report {_sections(protocol)} has no section "
                            f"with published figures; sections with figures: {sorted(FIGURES)}")
    study = str(protocol.get("protocol", {}).get("id", ""))
    nan = float("nan")
    records = []
    for section in sections:
        for f in FIGURES[section]:
            records.append(_record(study, section, f, trials, nan))
    return pd.DataFrame(records, columns=CALIBRATION_COLUMNS)


def _record(study: str, section: str, f: Figure, trials: pd.DataFrame,
            nan: float) -> dict[str, Any]:
    rec = dict(study=study, section=section, measure=f.measure, condition=f.condition,
               unit=f.unit, paper_mean=nan if f.mean is None else f.mean,
               paper_sd=nan if f.sd is None else f.sd,
               paper_low=nan if f.low is None else f.low,
               paper_high=nan if f.high is None else f.high, paper_direction=f.direction,
               sim_mean=nan, sim_sd=nan, n_subjects=0, within_sd=None, source=f.source,
               note=f.note)
    if f.compute is None:
        rec["status"] = "not produced by the simulation (see note)"
        return rec
    v = subject_values(trials, f.compute)
    if v.empty:
        rec["status"] = f"not computable: the trials have no value for it ({f.compute})"
        return rec
    m = float(v.mean())
    rec.update(sim_mean=m, n_subjects=int(len(v)), status="ok",
               sim_sd=float(v.std(ddof=1)) if len(v) > 1 else nan)
    if f.direction:
        rec["within_sd"] = bool(m * f.direction > 0)
    elif f.low is not None and f.high is not None:
        rec["within_sd"] = bool(f.low - 1e-9 <= m <= f.high + 1e-9)
    elif f.mean is not None and f.sd is not None:
        rec["within_sd"] = bool(abs(m - f.mean) <= f.sd + 1e-9)
    return rec
