"""The pattern SVM of paper 001: RBF kernel, one-vs-one, C and gamma from the paper's grid by
leave-one-group-out search; success ratios; the trial specs."""

from __future__ import annotations

import numpy as np
import pytest
from pydantic import ValidationError
from sklearn.model_selection import GridSearchCV, LeaveOneGroupOut

from handlab.models.patterns import (FIT_MAX_SAMPLES, SEARCH_MAX_SAMPLES, SVM_C_EXPONENTS,
                             SVM_GAMMA_EXPONENTS, PatternError, _cv_scores, _subsample,
                             fit_pattern_svm, make_svm, success_ratios)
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
    real_fit = type(make_svm()).fit

    def spy(self, Xf, yf, *a, **k):
        seen.append({tuple(r) for r in np.round(Xf, 12)})
        return real_fit(self, Xf, yf, *a, **k)

    monkeypatch.setattr(type(make_svm()), "fit", spy)
    sub = _subsample(y, g, 80)
    _cv_scores(X[sub], y[sub], g[sub], [4.0], [1.0])
    assert len(seen) == 4                       # one fit per left-out group
    for k, grp in enumerate(np.unique(g[sub])):
        held = {tuple(r) for r in np.round(X[sub][g[sub] == grp], 12)}
        assert not (held & seen[k])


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
    assert len(seen) == 4 + 1                   # four folds, then the chosen pair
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
