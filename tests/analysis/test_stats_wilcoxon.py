"""The signed-rank test of paired_tests is SciPy's, also where SciPy's default is its slow
exact permutation test (ties or zero differences, at most 13 pairs)."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from scipy import stats

from handlab.analysis.stats import _wilcoxon, paired_tests


def _cases(seed: int, n_cases: int):
    rng = np.random.default_rng(seed)
    for i in range(n_cases):
        # up to 10 pairs (SciPy's permutation test takes up to a second at 13), and past 13
        n = int(rng.integers(14, 17)) if i % 10 == 9 else int(rng.integers(2, 11))
        kind = rng.integers(0, 4)
        if kind == 0:                       # continuous: no ties
            x, y = rng.normal(size=n), rng.normal(size=n)
        elif kind == 1:                     # rounded: ties among |d|
            x, y = np.round(rng.normal(size=(2, n)), 1)
        elif kind == 2:                     # some pairs equal: zero differences
            x, y = np.round(rng.normal(size=(2, n)), 1)
            y[: n // 2] = x[: n // 2]
        else:                               # success ratios of 3 trials: ties and zeros
            x, y = rng.integers(0, 4, size=(2, n)) / 3
        yield x.astype(float), y.astype(float)


@pytest.mark.parametrize("seed", [0])
def test_the_signed_rank_test_is_scipys(seed: int) -> None:
    compared = permuted = 0
    for x, y in _cases(seed, 120):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)   # all differences zero: NaN
            want = stats.wilcoxon(x, y)
            got = _wilcoxon(x, y)
        d = x - y
        if len(d) <= 13 and np.any(d != 0) and (np.any(d == 0) or
                                                len(np.unique(np.abs(d[d != 0])))
                                                < np.count_nonzero(d)):
            permuted += 1
        compared += 1
        np.testing.assert_allclose(got, (want.statistic, want.pvalue), rtol=0, atol=1e-12,
                                   equal_nan=True)
    assert compared == 120 and permuted > 40        # the permutation case was exercised


def test_paired_tests_reports_the_exact_permutation_p() -> None:
    x = np.array([1, 2 / 3, 1, 1 / 3, 2 / 3, 1, 1, 2 / 3])
    y = np.array([2 / 3, 2 / 3, 1 / 3, 1 / 3, 0, 2 / 3, 1 / 3, 1 / 3])
    r = paired_tests(x, y)
    # differences 1/3 x 3, 2/3 x 3 (zeros dropped): every sign pattern of 6 values, by hand
    d = np.array([1, 2, 1, 2, 1, 2]) / 3
    ranks = stats.rankdata(d)
    signs = ((np.arange(64)[:, None] >> np.arange(6)) & 1)
    null = signs @ ranks
    obs = ranks.sum()
    p = min(1.0, 2 * min(np.mean(null <= obs + 1e-9), np.mean(null >= obs - 1e-9)))
    assert r["p_wilcoxon"] == pytest.approx(p, abs=1e-12) == pytest.approx(2 / 64)
    assert r["w_stat"] == 0.0
