"""APA-style formatting of test results, and plain-language sentences for an rm_anova table."""

from __future__ import annotations

import math
import numbers

import pandas as pd

from handlab.analysis.stats import RM_ANOVA_COLUMNS, StatsError

__all__ = ["anova_sentences", "format_df", "format_f", "format_p", "p_clause"]


def format_p(p: float) -> str:
    """APA p-value without the "p": three decimals, no leading zero, "< .001" below .001.

    Parameters
    ----------
    p : float
        A p-value in [0, 1].

    Returns
    -------
    str
        E.g. ".096", ".820", "< .001", "1.000".
    """
    if not isinstance(p, numbers.Real) or math.isnan(p) or not 0 <= p <= 1:
        raise StatsError(f"p must be a number between 0 and 1, got {p!r}")
    if p < 0.001:
        return "< .001"
    return f"{p:.3f}".removeprefix("0")


def _p_clause(p: float) -> str:
    text = format_p(p)
    return f"p {text}" if text.startswith("<") else f"p = {text}"


def p_clause(p: float) -> str:
    """"p = .034" or "p < .001"; "undefined" for a NaN p (a test without variance)."""
    return "undefined" if p != p else _p_clause(p)


def _no_zero(x: float, digits: int = 2) -> str:
    """Statistics bounded by 1 (W, epsilon, eta squared) are written without a leading zero."""
    return f"{x:.{digits}f}".replace("0.", ".", 1) if abs(x) < 1 else f"{x:.{digits}f}"


def format_df(df: float) -> str:
    """Degrees of freedom: integers as such, corrected (non-integer) df with two decimals."""
    return str(round(df)) if abs(df - round(df)) < 1e-9 else f"{df:.2f}"


def format_f(F: float, df1: float, df2: float, p: float) -> str:
    """APA F test, e.g. "F(2, 6) = 3.55, p = .096" or "F(1.58, 2.38) = 0.14, p = .820".

    Parameters
    ----------
    F : float
        F ratio.
    df1, df2 : float
        Numerator and denominator df (two decimals when not whole, e.g. GG-corrected).
    p : float
        p-value of the test.

    Returns
    -------
    str
    """
    return f"F({format_df(df1)}, {format_df(df2)}) = {F:.2f}, {_p_clause(p)}"


def anova_sentences(table: pd.DataFrame, dv_label: str, alpha: float = 0.05) -> list[str]:
    """One plain sentence per effect of an :func:`handlab.analysis.stats.rm_anova` table.

    Each sentence says whether sphericity could be assumed and whether the effect is
    significant at ``alpha``. When Mauchly's p < alpha, or Mauchly's test is not computable,
    the Greenhouse-Geisser-corrected df and p are reported and the sentence says so; the
    p-value of a Mauchly test that is not computable is never printed.

    Parameters
    ----------
    table : pandas.DataFrame
        Output of :func:`handlab.analysis.stats.rm_anova`.
    dv_label : str
        How to name the dependent variable in the text, e.g. "grip error".
    alpha : float, default 0.05
        Significance level for Mauchly's test and for the effect.

    Returns
    -------
    list of str
    """
    missing_cols = [c for c in RM_ANOVA_COLUMNS if c not in table.columns]
    if missing_cols:
        raise StatsError(f"table lacks column(s) {missing_cols}; expected the output of rm_anova")
    if not 0 < alpha < 1:
        raise StatsError(f"alpha must be between 0 and 1, got {alpha!r}")
    sentences = []
    for row in table.itertuples(index=False):
        parts = str(row.effect).split(" * ")
        what = (f"the main effect of {parts[0]}" if len(parts) == 1
                else f"the interaction of {' and '.join(parts)}")
        if row.df1 == 1:
            sphericity, corrected = f"With 1 df, sphericity holds trivially for {what}", False
        elif math.isnan(row.mauchly_p):
            sphericity = (f"Mauchly's test of sphericity could not be computed for {what} "
                          f"({str(row.sphericity_note).removeprefix('not computable: ')}), "
                          f"so Greenhouse-Geisser-corrected values are "
                          f"given (epsilon = {_no_zero(row.eps_gg)})")
            corrected = True
        elif row.mauchly_p < alpha:
            sphericity = (f"Mauchly's test indicated that sphericity was violated for {what}, "
                          f"W = {_no_zero(row.mauchly_w)}, {_p_clause(row.mauchly_p)}, so "
                          f"Greenhouse-Geisser-corrected values are given "
                          f"(epsilon = {_no_zero(row.eps_gg)})")
            corrected = True
        else:
            sphericity = (f"Mauchly's test did not indicate a violation of sphericity for {what}, "
                          f"W = {_no_zero(row.mauchly_w)}, {_p_clause(row.mauchly_p)}")
            corrected = False
        eps = row.eps_gg if corrected else 1.0
        p = row.p_gg if corrected else row.p_unc
        verdict = "was significant" if p < alpha else "was not significant"
        sentences.append(
            f"{sphericity}; {what} on {dv_label} {verdict}, "
            f"{format_f(row.F, eps * row.df1, eps * row.df2, p)}, "
            f"partial eta squared = {_no_zero(row.np2)}."
        )
    return sentences
