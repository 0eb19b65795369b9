"""Power tests of the ESF, gesture, glove and motion-pattern report sections: each decides what
its section decides, checked against p-values computed here with scipy and pingouin."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pingouin
import pytest
from scipy import stats

from handlab.analysis.power import pilot_power, simulated_power
from handlab.analysis.power_tests import Excluded, subject_tests
from handlab.analysis.report_esf import paired_sentence, success_table
from handlab.analysis.report_gesture import gesture_anova
from handlab.analysis.report_glove import ALL_OBJECTS, estimator_comparison
from handlab.analysis.report_patterns import clustering_comparison

OBJECTS = ["G1", "G2", "G3", "G4", "H1", "P1"]


# -- ESF: paired test across objects of the cohort's pooled success ratios -------------------

def _esf_trials(n_subjects: int, seed: int, grasps: int = 6, amputees: int = 0) -> pd.DataFrame:
    rng = np.random.default_rng(seed)
    base = rng.uniform(0.4, 0.8, len(OBJECTS))
    rows = []
    for s in range(n_subjects + amputees):
        amp = s >= n_subjects
        sub = f"amp-{s:02d}" if amp else f"S{s:03d}"
        for o, obj in enumerate(OBJECTS):
            for cond, lift in (("NESF", 0.0), ("WESF", 0.12), ("WVM", 0.05)):
                for _ in range(grasps):
                    rows.append(dict(subject=sub, session="s", kind="esf-grasp", object=obj,
                                     condition=cond, grasp_type="grasp", target_grade=3,
                                     success=bool(rng.random() < min(1, base[o] + lift)),
                                     amputee=amp))
    return pd.DataFrame(rows)


ESF_PROTOCOL = {"analysis": {"report": ["esf-success-ratios"], "alpha": 0.05}}


def _pooled_p(trials: pd.DataFrame, chosen: list[str], a: str, b: str) -> tuple[float, float]:
    t = trials[trials["subject"].isin(chosen)]
    ra = t[t["condition"] == a].groupby("object", sort=False)["success"].mean()
    rb = t[t["condition"] == b].groupby("object", sort=False)["success"].mean()
    return (float(stats.ttest_rel(ra[OBJECTS], rb[OBJECTS]).pvalue),
            float(stats.wilcoxon(ra[OBJECTS], rb[OBJECTS]).pvalue))


@pytest.mark.parametrize("seed", [1, 2])
def test_esf_decides_the_sections_paired_tests_across_objects(seed):
    trials = _esf_trials(8, seed, amputees=1)
    subjects = sorted(trials["subject"].unique())
    tests, without = subject_tests(ESF_PROTOCOL, trials, subjects)
    assert without == []
    assert [t.analysis for t in tests] == [
        "healthy: WESF vs NESF across objects", "healthy: WESF vs WVM across objects",
        "amputee: WESF vs NESF across objects", "amputee: WESF vs WVM across objects"]
    rows = np.array([0, 2, 3, 5, 6])
    chosen = [subjects[i] for i in rows]
    for t, (a, b) in zip(tests[:2], [("WESF", "NESF"), ("WESF", "WVM")]):
        p_t, p_w = _pooled_p(trials, chosen, a, b)
        got = t.decide(rows)
        assert got["paired t-test"] == pytest.approx(p_t, rel=1e-10)
        assert got["Wilcoxon"] == pytest.approx(p_w, rel=1e-10)
        # the same numbers the report section prints for this cohort
        tab = success_table(trials[trials["subject"].isin(chosen)], ["NESF", "WESF", "WVM"])
        assert f"p = {p_t:.3f}".replace("0.", ".") in paired_sentence(tab, a, b, "Healthy") \
            or p_t < 0.001
    # the amputee tests see only the amputee: a cohort without them cannot be analysed
    with pytest.raises(Excluded):
        tests[2].decide(rows)
    # the section tests the amputee alone, across objects: so does the power test
    p_t, p_w = _pooled_p(trials, ["amp-08"], "WESF", "NESF")
    assert tests[2].decide(np.array([8])) == pytest.approx({"paired t-test": p_t,
                                                            "Wilcoxon": p_w}, rel=1e-10)


def test_esf_cohort_without_two_comparable_objects_is_lost():
    trials = _esf_trials(4, 3)
    trials = trials[trials["object"].isin(["G1"]) | (trials["condition"] != "WESF")]
    subjects = sorted(trials["subject"].unique())
    tests, _ = subject_tests(ESF_PROTOCOL, trials, subjects)
    with pytest.raises(Excluded, match="1 object"):
        tests[0].decide(np.arange(4))
    table = simulated_power(tests[:1], [2, 3], draws=5, seed=1)
    assert (table["lost"] == 5).all() and (table["power"] == 0).all()


def test_esf_pilot_power_is_the_noncentral_t_of_the_object_differences():
    trials = _esf_trials(6, 4, grasps=8)
    subjects = sorted(trials["subject"].unique())
    tests, _ = subject_tests(ESF_PROTOCOL, trials, subjects)
    table = pilot_power(tests[:1], [3, 6, 24])
    # the formula by hand: per-object pooled differences d, per-subject variance s2
    t = trials[trials["condition"].isin(["WESF", "NESF"])]
    per = t.groupby(["subject", "object", "condition"])["success"].mean().unstack("condition")
    dsub = (per["WESF"] - per["NESF"]).unstack("object")[OBJECTS]
    pooled = t.groupby(["object", "condition"])["success"].mean().unstack("condition")
    d = (pooled["WESF"] - pooled["NESF"])[OBJECTS].to_numpy()
    s2 = float(dsub.var(ddof=1).mean())
    tau2 = max(0.0, float(np.var(d, ddof=1)) - s2 / 6)
    k = len(OBJECTS)
    for r in table.itertuples():
        dz = d.mean() / math.sqrt(tau2 + s2 / r.n)
        nc, crit = dz * math.sqrt(k), stats.t.ppf(0.975, k - 1)
        want = stats.nct.sf(crit, k - 1, nc) + stats.nct.cdf(-crit, k - 1, nc)
        assert r.power_ncf == pytest.approx(want, rel=1e-6)
    assert list(table["power_ncf"]) == sorted(table["power_ncf"])


# -- gesture: one-way RM ANOVA over gestures ----------------------------------------------------

GESTURES = ["relaxed", "fist", "pinch"]
GESTURE_PROTOCOL = {"gesture": {"gestures": GESTURES},
                    "analysis": {"report": ["gesture-accuracy"], "alpha": 0.05}}


def _gesture_trials(n_subjects: int, seed: int, trials: int = 10) -> pd.DataFrame:
    rng = np.random.default_rng(seed)
    rows = []
    for s in range(n_subjects):
        skill = rng.normal(0, 0.08)
        for g, base in zip(GESTURES, (0.65, 0.85, 0.9)):
            for _ in range(trials):
                acc = float(np.clip(base + skill + rng.normal(0, 0.1), 0, 1))
                rows.append(dict(subject=f"S{s:03d}", session="s", kind="gesture", gesture=g,
                                 predicted=g, correct=bool(rng.random() < acc),
                                 sample_accuracy=acc))
    return pd.DataFrame(rows)


@pytest.mark.parametrize("seed", [5, 6])
def test_gesture_decides_the_rm_anova_of_the_section(seed):
    trials = _gesture_trials(9, seed)
    subjects = sorted(trials["subject"].unique())
    tests, _ = subject_tests(GESTURE_PROTOCOL, trials, subjects)
    assert [t.analysis for t in tests] == ["anova trial accuracy over gestures",
                                           "anova sample accuracy over gestures"]
    rows = np.array([0, 1, 3, 4, 6, 8])
    chosen = [subjects[i] for i in rows]
    sel = trials[trials["subject"].isin(chosen)]
    for t, column in zip(tests, ["correct", "sample_accuracy"]):
        means = sel.assign(v=sel[column].astype(float)).groupby(
            ["subject", "gesture"], as_index=False)["v"].mean()
        aov = pingouin.rm_anova(means, dv="v", within="gesture", subject="subject",
                                correction=True)
        corrected = not bool(aov["sphericity"].iloc[0])
        want = float(aov["p_GG_corr"].iloc[0] if corrected else aov["p_unc"].iloc[0])
        got = t.decide(rows)["gesture"]
        assert got == pytest.approx(want, rel=1e-8)
        section = gesture_anova(sel, GESTURES, column)
        row = section.iloc[0]
        assert (row.p_gg if corrected else row.p_unc) == pytest.approx(got, rel=1e-12)


def test_gesture_pilot_power_is_the_noncentral_f():
    trials = _gesture_trials(6, 7)
    subjects = sorted(trials["subject"].unique())
    tests, _ = subject_tests(GESTURE_PROTOCOL, trials, subjects)
    table = pilot_power(tests[1:], [4, 8])
    y = tests[1].values
    n0, k = y.shape
    dev = y - y.mean(axis=1, keepdims=True) - y.mean(axis=0) + y.mean()
    ss_eff = n0 * float(np.sum((y.mean(axis=0) - y.mean()) ** 2))
    ss_err = float(np.sum(dev ** 2))
    f2 = ss_eff * (n0 - 1) / (n0 * ss_err)
    for r in table.itertuples():
        df1, df2 = r.eps_gg * (k - 1), r.eps_gg * (k - 1) * (r.n - 1)
        lam = r.n * (k - 1) * f2 * r.eps_gg
        want = stats.ncf.sf(stats.f.ppf(0.95, df1, df2), df1, df2, lam)
        assert r.power_ncf == pytest.approx(want, rel=1e-6)
        assert 0 <= r.power_pingouin <= 1


# -- glove: RBF against BP MSE, paired across subjects ------------------------------------------

GLOVE_PROTOCOL = {"analysis": {"report": ["glove-assistance"], "alpha": 0.05}}


def _glove_trials(n_subjects: int, seed: int) -> pd.DataFrame:
    rng = np.random.default_rng(seed)
    rows = []
    for s in range(n_subjects):
        for obj, base in (("soft bottle", 1.2), ("thin book", 0.8), ("thick box", 1.1)):
            for _ in range(2):
                rbf = base + rng.gamma(2, 0.2)
                rows.append(dict(subject=f"S{s:03d}", session="s", kind="grasp-estimate",
                                 phase="comparison", object=obj, mse_rbf_n2=rbf,
                                 mse_bp_n2=rbf + rng.normal(0.4, 0.5)))
        rows.append(dict(subject=f"S{s:03d}", session="s", kind="grasp-estimate",
                         phase="verification", object="wood", mse_rbf_n2=9.0, mse_bp_n2=1.0))
    return pd.DataFrame(rows)


def test_glove_decides_paired_tests_of_rbf_against_bp():
    trials = _glove_trials(7, 8)
    subjects = sorted(trials["subject"].unique())
    tests, _ = subject_tests(GLOVE_PROTOCOL, trials, subjects)
    assert [t.analysis for t in tests] == [
        "paired MSE RBF vs BP, soft bottle", "paired MSE RBF vs BP, thin book",
        "paired MSE RBF vs BP, thick box", f"paired MSE RBF vs BP, {ALL_OBJECTS}"]
    rows = np.array([0, 1, 2, 4, 6])
    chosen = [subjects[i] for i in rows]
    comp = trials[(trials["phase"] == "comparison") & trials["subject"].isin(chosen)]
    per = comp.groupby(["object", "subject"])[["mse_rbf_n2", "mse_bp_n2"]].mean()
    for t in tests:
        obj = t.analysis.split(", ", 1)[1]
        m = (per.groupby("subject").mean() if obj == ALL_OBJECTS else per.loc[obj])
        got = t.decide(rows)
        assert got["paired t-test"] == pytest.approx(
            stats.ttest_rel(m["mse_rbf_n2"], m["mse_bp_n2"]).pvalue, rel=1e-10)
        assert got["Wilcoxon"] == pytest.approx(
            stats.wilcoxon(m["mse_rbf_n2"], m["mse_bp_n2"]).pvalue, rel=1e-10)
    sentences = estimator_comparison(trials[trials["subject"].isin(chosen)])
    assert len(sentences) == 4 and sentences[-1].startswith(f"{ALL_OBJECTS} (5 subjects)")


# -- motion patterns: clusterings compared across subjects --------------------------------------

PATTERN_PROTOCOL = {"blocks": [{"id": "b", "trials": [{"kind": "motion-pattern-svm",
                                                        "table6_session": 2}]}],
                    "analysis": {"report": ["motion-patterns"], "alpha": 0.05}}


def _pattern_trials(n_subjects: int, seed: int) -> pd.DataFrame:
    rng = np.random.default_rng(seed)
    rows = []
    for s in range(n_subjects):
        sessions = [1] if s == 0 else [1, 2]        # subject 0 has no session 2: its last shows
        for k in sessions:
            for row, base in (("(I)", 0.9), ("(II)", 0.95), ("(I,III)", 0.9),
                              ("(II,III)", 0.82)):
                for pattern in (1, 2, 7, 9):
                    if pattern == 1 and row in ("(I)", "(I,III)"):
                        continue                   # no Threshold data of relaxation
                    rows.append(dict(subject=f"S{s:03d}", session="s",
                                     kind="motion-pattern-svm", session_index=k, row=row,
                                     pattern=pattern, training=row[1:].split(",")[0].strip(")"),
                                     success_ratio=float(np.clip(
                                         base + 0.02 * k + rng.normal(0, 0.05), 0, 1))))
    return pd.DataFrame(rows)


def test_patterns_decide_the_clustering_comparisons():
    trials = _pattern_trials(8, 9)
    subjects = sorted(trials["subject"].unique())
    tests, _ = subject_tests(PATTERN_PROTOCOL, trials, subjects)
    assert [t.analysis for t in tests] == ["paired proof (I,III) vs (II,III)",
                                           "paired training (I) vs (II)"]
    rows = np.array([0, 1, 2, 3, 5, 7])
    chosen = [subjects[i] for i in rows]
    sel = trials[trials["subject"].isin(chosen)]
    last = sel.groupby("subject")["session_index"].transform(lambda v: min(v.max(), 2))
    shown = sel[sel["session_index"] == last]
    m = shown.groupby(["subject", "row"])["success_ratio"].mean().unstack("row")
    for t, (a, b) in zip(tests, [("(I,III)", "(II,III)"), ("(I)", "(II)")]):
        got = t.decide(rows)
        assert got["paired t-test"] == pytest.approx(stats.ttest_rel(m[a], m[b]).pvalue,
                                                     rel=1e-10)
        assert got["Wilcoxon"] == pytest.approx(stats.wilcoxon(m[a], m[b]).pvalue, rel=1e-10)
    sentences = clustering_comparison(sel, 2)
    assert sentences[0].startswith("Proof (I,III)") and "6 subjects" in sentences[0]
