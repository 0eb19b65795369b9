"""Tests of analysis.stats and analysis.apa against committed R (car::Anova) reference output.

The reference files in tests/data/stats_reference/ were made by make_inputs.py and
make_reference.R there (see its README.md); R is not needed to run these tests.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pingouin as pg
import pytest
from scipy import stats

from handlab.analysis.apa import anova_sentences, format_f, format_p
from handlab.analysis.stats import DuplicateRowsError, RM_ANOVA_COLUMNS, MissingCellsError, StatsError, paired_tests, rm_anova

REF = Path(__file__).resolve().parents[1] / "data" / "stats_reference"
# case -> (dv, subject, within)
CASES = {
    "oneway_rm_anova_wide": ("score", "subject", ["time"]),
    "twoway_rm_anova2": ("Performance", "Subject", ["Time", "Metric"]),
    "twoway_obrienkaiser": ("score", "id", ["phase", "hour"]),
    "synthetic_3x3_n8": ("rmse", "subject", ["object", "level_n"]),
    "synthetic_3x3_n4": ("rmse", "subject", ["object", "level_n"]),
}
R_COLUMNS = ["ss_effect", "df1", "ss_error", "df2", "F", "p_unc", "eps_gg", "p_gg",
             "eps_hf", "p_hf", "mauchly_w", "mauchly_p"]


def load(case: str) -> pd.DataFrame:
    return pd.read_csv(REF / f"{case}.csv")


def run(case: str, data: pd.DataFrame | None = None, **kw) -> pd.DataFrame:
    dv, subject, within = CASES[case]
    return rm_anova(load(case) if data is None else data, dv, subject, within, **kw)


def r_ref(case: str) -> pd.DataFrame:
    return pd.read_csv(REF / f"{case}_R.csv")


def assert_matches_r(ours: pd.DataFrame, ref: pd.DataFrame, rows: list[int] | None = None) -> int:
    """Compare every value R gives (non-NA) to 1e-6 relative; return how many were compared."""
    rows = list(range(len(ref))) if rows is None else rows
    assert ours["effect"].iloc[rows].tolist() == ref["effect"].iloc[rows].tolist()
    compared = 0
    for col in R_COLUMNS:
        r_val = ref[col].to_numpy(dtype=float)[rows]
        have = ~np.isnan(r_val)
        np.testing.assert_allclose(ours[col].to_numpy(dtype=float)[rows][have], r_val[have],
                                   rtol=1e-6, atol=0, err_msg=col)
        compared += int(have.sum())
    return compared


# --- agreement with R --------------------------------------------------------------------------

@pytest.mark.parametrize("case", ["oneway_rm_anova_wide", "twoway_rm_anova2",
                                  "twoway_obrienkaiser", "synthetic_3x3_n8"])
def test_matches_r(case):
    table = run(case, missing="listwise")
    ref = r_ref(case)
    assert list(table.columns) == list(RM_ANOVA_COLUMNS)
    assert table.attrs["n_subjects"] == ref["n_subjects"].iloc[0]
    n_compared = assert_matches_r(table, ref)
    one_df = table["df1"] == 1
    # R gives every value for effects with more than 1 df (12 each) and the ANOVA row otherwise.
    assert n_compared == 12 * (~one_df).sum() + 6 * one_df.sum()
    assert (table.loc[one_df, ["eps_gg", "eps_hf"]] == 1).all().all()
    assert table.loc[one_df, ["mauchly_w", "mauchly_chi2", "mauchly_df", "mauchly_p"]].isna().all().all()
    assert (table.loc[one_df, "sphericity_note"] == "1 df: sphericity holds trivially").all()
    assert (table.loc[~one_df, "sphericity_note"] == "").all()


def test_oneway_listwise_equals_complete_cases_and_reports_exclusions():
    data = load("oneway_rm_anova_wide")
    listwise = run("oneway_rm_anova_wide", data, missing="listwise")
    assert listwise.attrs["excluded_subjects"] == ["P03", "P07", "P11"]
    assert listwise.attrs["n_subjects"] == 9
    assert "P03, P07, P11" in " ".join(listwise.attrs["notes"])
    complete = data[~data["subject"].isin(["P03", "P07", "P11"])]
    pd.testing.assert_frame_equal(run("oneway_rm_anova_wide", complete), listwise)


def test_too_few_subjects_for_interaction_mauchly_matches_r_elsewhere():
    table, ref = run("synthetic_3x3_n4"), r_ref("synthetic_3x3_n4")
    assert table.attrs["n_subjects"] == 4
    # Main effects: every R value agrees.
    assert assert_matches_r(table, ref, rows=[0, 1]) == 24
    inter = table.iloc[2]
    # R prints the ANOVA row of the interaction but no Mauchly test and no epsilons for it.
    assert ref.iloc[2][["eps_gg", "eps_hf", "mauchly_w", "mauchly_p"]].isna().all()
    assert assert_matches_r(table, ref, rows=[2]) == 6
    assert inter[["mauchly_w", "mauchly_chi2", "mauchly_df", "mauchly_p"]].isna().all()
    assert inter["sphericity_note"] == "not computable: 4 df but only 4 subjects, needs at least 5"
    # GG is still defined; pingouin computes it with independent code (and gives a meaningless
    # W of about 1e-16 for the singular matrix, which we must not report).
    pg_table = pg.rm_anova(load("synthetic_3x3_n4"), dv="rmse", subject="subject",
                           within=["object", "level_n"])
    assert inter["eps_gg"] == pytest.approx(pg_table["eps"].iloc[2], rel=1e-9)
    assert inter["p_gg"] == pytest.approx(
        stats.f.sf(inter["F"], inter["eps_gg"] * 4, inter["eps_gg"] * 12), rel=1e-9)
    assert inter["eps_hf"] > 1 and inter["p_hf"] == pytest.approx(inter["p_unc"], rel=1e-12)


# --- cross-check with pingouin -----------------------------------------------------------------

@pytest.mark.filterwarnings("ignore:The inplace keyword")  # inside pingouin, with pandas 3
@pytest.mark.parametrize("case", ["oneway_rm_anova_wide", "twoway_rm_anova2", "synthetic_3x3_n8"])
def test_agrees_with_pingouin(case):
    dv, subject, within = CASES[case]
    data = load(case).dropna()
    if case.startswith("oneway"):
        data = data[data[subject].isin(data[subject].value_counts().loc[lambda c: c == 4].index)]
    ours = rm_anova(data, dv, subject, within)
    theirs = pg.rm_anova(data, dv=dv, subject=subject, within=within[0] if len(within) == 1 else within,
                         correction=True, effsize="np2")
    theirs = theirs[theirs["Source"] != "Error"].reset_index(drop=True)
    for our_col, pg_col in [("F", "F"), ("p_unc", "p_unc"), ("eps_gg", "eps"), ("np2", "np2"),
                            ("p_gg", "p_GG_corr"), ("mauchly_w", "W_spher"), ("mauchly_p", "p_spher")]:
        ok = ours["df1"] > 1 if our_col.startswith("mauchly") else ours["df1"] > 0
        np.testing.assert_allclose(ours.loc[ok, our_col], theirs.loc[ok, pg_col], rtol=1e-8, err_msg=our_col)
    spher = pg.sphericity(data, dv=dv, subject=subject, within=within[-1])
    row = ours[ours["effect"] == within[-1]].iloc[0]
    assert row["mauchly_chi2"] == pytest.approx(spher.chi2, rel=1e-8)
    assert row["mauchly_df"] == spher.dof


def test_one_df_effect_is_a_squared_paired_t():
    data = load("twoway_rm_anova2")
    means = data.groupby(["Subject", "Time"])["Performance"].mean().unstack()
    t = stats.ttest_rel(means["Post"], means["Pre"])
    row = run("twoway_rm_anova2", data).iloc[0]
    assert row["F"] == pytest.approx(t.statistic**2, rel=1e-10)
    assert row["p_unc"] == pytest.approx(t.pvalue, rel=1e-10)


def test_duplicate_rows_are_averaged_and_noted():
    data = load("synthetic_3x3_n8")
    up, down = data.copy(), data.copy()
    up["rmse"] += 0.5
    down["rmse"] -= 0.5
    doubled = pd.concat([up, down]).sample(frac=1, random_state=0)
    table = run("synthetic_3x3_n8", doubled, aggregate="mean")
    pd.testing.assert_frame_equal(table, run("synthetic_3x3_n8"), check_like=False, rtol=1e-10)
    assert "72 subject x cell combinations had several rows (up to 2)" in table.attrs["notes"][0]
    assert "averaged (aggregate='mean'" in table.attrs["notes"][0]
    assert table.attrs["aggregated"] is True
    assert run("synthetic_3x3_n8").attrs["aggregated"] is False


def test_duplicate_rows_are_an_error_naming_them():
    data = load("synthetic_3x3_n8").reset_index(drop=True)
    extra = data.iloc[[5]].copy()
    extra.index = [1000]
    with pytest.raises(DuplicateRowsError) as info:
        run("synthetic_3x3_n8", pd.concat([data, extra]))
    cell = ", ".join(f"{k}={data.loc[5, k]}" for k in ("subject", "object", "level_n"))
    msg = str(info.value)
    assert msg.startswith(f"1 subject x cell combinations have several rows: {cell} (rows 5, 1000)")
    assert "aggregate='mean' or aggregate='median'" in msg
    with pytest.raises(StatsError, match=r"aggregate='sum' is not valid; expected 'error', "
                                         r"'mean' or 'median'"):
        run("synthetic_3x3_n8", aggregate="sum")


def test_median_aggregation_differs_from_mean_with_an_outlier():
    data = load("synthetic_3x3_n8")
    base = run("synthetic_3x3_n8", data)
    # three rows per cell: the value itself, the value itself, and an outlier far above it
    # (in one cell only: a shift of all of a subject's cells would leave F unchanged)
    outlier = data.assign(rmse=data["rmse"] + 100.0 * ((data["subject"] == "S1")
                                                       & (data["object"] == "box")))
    tripled = pd.concat([data, data, outlier])
    median = run("synthetic_3x3_n8", tripled, aggregate="median")
    pd.testing.assert_frame_equal(median, base, rtol=1e-10)
    assert "replaced by their median" in median.attrs["notes"][0]
    mean = run("synthetic_3x3_n8", tripled, aggregate="mean")
    assert not np.allclose(mean["F"], base["F"])


# --- errors ----------------------------------------------------------------------------------

def test_unknown_column_names_it_and_lists_columns():
    with pytest.raises(StatsError, match=r"column 'sse' \(dv\) not in the table; columns are: "
                                         r"subject, object, level_n, rmse"):
        rm_anova(load("synthetic_3x3_n8"), "sse", "subject", ["object", "level_n"])
    with pytest.raises(StatsError, match=r"column 'Object' \(within\) not in the table"):
        rm_anova(load("synthetic_3x3_n8"), "rmse", "subject", ["Object", "level_n"])


def test_missing_cell_names_subject_and_cell():
    data = load("synthetic_3x3_n8")
    gone = (data["subject"] == "S2") & (data["object"] == "box") & (data["level_n"] == 0.4)
    data = data[~gone].copy()
    data.loc[(data["subject"] == "S5") & (data["object"] == "cup") & (data["level_n"] == 0.2), "rmse"] = np.nan
    with pytest.raises(MissingCellsError, match=r"2 of 8 subjects have missing cells: "
                       r"subject 'S2' has no value for object=box, level_n=0\.4 \| "
                       r"subject 'S5' has no value for object=cup, level_n=0\.2\..*listwise"):
        run("synthetic_3x3_n8", data)


def test_listwise_deletion_reports_excluded_subject():
    data = load("synthetic_3x3_n8")
    data = data[~((data["subject"] == "S2") & (data["object"] == "box"))]
    table = run("synthetic_3x3_n8", data, missing="listwise")
    assert table.attrs["excluded_subjects"] == ["S2"]
    assert table.attrs["n_subjects"] == 7
    assert table.attrs["notes"] == ["Listwise deletion: excluded 1 of 8 subjects with missing cells (S2); "
                                    "7 remain."]
    pd.testing.assert_frame_equal(table, run("synthetic_3x3_n8", data[data["subject"] != "S2"]))


def test_single_level_factor():
    data = load("synthetic_3x3_n8")
    with pytest.raises(StatsError, match=r"within factor 'object' has only one level \('box'\)"):
        run("synthetic_3x3_n8", data[data["object"] == "box"])


def test_too_few_subjects():
    data = load("synthetic_3x3_n8")
    with pytest.raises(StatsError, match=r"need at least 2 subjects with complete data, got 1$"):
        run("synthetic_3x3_n8", data[data["subject"] == "S1"])
    partial = data[(data["subject"] == "S1") | ((data["subject"] == "S2") & (data["object"] == "box"))]
    with pytest.raises(StatsError, match=r"got 1 after excluding 1 incomplete"):
        run("synthetic_3x3_n8", partial, missing="listwise")


def test_other_input_errors():
    data = load("synthetic_3x3_n8")
    with pytest.raises(StatsError, match=r"column 'object' \(dv\) must be numeric, got dtype"):
        rm_anova(data, "object", "subject", "level_n")
    with pytest.raises(StatsError, match=r"missing='drop' is not valid; expected 'error' or 'listwise'"):
        run("synthetic_3x3_n8", missing="drop")
    with pytest.raises(StatsError, match=r"within must name one or two different factor columns"):
        rm_anova(data, "rmse", "subject", ["object", "level_n", "subject"])
    flat = data.assign(rmse=data["subject"].str[1:].astype(float) + data["object"].map(
        {"ball": 0.0, "box": 1.0, "cup": 2.0}))
    with pytest.raises(StatsError, match=r"effect 'object' has no error variance"):
        run("synthetic_3x3_n8", flat)


# --- paired tests ----------------------------------------------------------------------------

def test_paired_tests_values():
    x, y = [5.0, 6.0, 7.5, 8.0, 9.5], [4.0, 4.5, 5.0, 5.5, 6.0]
    res = paired_tests(x, y)
    assert res["n"] == 5 and res["df"] == 4
    assert res["mean_x"] == pytest.approx(7.2) and res["sd_y"] == pytest.approx(np.sqrt(0.625))
    # all five differences are positive: W = 0 and the exact two-sided p is 2 / 2**5
    assert res["w_stat"] == 0 and res["p_wilcoxon"] == pytest.approx(0.0625)
    # a paired t is the one-way repeated-measures ANOVA with two levels
    long = pd.DataFrame({"s": list(range(5)) * 2, "c": ["x"] * 5 + ["y"] * 5, "v": x + y})
    row = rm_anova(long, "v", "s", "c").iloc[0]
    assert res["t"] ** 2 == pytest.approx(row["F"], rel=1e-10)
    assert res["p_t"] == pytest.approx(row["p_unc"], rel=1e-10)


def test_paired_tests_errors():
    with pytest.raises(StatsError, match=r"same length\), got 3 and 2"):
        paired_tests([1, 2, 3], [1, 2])
    with pytest.raises(StatsError, match=r"need at least 2 pairs, got 1"):
        paired_tests([1.0], [2.0])
    with pytest.raises(StatsError, match=r"missing a value at positions \[1\]"):
        paired_tests([1.0, np.nan, 3.0], [1.0, 2.0, 2.0])


# --- APA formatting ----------------------------------------------------------------------------

def test_format_p_and_f():
    assert format_f(3.5526, 2, 6, 0.0961) == "F(2, 6) = 3.55, p = .096"
    assert format_f(140.2, 2.0, 14.0, 5e-10) == "F(2, 14) = 140.20, p < .001"
    assert format_f(0.1449, 1.5811, 2.3757, 0.8204) == "F(1.58, 2.38) = 0.14, p = .820"
    assert format_p(0.0004) == "< .001"
    assert format_p(0.001) == ".001"
    assert format_p(0.05) == ".050"
    with pytest.raises(StatsError, match=r"p must be a number between 0 and 1, got 1.5"):
        format_p(1.5)


def test_anova_sentences():
    s4 = anova_sentences(run("synthetic_3x3_n4"), "grip error")
    assert len(s4) == 3
    inter = s4[2]
    assert inter.startswith("Mauchly's test of sphericity could not be computed for the interaction "
                            "of object and level_n (4 df but only 4 subjects, needs at least 5), so "
                            "Greenhouse-Geisser-corrected values are given (epsilon = .52)")
    assert "F(2.10, 6.29) = 0.54, p = .614" in inter and "was not significant" in inter
    assert inter.count("p =") + inter.count("p <") == 1  # no Mauchly p for the undefined test
    s8 = anova_sentences(run("synthetic_3x3_n8"), "grip error")
    assert "sphericity was violated for the main effect of level_n, W = .09, p < .001" in s8[1]
    assert "F(1.05, 7.35) = 3.44, p = .103" in s8[1] and "was not significant" in s8[1]
    assert "did not indicate a violation" in s8[0] and "F(2, 14) = 140.20, p < .001" in s8[0]
    assert "main effect of object on grip error was significant" in s8[0]
    s2 = anova_sentences(run("twoway_rm_anova2"), "performance")
    assert s2[0].startswith("With 1 df, sphericity holds trivially for the main effect of Time")
    assert "F(1, 9) = 33.85, p < .001" in s2[0]
    # with a stricter alpha the same effect is no longer significant
    assert "was not significant" in anova_sentences(run("synthetic_3x3_n4"), "grip error", alpha=0.01)[1]
