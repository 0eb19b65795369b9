"""Repeated-measures ANOVA with sphericity diagnostics, and paired two-condition tests.

The ANOVA follows the multivariate formulation that R's ``car::Anova`` uses for its univariate
repeated-measures table: the per-subject cell means are projected on orthonormal contrasts of
each effect, and the F test, the Greenhouse-Geisser and Huynh-Feldt epsilons and Mauchly's test
are computed from the projected data. The results are checked against values that R's
``car::Anova`` produced on the same data.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Literal

import numpy as np
import pandas as pd
from scipy import stats

from handlab.analysis.errors import AnalysisError

__all__ = ["RM_ANOVA_COLUMNS", "DuplicateRowsError", "MissingCellsError", "StatsError",
           "paired_tests", "rm_anova"]

RM_ANOVA_COLUMNS: tuple[str, ...] = (
    "effect", "F", "df1", "df2", "p_unc", "eps_gg", "p_gg", "eps_hf", "p_hf",
    "mauchly_w", "mauchly_chi2", "mauchly_df", "mauchly_p", "sphericity_note",
    "ss_effect", "ss_error", "np2",
)
ONE_DF_NOTE = "1 df: sphericity holds trivially"


class StatsError(AnalysisError):
    """The input of a statistical function is unusable; the message says why.

    Raised by :func:`rm_anova` and :func:`paired_tests` for a table or arrays they cannot
    use (a column that is not there, missing values, unpaired values), a design with too few
    subjects, or an effect without error variance. An
    :class:`~handlab.analysis.errors.AnalysisError`, hence a :class:`ValueError`.
    """


class MissingCellsError(StatsError):
    """Some subjects lack a value in some cells of a repeated-measures design.

    Raised by :func:`rm_anova` with ``missing="error"``; the message names the subjects with
    missing cells and says how to go on (fill them in, or ``missing="listwise"``).
    """


class DuplicateRowsError(StatsError):
    """Several rows of a long table hold the same subject x cell.

    Raised by :func:`rm_anova` with ``aggregate="error"`` (the default): a duplicated row is
    almost always a data-entry or merge error. The message names the subject x cell
    combinations and their rows and says how to go on (remove them, or aggregate them with
    ``aggregate="mean"`` or ``"median"``).
    """


#: How several rows of one subject x cell may be combined (``aggregate``).
AGGREGATES = ("error", "mean", "median")


def _helmert(k: int) -> np.ndarray:
    """Orthonormal Helmert contrasts, shape (k, k - 1): column j compares level j with those before."""
    C = np.zeros((k, k - 1))
    for j in range(1, k):
        C[:j, j - 1] = 1.0
        C[j, j - 1] = -j
        C[:, j - 1] /= np.sqrt(j * (j + 1))
    return C


def _levels(col: pd.Series) -> list:
    """Levels in category order for categoricals, else sorted (or in order of appearance)."""
    if isinstance(col.dtype, pd.CategoricalDtype):
        present = set(col.unique())
        return [c for c in col.cat.categories if c in present]
    values = pd.unique(col).tolist()
    try:
        return sorted(values)
    except TypeError:
        return values


def _check_input(data: pd.DataFrame, dv: str, subject: str, within: list[str], missing: str) -> None:
    """Raise StatsError naming the parameter, the bad value and what was expected."""
    if not isinstance(data, pd.DataFrame):
        raise StatsError(f"data must be a pandas DataFrame in long format, got {type(data).__name__}")
    if missing not in ("error", "listwise"):
        raise StatsError(f"missing={missing!r} is not valid; expected 'error' or 'listwise'")
    if len(within) not in (1, 2) or len(set(within)) != len(within):
        raise StatsError(f"within must name one or two different factor columns, got {within!r}")
    roles = [(dv, "dv"), (subject, "subject")] + [(w, "within") for w in within]
    columns = ", ".join(map(str, data.columns))
    for name, role in roles:
        if name not in data.columns:
            raise StatsError(f"column {name!r} ({role}) not in the table; columns are: {columns}")
    names = [name for name, _ in roles]
    for name, role in roles:
        if names.count(name) > 1:
            raise StatsError(f"column {name!r} is given for more than one role ({role} and another)")
    col = data[dv]
    if not pd.api.types.is_numeric_dtype(col) or pd.api.types.is_bool_dtype(col):
        raise StatsError(f"column {dv!r} (dv) must be numeric, got dtype {col.dtype}")
    for name, role in roles[1:]:
        n_na = int(data[name].isna().sum())
        if n_na:
            raise StatsError(f"column {name!r} ({role}) has {n_na} missing value(s); every row needs one")
    for w in within:
        levels = _levels(data[w])
        if len(levels) < 2:
            raise StatsError(
                f"within factor {w!r} has only one level ({levels[0]!r}); "
                "a repeated-measures factor needs at least 2 levels"
            )


def _cell_means(
    data: pd.DataFrame, dv: str, subject: str, within: list[str], missing: str,
    aggregate: str = "error",
) -> tuple[np.ndarray, list, list[str]]:
    """Per-subject cell values (n_subjects, n_cells), first factor slowest; excluded ids; notes.

    One row per subject x cell gives its value; several rows are an error
    (``aggregate="error"``) or are combined by their mean or median (missing values ignored).
    """
    levels = [_levels(data[w]) for w in within]
    subjects = _levels(data[subject])
    notes: list[str] = []
    keys = [subject, *within]
    groups = data.groupby(keys, observed=True)[dv]
    sizes = groups.size()
    if (sizes > 1).any():
        n_dup = int((sizes > 1).sum())
        if aggregate == "error":
            raise DuplicateRowsError(_duplicates_message(data, keys, sizes))
        verb = "averaged" if aggregate == "mean" else "replaced by their median"
        notes.append(
            f"{n_dup} subject x cell combinations had several rows (up to "
            f"{int(sizes.max())}); their {dv!r} values were {verb} (aggregate={aggregate!r}; "
            "missing values ignored)."
        )
    means = groups.mean() if aggregate != "median" else groups.median()
    full = pd.MultiIndex.from_product([subjects, *levels], names=keys)
    cells = pd.MultiIndex.from_product(levels) if len(levels) > 1 else pd.Index(levels[0])
    wide = means.reindex(full).unstack(within).reindex(index=subjects, columns=cells)
    incomplete = wide.index[wide.isna().any(axis=1)].tolist()
    if incomplete and missing == "error":
        parts = []
        for s in incomplete[:10]:
            gaps = wide.columns[wide.loc[s].isna().to_numpy()]
            names = "; ".join(
                ", ".join(f"{w}={v}" for w, v in zip(within, c if isinstance(c, tuple) else (c,)))
                for c in gaps
            )
            parts.append(f"subject '{s}' has no value for {names}")
        more = f" (and {len(incomplete) - 10} more subjects)" if len(incomplete) > 10 else ""
        raise MissingCellsError(
            f"{len(incomplete)} of {len(subjects)} subjects have missing cells: "
            + " | ".join(parts) + more
            + ". Fill them in, or pass missing='listwise' to drop these subjects (listwise deletion)."
        )
    if incomplete:
        notes.append(
            f"Listwise deletion: excluded {len(incomplete)} of {len(subjects)} subjects with missing "
            f"cells ({', '.join(map(str, incomplete))}); {len(subjects) - len(incomplete)} remain."
        )
        wide = wide.drop(index=incomplete)
    if len(wide) < 2:
        why = f" after excluding {len(incomplete)} incomplete" if incomplete else ""
        raise StatsError(f"need at least 2 subjects with complete data, got {len(wide)}{why}")
    return wide.to_numpy(dtype=float), incomplete, notes


def _duplicates_message(data: pd.DataFrame, keys: list[str], sizes: pd.Series) -> str:
    """Name the duplicated subject x cell combinations (up to 10) and their rows' index labels."""
    dup = sizes[sizes > 1]
    rows = data.groupby(keys, observed=True).indices
    parts = []
    for key in dup.index[:10]:
        key = key if isinstance(key, tuple) else (key,)
        cell = ", ".join(f"{k}={v}" for k, v in zip(keys, key))
        labels = [data.index[i] for i in rows[key if len(key) > 1 else key[0]]]
        parts.append(f"{cell} (rows {', '.join(map(str, labels[:6]))}"
                     + (", ..." if len(labels) > 6 else "") + ")")
    more = f" and {len(dup) - 10} more" if len(dup) > 10 else ""
    return (f"{len(dup)} subject x cell combinations have several rows: " + "; ".join(parts)
            + more + ". A repeated-measures ANOVA takes one value per subject and cell: remove "
            "the duplicated rows, or pass aggregate='mean' or aggregate='median' to combine "
            "them.")


def _sphericity(sspe: np.ndarray, n: int, n_cells: int) -> dict:
    """Epsilons and Mauchly's test from the error SSP matrix of one effect's orthonormal contrasts.

    Follows ``car:::summary.Anova.mlm`` (car 3.1-1): GG from the eigenvalues; HF by the
    Lecoutre-corrected formula, reported unclipped; Mauchly's p-value with R's second-order
    term, which (as in ``stats::mauchly.test``) uses the number of cells ``n_cells`` where
    Anderson's formula has the effect df.
    """
    p, nu = sspe.shape[0], n - 1
    out = dict(eps_gg=1.0, eps_hf=1.0, mauchly_w=np.nan, mauchly_chi2=np.nan,
               mauchly_df=np.nan, mauchly_p=np.nan, sphericity_note=ONE_DF_NOTE)
    if p == 1:
        return out
    lam = np.clip(np.linalg.eigvalsh(sspe), 0.0, None)
    gg = lam.sum() ** 2 / (p * np.sum(lam**2))
    den = p * (nu - p * gg)
    out.update(eps_gg=gg, eps_hf=((nu + 1) * p * gg - 2) / den if den > 0 else np.inf)
    if nu < p:
        out["sphericity_note"] = (f"not computable: {p} df but only {n} subjects, "
                                  f"needs at least {p + 1}")
        return out
    if lam.min() <= 1e-12 * lam.max():
        out["sphericity_note"] = ("not computable: the covariance of the contrasts is singular "
                                  "(some differences between cells are constant across subjects)")
        return out
    log_w = np.sum(np.log(lam)) - p * np.log(lam.mean())
    rho = 1 - (2 * p**2 + p + 2) / (6 * p * nu)
    w2 = ((p + 2) * (p - 1) * (p - 2) * (2 * p**3 + 6 * p**2 + 3 * n_cells + 2)
          / (288 * (nu * p * rho) ** 2))
    chi2 = -nu * rho * log_w
    f = p * (p + 1) / 2 - 1
    p1, p2 = stats.chi2.sf(chi2, f), stats.chi2.sf(chi2, f + 4)
    out.update(mauchly_w=np.exp(log_w), mauchly_chi2=chi2, mauchly_df=f,
               mauchly_p=p1 + w2 * (p2 - p1), sphericity_note="")
    return out


def _effect(name: str, Y: np.ndarray, C: np.ndarray) -> dict:
    n, p = Y.shape[0], C.shape[1]
    Z = Y @ C
    dev = Z - Z.mean(axis=0)
    ss_eff = n * float(np.sum(Z.mean(axis=0) ** 2))
    ss_err = float(np.sum(dev**2))
    if ss_err <= 1e-12 * max(float(np.sum((Y - Y.mean()) ** 2)), 1e-300):
        raise StatsError(f"effect {name!r} has no error variance (every subject shows exactly "
                         "the same pattern), so its F ratio is undefined")
    df1, df2 = p, p * (n - 1)
    F = (ss_eff / df1) / (ss_err / df2)
    sph = _sphericity(dev.T @ dev, n, Y.shape[1])
    gg, hf = sph["eps_gg"], min(1.0, sph["eps_hf"])
    return dict(effect=name, F=F, df1=df1, df2=df2, p_unc=stats.f.sf(F, df1, df2),
                p_gg=stats.f.sf(F, gg * df1, gg * df2), p_hf=stats.f.sf(F, hf * df1, hf * df2),
                ss_effect=ss_eff, ss_error=ss_err, np2=ss_eff / (ss_eff + ss_err), **sph)


def rm_anova(
    data: pd.DataFrame,
    dv: str,
    subject: str,
    within: str | Sequence[str],
    *,
    missing: Literal["error", "listwise"] = "error",
    aggregate: Literal["error", "mean", "median"] = "error",
) -> pd.DataFrame:
    """One-way or two-way fully within-subject repeated-measures ANOVA with sphericity tests.

    Parameters
    ----------
    data : pandas.DataFrame
        Long format: one row per subject x cell (see ``aggregate`` for several).
    dv : str
        Numeric dependent-variable column.
    subject : str
        Subject identifier column.
    within : str or sequence of str
        One or two within-subject factor columns, each with at least 2 levels.
    missing : {"error", "listwise"}, default "error"
        What to do with subjects lacking a value in some cell (no row, or a NaN dv):
        raise :class:`MissingCellsError` naming them, or drop them (listwise deletion).
    aggregate : {"error", "mean", "median"}, default "error"
        What to do with several rows of the same subject x cell: raise
        :class:`DuplicateRowsError` naming them (a duplicated row is almost always a
        data-entry or merge error), or combine their values by the mean or the median
        (missing values ignored; stated in ``attrs["notes"]``).

    Returns
    -------
    pandas.DataFrame
        One row per effect (``A``; or ``A``, ``B``, ``"A * B"``) with the columns of
        :data:`RM_ANOVA_COLUMNS`. ``attrs`` holds ``n_subjects`` (used), ``excluded_subjects``
        (list of ids), ``notes`` (list of sentences), ``levels`` (factor -> levels) and
        ``aggregated`` (True when several rows of a subject x cell were combined).

    Raises
    ------
    StatsError
        Unknown columns, non-numeric dv, a factor with one level, fewer than 2 subjects, an
        effect without error variance.
    MissingCellsError
        Incomplete subjects with ``missing="error"``.
    DuplicateRowsError
        Several rows of one subject x cell with ``aggregate="error"``.

    Notes
    -----
    For each effect the cell means Y (subjects x cells) are projected on orthonormal contrasts
    C (Helmert for a main effect, averaged over the other factor; the Kronecker product of the
    two factors' contrasts for the interaction), Z = Y C, with p = df1 columns. With E the
    sums of squares and products of Z about its mean and n subjects: SS_effect = n |mean(Z)|^2,
    SS_error = tr E, F = (SS_effect / p) / (SS_error / (p (n - 1))), np2 = SS_effect /
    (SS_effect + SS_error).

    * Greenhouse-Geisser: eps_gg = (sum l)^2 / (p sum l^2) over the eigenvalues l of E.
    * Huynh-Feldt: the formula of ``car`` 3.1-1, which is Lecoutre's (1991) correction,
      eps_hf = ((df_e + 1) p eps_gg - 2) / (p (df_e - p eps_gg)) with df_e = n - 1; without
      between-subject groups this equals the original Huynh-Feldt (1976) estimate. As car
      prints it, eps_hf is not clipped (it can exceed 1), while p_hf uses min(1, eps_hf).
    * p_gg and p_hf are the F p-values with both df multiplied by the epsilon.
    * Mauchly: W = det(E) / (tr(E) / p)^p, chi2 = -(n - 1) rho log W with rho = 1 - (2p^2 +
      p + 2) / (6 p (n - 1)), df = p (p + 1) / 2 - 1, and R's p-value with the second-order
      term. With 1 df the epsilons are 1 and the Mauchly fields NaN; with fewer than p + 1
      subjects E is singular, Mauchly's test is undefined (NaN, reason in
      ``sphericity_note``) and R reports no epsilons, but eps_gg and eps_hf are still given here.
    """
    within = [within] if isinstance(within, str) else list(within)
    _check_input(data, dv, subject, within, missing)
    if aggregate not in AGGREGATES:
        raise StatsError(f"aggregate={aggregate!r} is not valid; expected 'error', 'mean' or "
                         "'median'")
    Y, excluded, notes = _cell_means(data, dv, subject, within, missing, aggregate)
    aggregated = bool((data.groupby([subject, *within], observed=True)[dv].size() > 1).any())
    ks = [len(_levels(data[w])) for w in within]
    if len(within) == 1:
        effects = [(within[0], _helmert(ks[0]))]
    else:
        (a, b), (ka, kb) = within, ks
        mean_a, mean_b = np.ones((ka, 1)) / np.sqrt(ka), np.ones((kb, 1)) / np.sqrt(kb)
        effects = [(a, np.kron(_helmert(ka), mean_b)), (b, np.kron(mean_a, _helmert(kb))),
                   (f"{a} * {b}", np.kron(_helmert(ka), _helmert(kb)))]
    table = pd.DataFrame([_effect(name, Y, C) for name, C in effects], columns=list(RM_ANOVA_COLUMNS))
    table.attrs.update(n_subjects=Y.shape[0], excluded_subjects=list(excluded), notes=notes,
                       aggregated=aggregated,
                       levels={w: _levels(data[w]) for w in within})
    return table


def paired_tests(x: Sequence[float] | np.ndarray, y: Sequence[float] | np.ndarray) -> dict:
    """Paired t-test and Wilcoxon signed-rank test for two conditions measured on the same subjects.

    Parameters
    ----------
    x, y : array_like of float
        One value per subject, in the same subject order; no missing values.

    Returns
    -------
    dict
        ``n, mean_x, sd_x, mean_y, sd_y`` (sample SD, ddof=1), ``t, df, p_t``
        (:func:`scipy.stats.ttest_rel`) and ``w_stat, p_wilcoxon``
        (:func:`scipy.stats.wilcoxon`, two-sided, scipy's default method). All two-sided.

    Raises
    ------
    StatsError
        Not 1-D, unequal lengths, missing values, or fewer than 2 pairs.
    """
    x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    if x.ndim != 1 or y.ndim != 1:
        raise StatsError(f"x and y must be 1-D, got shapes {x.shape} and {y.shape}")
    if len(x) != len(y):
        raise StatsError(f"x and y must be paired (same length), got {len(x)} and {len(y)} values")
    bad = np.flatnonzero(np.isnan(x) | np.isnan(y))
    if bad.size:
        raise StatsError(f"x or y is missing a value at positions {bad.tolist()}; drop those pairs first")
    if len(x) < 2:
        raise StatsError(f"need at least 2 pairs, got {len(x)}")
    t = stats.ttest_rel(x, y)
    w_stat, p_w = _wilcoxon(x, y)
    return dict(n=len(x), mean_x=float(x.mean()), sd_x=float(x.std(ddof=1)), mean_y=float(y.mean()),
                sd_y=float(y.std(ddof=1)), t=float(t.statistic), df=len(x) - 1, p_t=float(t.pvalue),
                w_stat=w_stat, p_wilcoxon=p_w)


#: Sign patterns of m differences (2**m x m, 1 = positive), by m: the exact null of the
#: signed-rank statistic with ties or zeros.
_SIGN_FLIPS: dict[int, np.ndarray] = {}


def _wilcoxon(x: np.ndarray, y: np.ndarray) -> tuple[float, float]:
    """``scipy.stats.wilcoxon(x, y)`` (two-sided, its default method): statistic and p.

    With ties or zero differences and at most 13 pairs, SciPy's default is the exact
    permutation test over every sign pattern of the differences (``PermutationMethod``),
    which it computes in about a second per call; a power sweep runs it thousands of times.
    Here that case enumerates the 2**m sign patterns of the m non-zero differences at once
    (zeros dropped, average ranks, SciPy's comparison tolerance of 100 eps): the same p,
    checked against SciPy in tests/analysis/test_stats_wilcoxon.py. Every other case is
    SciPy's own computation.
    """
    d = x - y
    nz = d[d != 0]
    m = len(nz)
    a = np.abs(nz)
    if len(d) > 13 or m == 0 or (m == len(d) and len(np.unique(a)) == m):
        w = stats.wilcoxon(x, y)
        return float(w.statistic), float(w.pvalue)
    r = stats.rankdata(a)
    r_plus, r_minus = float(r[nz > 0].sum()), float(r[nz < 0].sum())
    flips = _SIGN_FLIPS.get(m)
    if flips is None:
        flips = ((np.arange(2 ** m)[:, None] >> np.arange(m)) & 1).astype(float)
        _SIGN_FLIPS[m] = flips
    null = flips @ r
    gamma = abs(np.finfo(float).eps * 100 * r_plus)
    less = float(np.mean(null <= r_plus + gamma))
    greater = float(np.mean(null >= r_plus - gamma))
    return min(r_plus, r_minus), min(1.0, 2.0 * min(less, greater))
