"""The pattern SVM of paper 001: RBF kernel, one-vs-one, C and gamma from the paper's grid by
leave-one-group-out search; success ratios; the trial specs."""

from __future__ import annotations

import numpy as np
import pytest
from pydantic import ValidationError
from sklearn.model_selection import GridSearchCV, LeaveOneGroupOut

from handlab.models.errors import ModelError
from handlab.models.patterns import (FIT_MAX_SAMPLES, SEARCH_MAX_SAMPLES, SVM_C_EXPONENTS,
                             SVM_GAMMA_EXPONENTS, PatternError, _cv_scores, _subsample,
                             fit_pattern_svm, make_svm, success_ratios)
from handlab.models.svm import FoldFits
from handlab.protocols.kinds.patterns import MotionPatternCalibrationTrial, MotionPatternSvmTrial


@pytest.fixture
def blobs():
    """Ten patterns as Gaussian clouds in six channels, four groups of 30 samples each."""
    rng = np.random.default_rng(3)
    centres = rng.uniform(0.2, 3.0, size=(10, 6))
    labels = np.array([1, 2, 7, 9, 10, 15, 19, 24, 26, 27])
    X, y, g = [], [], []
    for group in range(1, 5):
        for c, lab in zip(centres, labels):
            X.append(c + 0.15 * rng.standard_normal((30, 6)))
            y.append(np.full(30, lab))
            g.append(np.full(30, group))
    return np.concatenate(X), np.concatenate(y), np.concatenate(g)


def test_the_grid_is_the_papers():
    assert [2.0**e for e in SVM_C_EXPONENTS] == [4, 8, 16, 32, 64, 128, 256]
    assert [2.0**e for e in SVM_GAMMA_EXPONENTS] == [1 / 16, 1 / 8, 1 / 4, 1 / 2, 1, 2, 4]
    spec = MotionPatternSvmTrial(kind="motion-pattern-svm")
    assert spec.c_exponents == list(SVM_C_EXPONENTS)
    assert spec.gamma_exponents == list(SVM_GAMMA_EXPONENTS)
    assert (spec.threshold_v, spec.transient_samples) == (0.5, 25)
    assert (spec.train_groups, spec.proof_group) == ([1, 2, 3, 4], 5)


def test_default_svm_is_the_papers_choice_rbf_one_vs_one():
    svm = make_svm()
    assert (svm.kernel, svm.C, svm.gamma) == ("rbf", 2.0**6, 2.0**-3)
    assert svm.decision_function_shape == "ovo"


def test_ten_patterns_give_45_binary_classifiers(blobs):
    X, y, g = blobs
    svm, info, fitted = fit_pattern_svm(X, y, g, search_max_samples=200)
    assert info["n_classes"] == 10 and info["n_binary_classifiers"] == 45
    assert svm.decision_function(X[:3]).shape == (3, 45)
    assert svm.decision_function_shape == "ovo"
    assert 2 <= info["log2_C"] <= 8 and -4 <= info["log2_gamma"] <= 2
    assert info["C"] == 2.0 ** info["log2_C"] and info["gamma"] == 2.0 ** info["log2_gamma"]
    assert info["cv_accuracy"] > 0.95
    np.testing.assert_array_equal(fitted, np.arange(len(y)))   # 1200 samples < 4000: all
    assert info["n_fit"] == len(y) and info["n_search"] == 200
    rows = success_ratios(y, svm.predict(X))
    assert [r["pattern"] for r in rows] == [1, 2, 7, 9, 10, 15, 19, 24, 26, 27]
    assert all(r["success_ratio"] > 0.95 for r in rows)


def test_nine_patterns_give_36(blobs):
    X, y, g = blobs
    keep = y != 1
    svm, info, _ = fit_pattern_svm(X[keep], y[keep], g[keep], search_max_samples=150)
    assert info["n_binary_classifiers"] == 36
    assert svm.decision_function(X[:2]).shape == (2, 36)


def test_cv_scores_equal_grid_search_cv_leave_one_group_out(blobs):
    X, y, g = blobs
    sub = _subsample(y, g, 160)
    cs, gammas = [4.0, 64.0], [0.0625, 4.0]
    ours = _cv_scores(X[sub], y[sub], g[sub], cs, gammas)
    ref = GridSearchCV(make_svm(), {"C": cs, "gamma": gammas}, cv=LeaveOneGroupOut(),
                       refit=False).fit(X[sub], y[sub], groups=g[sub])
    # ParameterGrid orders the keys alphabetically: C outer, gamma inner
    np.testing.assert_allclose(ours.ravel(), ref.cv_results_["mean_test_score"])


def test_no_group_is_on_both_sides_of_a_fold(blobs, monkeypatch):
    X, y, g = blobs
    seen = []
    real_init = FoldFits.__init__

    def spy(self, X_train, y_train, X_test):
        seen.append(({tuple(r) for r in np.round(X_train, 12)},
                     {tuple(r) for r in np.round(X_test, 12)}))
        real_init(self, X_train, y_train, X_test)

    monkeypatch.setattr(FoldFits, "__init__", spy)
    sub = _subsample(y, g, 80)
    _cv_scores(X[sub], y[sub], g[sub], [4.0], [1.0])
    assert len(seen) == 4                       # one split per left-out group
    for k, grp in enumerate(np.unique(g[sub])):
        held = {tuple(r) for r in np.round(X[sub][g[sub] == grp], 12)}
        train, test = seen[k]
        assert test == held and not (held & train)


def test_subsample_spreads_over_pattern_and_group_cells(blobs):
    X, y, g = blobs
    sub = _subsample(y, g, 200)
    assert len(sub) == 200
    cells = {(a, b) for a, b in zip(y[sub], g[sub])}
    assert len(cells) == 40
    assert np.all(np.diff(sub) > 0)


def test_ties_go_to_the_smallest_c_and_gamma(blobs):
    X, y, g = blobs
    far = X.copy()
    for lab in np.unique(y):         # make every pair separate perfectly
        far[y == lab] += 50.0 * (lab % 7)
    _, info, _ = fit_pattern_svm(far, y, g, c_exponents=[5, 3], gamma_exponents=[1, -2],
                                 search_max_samples=120)
    assert info["cv_accuracy"] == 1.0
    assert (info["C"], info["gamma"]) == (2.0**3, 2.0**-2)   # whatever order the grid has


def test_the_fit_returns_the_indices_it_was_fitted_on(blobs, monkeypatch):
    X, y, g = blobs
    seen = []
    real_fit = type(make_svm()).fit

    def spy(self, Xf, yf, *a, **k):
        seen.append((np.array(Xf), np.array(yf)))
        return real_fit(self, Xf, yf, *a, **k)

    monkeypatch.setattr(type(make_svm()), "fit", spy)
    svm, info, fitted = fit_pattern_svm(X, y, g, c_exponents=[4], gamma_exponents=[0],
                                        search_max_samples=80, fit_max_samples=400)
    assert len(seen) == 1                       # the chosen pair (the folds fit in FoldFits)
    np.testing.assert_array_equal(seen[-1][0], X[fitted])
    np.testing.assert_array_equal(seen[-1][1], y[fitted])
    assert info["n_fit"] == len(fitted) == 400 and np.all(np.diff(fitted) > 0)
    # ten samples of each of the 40 (pattern, group) cells
    cells, counts = np.unique(np.stack([y[fitted], g[fitted]]), axis=1, return_counts=True)
    assert cells.shape[1] == 40 and set(counts) == {10}


def test_one_default_subsample_size_for_the_search_and_the_fit():
    import inspect

    spec = MotionPatternSvmTrial(kind="motion-pattern-svm")
    params = inspect.signature(fit_pattern_svm).parameters
    assert spec.search_max_samples == params["search_max_samples"].default == SEARCH_MAX_SAMPLES
    assert spec.fit_max_samples == params["fit_max_samples"].default == FIT_MAX_SAMPLES
    # at least 15 samples per (pattern, group) cell: 9 x 4 cells (I), 10 x 4 cells (II)
    y = np.repeat(np.arange(10), 4 * 300)
    g = np.tile(np.repeat(np.arange(1, 5), 300), 10)
    for keep in (y != 0, np.ones_like(y, dtype=bool)):
        sub = _subsample(y[keep], g[keep], SEARCH_MAX_SAMPLES)
        _, counts = np.unique(np.stack([y[keep][sub], g[keep][sub]]), axis=1,
                              return_counts=True)
        assert counts.min() >= 15 and len(sub) <= SEARCH_MAX_SAMPLES


@pytest.mark.parametrize("groups, match", [
    (lambda g: np.ones_like(g), r"'groups' parameter: the grid search needs at least two "
                                r"groups"),
    (lambda g: g[:-1], r"same non-zero length"),
])
def test_bad_groups(blobs, groups, match):
    X, y, g = blobs
    with pytest.raises(PatternError, match=match):
        fit_pattern_svm(X, y, groups(g))


def test_one_pattern_is_refused(blobs):
    X, y, g = blobs
    with pytest.raises(PatternError, match=r"'y' parameter: expected at least two patterns"):
        fit_pattern_svm(X, np.full_like(y, 7), g)


def test_success_ratios_count_per_pattern():
    rows = success_ratios([2, 2, 2, 2, 10, 10], [2, 2, 10, 2, 10, 2], patterns=[2, 10, 27])
    assert rows[0] == {"pattern": 2, "n_samples": 4, "n_correct": 3, "success_ratio": 0.75}
    assert rows[1]["success_ratio"] == 0.5
    assert rows[2]["n_samples"] == 0 and np.isnan(rows[2]["success_ratio"])


def test_specs_refuse_training_on_the_proof_group_and_repeated_patterns():
    with pytest.raises(ValidationError, match=r"proof_group 4 is also a training group"):
        MotionPatternSvmTrial(kind="motion-pattern-svm", train_groups=[1, 2, 3, 4],
                              proof_group=4)
    with pytest.raises(ValidationError, match=r"repeats a group"):
        MotionPatternSvmTrial(kind="motion-pattern-svm", train_groups=[1, 1])
    with pytest.raises(ValidationError, match=r"repeats a pattern"):
        MotionPatternCalibrationTrial(kind="motion-pattern-calibration", patterns=[2, 2])
    with pytest.raises(ValidationError, match=r"less than or equal to 27"):
        MotionPatternCalibrationTrial(kind="motion-pattern-calibration", patterns=[28])
    spec = MotionPatternCalibrationTrial(kind="motion-pattern-calibration")
    assert spec.patterns == [1, 2, 7, 9, 10, 15, 19, 24, 26, 27] and spec.record_s == 5.0


def _protocol_with(library_dir, trials: str) -> str:
    text = (library_dir / "motion-patterns-svm.toml").read_text()
    head = text[:text.index("[[blocks]]")]
    return head + f'[[blocks]]\nid = "one"\ntrials = [\n{trials}\n]\n'


@pytest.mark.parametrize("trials, match", [
    ('{ kind = "motion-pattern-calibration" }',
     r"blocks\[0\]\.trials\[0\]\.group: a motion-pattern-calibration trial needs a group, "
     r"either as its 'group' key or as a block factor 'group'"),
    ('{ kind = "motion-pattern-calibration", group = 1 },\n'
     '{ kind = "motion-pattern-calibration", group = 2 },\n'
     '{ kind = "motion-pattern-svm", train_groups = [1, 2], proof_group = 3 }',
     r"blocks\[0\]\.trials\[2\]: group\(s\) \[3\] of train_groups \[1, 2\] / proof_group 3 are "
     r"not recorded by a motion-pattern-calibration trial of block 'one' \(it records \[1, 2\]\)"),
    ('{ kind = "motion-pattern-svm", train_groups = [1, 2], proof_group = 2 }',
     r"proof_group 2 is also a training group \[1, 2\]"),
])
def test_protocol_errors_name_the_key(tmp_path, library_dir, trials, match):
    from handlab.protocols.errors import ProtocolError
    from handlab.protocols.loader import load_protocol

    path = tmp_path / "p.toml"
    path.write_text(_protocol_with(library_dir, trials))
    with pytest.raises(ProtocolError, match=match):
        load_protocol(path)


def test_protocol_needs_a_display(tmp_path, library_dir):
    from handlab.protocols.errors import ProtocolError
    from handlab.protocols.loader import load_protocol

    text = _protocol_with(library_dir, '{ kind = "motion-pattern-calibration", group = 1 }')
    text = text.replace('[roles.screen]                 # shows the pattern to perform and the '
                        'go cue\nkind = "display"\nshows = ["pattern", "instruction"]\n', "")
    path = tmp_path / "p.toml"
    path.write_text(text)
    with pytest.raises(ProtocolError, match=r"trials\[0\]: a motion-pattern-calibration trial "
                                            r"needs a 'display' role under \[roles\]"):
        load_protocol(path)


def _overlapping(seed, n_classes, n_per=25, labels=None):
    """Classes whose clouds overlap, so that C and gamma change the machine and the errors."""
    rng = np.random.default_rng(seed)
    labels = labels if labels is not None else rng.choice(40, n_classes, replace=False) - 10
    centres = rng.uniform(0.0, 2.0, size=(n_classes, 6))
    X = np.concatenate([c + 0.6 * rng.standard_normal((n_per, 6)) for c in centres])
    y = np.repeat(labels, n_per)
    order = rng.permutation(len(y))                 # classes interleaved, not sorted
    return X[order], y[order]


@pytest.mark.parametrize("n_classes", [2, 3, 9])
@pytest.mark.parametrize("seed", [0, 1])
def test_fold_fits_predict_bit_for_bit_as_the_pattern_svc(n_classes, seed):
    X, y = _overlapping(seed, n_classes)
    X_test, y_test = _overlapping(seed + 100, n_classes, n_per=8,
                                  labels=np.unique(y)[::-1])       # other samples, same labels
    X_test = np.concatenate([X_test, X[:5], X[:1] + 1e-12])        # and training samples
    fold = FoldFits(X, y, X_test)
    assert fold._direct, ("this scikit-learn's libsvm wrapper is not called directly "
                          "(handlab.models.svm): the grid searches are slower")
    for C in (4.0, 256.0):
        for gamma in (2.0**-4, 1.0, 4.0):
            ref = make_svm(C, gamma).fit(X, y)
            np.testing.assert_array_equal(fold.predict(C, gamma), ref.predict(X_test))
            model = fold._fit(ref)
            np.testing.assert_array_equal(model[0], ref.support_)
            np.testing.assert_array_equal(model[1], ref.support_vectors_)
            np.testing.assert_array_equal(model[2], ref.n_support_)
            np.testing.assert_array_equal(model[3], ref._dual_coef_)       # as libsvm gave it
            np.testing.assert_array_equal(model[4], ref._intercept_)


def test_fold_fits_labels_absent_from_training_and_one_test_sample():
    X, y = _overlapping(4, 3, labels=np.array([27, 2, 9]))
    fold = FoldFits(X[y != 9], y[y != 9], X[y == 9][:1])
    got = fold.predict(16.0, 0.5)
    assert got.shape == (1,) and got.dtype == y.dtype and got[0] in (2, 27)
    np.testing.assert_array_equal(got, make_svm(16.0, 0.5).fit(X[y != 9], y[y != 9])
                                  .predict(X[y == 9][:1]))


def test_fold_fits_bad_input():
    X, y = _overlapping(0, 3)
    with pytest.raises(ModelError, match=r"expected X_train \(n, k\), y_train \(n,\) and X_test "
                                         r"\(m, k\), but got shapes \(75, 6\), \(74,\) and "
                                         r"\(3, 6\)"):
        FoldFits(X, y[1:], X[:3])
    with pytest.raises(ModelError, match=r"shapes \(75, 6\), \(75,\) and \(3, 5\)"):
        FoldFits(X, y, X[:3, :5])
    with pytest.raises(ModelError, match=r"at least two classes, but got \[4\]"):
        FoldFits(X, np.full(len(y), 4), X[:3])


def test_fold_fits_through_the_svc_when_the_direct_call_disagrees(monkeypatch, caplog):
    import handlab.models.svm as svm_mod

    X, y = _overlapping(2, 4)
    want = make_svm(8.0, 0.25).fit(X[:60], y[:60]).predict(X[60:])
    monkeypatch.setattr(svm_mod, "_DIRECT_OK", None)
    monkeypatch.setattr(svm_mod, "_direct_predict", lambda svc, model, Xt: np.zeros(len(Xt)))
    with caplog.at_level("WARNING", logger="handlab.models.svm"):
        fold = FoldFits(X[:60], y[:60], X[60:])
    assert not fold._direct and svm_mod._DIRECT_OK is False
    assert "grid searches fit through SVC instead" in caplog.text
    np.testing.assert_array_equal(fold.predict(8.0, 0.25), want)


def test_fold_fits_through_the_svc_when_libsvm_takes_other_arguments(monkeypatch, caplog):
    import sklearn.svm._libsvm as libsvm

    import handlab.models.svm as svm_mod

    def other_fit(*a, **k):
        raise TypeError("fit() got an unexpected keyword argument 'random_seed'")

    monkeypatch.setattr(svm_mod, "_DIRECT_OK", None)
    monkeypatch.setattr(libsvm, "fit", other_fit)
    with caplog.at_level("WARNING", logger="handlab.models.svm"):
        assert svm_mod._direct_libsvm_agrees() is False
    assert "cannot be called as SVC calls it (TypeError: fit() got an unexpected" in caplog.text
    assert "grid searches fit through SVC instead" in caplog.text


def _cv_scores_reference(X, y, groups, cs, gammas):
    """The grid search as one SVC fit and prediction per (fold, C, gamma)."""
    out = np.zeros((len(cs), len(gammas)))
    folds = [(groups != g, groups == g) for g in np.unique(groups)]
    for train, test in folds:
        for i, c in enumerate(cs):
            for j, g in enumerate(gammas):
                pred = make_svm(c, g).fit(X[train], y[train]).predict(X[test])
                out[i, j] += float(np.mean(pred == y[test]))
    return out / len(folds)


@pytest.mark.parametrize("seed", [0, 1])
def test_cv_scores_bit_for_bit_as_one_svc_per_fold_and_pair(seed):
    X, y = _overlapping(seed, 5, n_per=40)
    groups = np.random.default_rng(seed).integers(1, 5, size=len(y))
    cs = [2.0**e for e in SVM_C_EXPONENTS]
    gammas = [2.0**e for e in SVM_GAMMA_EXPONENTS]
    ours = _cv_scores(X, y, groups, cs, gammas)
    ref = _cv_scores_reference(X, y, groups, cs, gammas)
    np.testing.assert_array_equal(ours, ref)
    assert len(np.unique(ours)) > 5                 # the grid changes the accuracy


def test_fit_refuses_non_finite_amplitudes(blobs):
    X, y, g = blobs
    X = X.copy()
    X[17, 4] = np.nan
    with pytest.raises(PatternError, match=r"Invalid value for the 'X' parameter: expected finite "
                                           r"amplitudes, but got nan at sample 17, channel 4 "
                                           r"instead\."):
        fit_pattern_svm(X, y, g, search_max_samples=80)


def _subsample_reference(y, groups, max_samples):
    """The even subsample cell by cell: every (class, group) pair in sorted order, its indices
    found by comparison."""
    cells = sorted({(a, b) for a, b in zip(y.tolist(), groups.tolist())})
    per = max(1, max_samples // max(1, len(cells)))
    out = []
    for c, g in cells:
        idx = np.flatnonzero((y == c) & (groups == g))
        out.append(idx if per >= len(idx)
                   else idx[np.linspace(0, len(idx) - 1, per).round().astype(int)])
    return np.sort(np.concatenate(out))


@pytest.mark.parametrize("seed", range(6))
def test_subsample_is_the_cell_by_cell_reference(seed):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(1, 3000))
    labels = np.array([1, 2, 7, 9, 10, 15, 19, 24, 26, 27])[:int(rng.integers(1, 11))]
    y = rng.choice(labels, n)
    groups = rng.choice(np.array([5, 1, 3, 2])[:int(rng.integers(1, 5))], n)
    if seed % 2:
        order = np.argsort(groups, kind="stable")   # recordings stacked group by group
        y, groups = y[order], groups[order]
    for max_samples in (1, 7, 36, 600, 4000, 10**6):
        got = _subsample(y, groups, max_samples)
        want = _subsample_reference(y, groups, max_samples)
        np.testing.assert_array_equal(got, want)
        assert got.dtype == want.dtype
