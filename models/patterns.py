"""Hand motion patterns of the HIT/DLR Prosthetic Hand II study (paper 001) and their SVM
recognition: the 27-pattern space, the data sets cut from a recording, the RBF SVM with its
grid search, and per-pattern success ratios.

The pattern space
-----------------
Three degrees of freedom, in this order: the thumb, the index finger and the other three
fingers; each is relaxed (0), extended (-1) or flexed/bent (1) (paper section 3.1: "its
relaxation, extension, and flexion are denoted as the states of 0, -1, and 1"). Table 2 of the
paper prints the opposite sign for the single-finger movements ("Thumb extension (1, 0, 0)");
handlab follows section 3.1 throughout.

The numbering 1..27 is that of the paper's Fig. 3, whose picture is not in the text. The
numbers of the ten patterns the paper uses are fixed here from every clue the text gives:

* pattern 1 is relaxation (0, 0, 0): Table 6 has no Threshold-data value for pattern 1, and
  section 4.1 says there is no Threshold Data "at the relaxation state (pattern (0, 0, 0))";
* the seven basic patterns are 1, 2, 7, 10, 15, 26, 27 and the extended ones 9, 19, 24
  (section 3.1): the basic ones move one degree of freedom or all three the same way, the
  extended ones combine two degrees of freedom;
* pattern 2 involves thumb bending and pattern 10 index extension (section 4.4: "much
  crossing information in thumb bending and index finger extension"): 2 = (1, 0, 0),
  10 = (0, -1, 0);
* patterns 7, 15, 19, 24 show "extension of the thumb, and bending and extension of the other
  three fingers": 7 = (-1, 0, 0) thumb extension, 15 = (0, 0, 1) the other three bending,
  19 = (-1, 0, 1) thumb extension with the other three bending, 24 = (-1, 0, -1) thumb
  extension with the other three extending;
* pattern 9 is like pattern 26 because "all the fingers except the thumb were bending in this
  pattern": 9 = (0, 1, 1);
* 26 and 27 are "all bending-extension": 26 = (1, 1, 1) all bending, 27 = (-1, -1, -1) all
  extending.

The other 17 numbers (3-6, 8, 11-14, 16-18, 20-23, 25) are not recoverable from the text;
they go, in increasing order, to the remaining states sorted by the number of moving degrees
of freedom and then in the order of ``itertools.product((0, 1, -1), repeat=3)``.

Data sets of a recording (section 4.1, Fig. 5)
----------------------------------------------
A recording is ``(n_samples, n_channels)`` electrode amplitudes (V). Reading of the text:

* **Threshold data**: "If the data of all the channels is less than 0.5 V" the sample is a
  relaxed one and is left out; the Threshold data is the span from the first sample in which
  any channel reaches the threshold (the onset) to the last such sample (the offset),
  inclusive. A relaxation recording normally has none.
* **Transient data**: "truncated at length L before and after the Threshold Data" and "the
  process from the muscle start up movement until the movement becomes stable. The length is
  25 transient points": the first ``L`` and the last ``L`` samples of the Threshold data.
* **Steady data**: the Threshold data without its Transient data, i.e. samples
  ``onset + L .. offset - L``.
* For the relaxation pattern, which has no Threshold data, the Steady-data clustering (II)
  uses the Raw data of the relaxation recordings ("Taking the place of the relaxation state
  with the first four groups of Raw Data").

What the SVM sees
-----------------
One example per sample: the six electrode amplitudes (V) at that sample, as they come from the
electrodes, which rectify and smooth the EMG themselves (section 3: the signals are "amplified,
filtered, voltage separated, and finally transformed into multi-channelled, averaged sampling
points which are as efficient as training characters"). No further scaling, so gamma is in
V^-2 and the paper's grid (C in 2^2..2^8, gamma in 2^-4..2^2) applies to the amplitudes
directly.

Groups and clusterings
----------------------
"In each session, 500 series of data (each series includes 10 samples) are obtained as Raw
Data": read as one group = one 5-s recording (500 samples at 100 Hz) of each of the ten
patterns, recorded five times per session; "the first four groups" train and "the fifth
group" proves. Clustering I = Threshold data of groups 1-4 (nine patterns, "since at the
relaxation state ... there is no Threshold Data"), II = Steady data of groups 1-4 plus the
relaxation Raw data (ten patterns), III = the Threshold data of group 5 ("All inspiring states
are in series"; Table 6 has no (I,III) or (II,III) value for pattern 1 either), IV = the
Transient data of group 5 (Fig. 6b). Each sample is classified on its own, so the order in
which the proof samples are put "in series" does not change a ratio.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from .errors import ModelError

if TYPE_CHECKING:                      # scikit-learn is imported by the functions that fit
    from .svm import PatternSVC

__all__ = [
    "DOFS",
    "PATTERNS",
    "PATTERN_NUMBERS",
    "USED_PATTERNS",
    "BASIC_PATTERNS",
    "EXTENDED_PATTERNS",
    "RELAXATION",
    "SVM_C_EXPONENTS",
    "SVM_GAMMA_EXPONENTS",
    "SEARCH_MAX_SAMPLES",
    "FIT_MAX_SAMPLES",
    "PatternError",
    "pattern_state",
    "pattern_number",
    "DataSets",
    "split_recording",
    "make_svm",
    "fit_pattern_svm",
    "success_ratios",
]

#: The degrees of freedom, in the order of a pattern's state tuple.
DOFS: tuple[str, str, str] = ("thumb", "index", "others")
#: Relaxation, the pattern without Threshold data.
RELAXATION = 1
#: The seven basic patterns (paper section 3.1).
BASIC_PATTERNS: tuple[int, ...] = (1, 2, 7, 10, 15, 26, 27)
#: The three extended patterns (paper section 3.1).
EXTENDED_PATTERNS: tuple[int, ...] = (9, 19, 24)
#: The ten patterns of the experiments, in the paper's order (Table 6).
USED_PATTERNS: tuple[int, ...] = (1, 2, 7, 9, 10, 15, 19, 24, 26, 27)
#: log2 of the C grid, 2^2 .. 2^8 (paper section 4.1).
SVM_C_EXPONENTS: tuple[int, ...] = tuple(range(2, 9))
#: log2 of the gamma grid, 2^-4 .. 2^2, gamma in V^-2 (paper section 4.1).
SVM_GAMMA_EXPONENTS: tuple[int, ...] = tuple(range(-4, 3))
#: Default size of the grid search's even subsample of the training samples: 600 gives
#: 600 // 36 = 16 samples to each (pattern, group) cell of clustering I (nine patterns x four
#: groups) and 600 // 40 = 15 to each cell of clustering II (ten patterns x four groups), i.e.
#: 45 to 48 training samples per pattern in each leave-one-group-out fold. The search is most
#: of a session's computing time (49 pairs x 4 folds x 2 clusterings); 600 keeps a simulated
#: session above 100 x real time. ``handlab.protocols.kinds.patterns.MotionPatternSvmTrial`` takes its
#: default from here.
SEARCH_MAX_SAMPLES = 600
#: Default number of training samples the chosen SVM is fitted on, spread evenly over the
#: (pattern, group) cells (about a third of a session's four training groups).
FIT_MAX_SAMPLES = 4000

_FIXED: dict[int, tuple[int, int, int]] = {
    1: (0, 0, 0), 2: (1, 0, 0), 7: (-1, 0, 0), 9: (0, 1, 1), 10: (0, -1, 0), 15: (0, 0, 1),
    19: (-1, 0, 1), 24: (-1, 0, -1), 26: (1, 1, 1), 27: (-1, -1, -1),
}


def _numbering() -> dict[int, tuple[int, int, int]]:
    used = set(_FIXED.values())
    rest = sorted((s for s in itertools.product((0, 1, -1), repeat=3) if s not in used),
                  key=lambda s: sum(v != 0 for v in s))          # stable: product order kept
    free = [n for n in range(1, 28) if n not in _FIXED]
    out = dict(_FIXED)
    out.update(zip(free, rest))
    return dict(sorted(out.items()))


#: Pattern number (1..27) -> state (thumb, index, others), each 0 relaxed, -1 extended,
#: 1 flexed. Written out so that the table can be read and cited; :func:`_numbering` rebuilds
#: it from the rule in the module notes and the tests check that both agree.
PATTERNS: dict[int, tuple[int, int, int]] = {
    1: (0, 0, 0), 2: (1, 0, 0), 3: (0, 0, -1), 4: (0, 1, 0), 5: (0, 1, -1), 6: (0, -1, 1),
    7: (-1, 0, 0), 8: (0, -1, -1), 9: (0, 1, 1), 10: (0, -1, 0), 11: (1, 0, 1),
    12: (1, 0, -1), 13: (1, 1, 0), 14: (1, -1, 0), 15: (0, 0, 1), 16: (-1, 1, 0),
    17: (-1, -1, 0), 18: (1, 1, -1), 19: (-1, 0, 1), 20: (1, -1, 1), 21: (1, -1, -1),
    22: (-1, 1, 1), 23: (-1, 1, -1), 24: (-1, 0, -1), 25: (-1, -1, 1), 26: (1, 1, 1),
    27: (-1, -1, -1),
}
#: Every pattern number, 1..27.
PATTERN_NUMBERS: tuple[int, ...] = tuple(PATTERNS)
_BY_STATE = {s: n for n, s in PATTERNS.items()}


class PatternError(ModelError):
    """Bad input to the motion-pattern functions.

    Raised by :func:`pattern_state`, :func:`pattern_number`, :func:`split_recording`,
    :func:`fit_pattern_svm` and :func:`success_ratios` when a pattern number, a recording, a
    threshold or a label array is not what they expect; the message names the parameter and
    the bad value. A :class:`~handlab.models.errors.ModelError`, hence a :class:`ValueError`.
    """


def pattern_state(number: int) -> tuple[int, int, int]:
    """The state (thumb, index, others) of pattern ``number`` (1..27)."""
    try:
        return PATTERNS[int(number)]
    except (KeyError, TypeError, ValueError):
        raise PatternError(f"Invalid value for the 'pattern' parameter: expected a pattern "
                           f"number 1..27, but got {number!r} instead.") from None


def pattern_number(state: Sequence[int]) -> int:
    """The number of the pattern with state (thumb, index, others)."""
    key = tuple(int(v) for v in state)
    if key not in _BY_STATE:
        raise PatternError(f"Invalid value for the 'state' parameter: expected three values "
                           f"in (-1, 0, 1) for (thumb, index, others), but got {tuple(state)!r}"
                           " instead.")
    return _BY_STATE[key]


# -- data sets ----------------------------------------------------------------------------------


@dataclass(frozen=True)
class DataSets:
    """Sample indices of one recording's data sets (see the module notes).

    ``onset`` and ``offset`` are the first and last sample with a channel at or above the
    threshold (None when there is none); ``threshold``, ``transient`` and ``steady`` are
    increasing index arrays into the recording.
    """

    n_samples: int
    onset: int | None
    offset: int | None
    threshold: np.ndarray
    transient: np.ndarray
    steady: np.ndarray


def split_recording(x: Any, threshold_v: float = 0.5, transient_samples: int = 25) -> DataSets:
    """Threshold, Transient and Steady data of one recording.

    Parameters
    ----------
    x : array of shape (n_samples, n_channels)
        Electrode amplitudes (V).
    threshold_v : float, default 0.5
        Activity threshold (the paper's 0.5 V).
    transient_samples : int, default 25
        ``L``, the length of each transient (the paper's 25 points).

    Returns
    -------
    DataSets
        When the Threshold data is shorter than ``2 L`` every sample of it is transient and
        the Steady data is empty.
    """
    a = np.asarray(x, dtype=float)
    if a.ndim != 2 or a.shape[0] == 0:
        raise PatternError(f"Invalid value for the 'x' parameter: expected a non-empty array of "
                           f"shape (n_samples, n_channels), but got shape {a.shape} instead.")
    if not np.isfinite(threshold_v) or threshold_v <= 0:
        raise PatternError(f"Invalid value for the 'threshold_v' parameter: expected a positive "
                           f"voltage, but got {threshold_v!r} instead.")
    if isinstance(transient_samples, bool) or int(transient_samples) != transient_samples \
            or transient_samples < 0:
        raise PatternError(f"Invalid value for the 'transient_samples' parameter: expected an "
                           f"integer >= 0, but got {transient_samples!r} instead.")
    L = int(transient_samples)
    active = np.flatnonzero((a >= threshold_v).any(axis=1))
    empty = np.empty(0, dtype=np.intp)
    if active.size == 0:
        return DataSets(len(a), None, None, empty, empty, empty)
    on, off = int(active[0]), int(active[-1])
    thr = np.arange(on, off + 1)
    if len(thr) <= 2 * L:
        return DataSets(len(a), on, off, thr, thr.copy(), empty)
    trans = np.concatenate([thr[:L], thr[len(thr) - L:]]) if L else empty
    steady = thr[L:len(thr) - L]
    return DataSets(len(a), on, off, thr, trans, steady)


# -- the SVM ------------------------------------------------------------------------------------


def make_svm(C: float = 2.0**6, gamma: float = 2.0**-3) -> PatternSVC:
    """The paper's classifier: RBF-kernel SVC, one-vs-one (n (n - 1) / 2 binary machines).

    A :class:`~handlab.models.svm.PatternSVC`: an SVC that keeps its training samples, so that
    a session can store it as data and load it again.
    """
    from .svm import PatternSVC

    return PatternSVC(kernel="rbf", C=C, gamma=gamma, decision_function_shape="ovo")


def _spread(idx: np.ndarray, k: int) -> np.ndarray:
    """``k`` indices spread evenly over ``idx`` (all of them when ``k >= len(idx)``)."""
    if k >= len(idx):
        return idx
    return idx[np.linspace(0, len(idx) - 1, k).round().astype(int)]


def _subsample(y: np.ndarray, groups: np.ndarray, max_samples: int) -> np.ndarray:
    """Indices of an even subsample with about the same count per (class, group) cell."""
    _, yi = np.unique(y, return_inverse=True)
    g_values, gi = np.unique(groups, return_inverse=True)
    cell = yi.ravel() * len(g_values) + gi.ravel()      # cells in (class, group) order
    order = np.argsort(cell, kind="stable")             # each cell's indices, increasing
    bounds = np.flatnonzero(np.diff(cell[order])) + 1
    members = np.split(order, bounds) if len(order) else []
    per = max(1, max_samples // max(1, len(members)))
    return np.sort(np.concatenate([_spread(idx, per) for idx in members]))


def _cv_scores(X: np.ndarray, y: np.ndarray, groups: np.ndarray, cs: Sequence[float],
               gammas: Sequence[float]) -> np.ndarray:
    """Leave-one-group-out accuracy (mean over folds) of every (C, gamma) pair.

    The same numbers as ``GridSearchCV(make_svm(), {"C": cs, "gamma": gammas},
    cv=LeaveOneGroupOut())``'s ``mean_test_score``, without its per-fit scoring and input
    validation: each fold's samples are cut and converted once
    (:class:`~handlab.models.svm.FoldFits`) and fitted for every pair.
    """
    from .svm import FoldFits

    out = np.zeros((len(cs), len(gammas)))
    folds = np.unique(groups)
    for g in folds:
        train, test = groups != g, groups == g
        if len(np.unique(y[train])) < 2:
            raise PatternError(f"a cross-validation fold trains on one pattern only "
                               f"({np.unique(y[train]).tolist()}); give every group data "
                               "of at least two patterns")
        fold, y_test = FoldFits(X[train], y[train], X[test]), y[test]
        for i, c in enumerate(cs):
            for j, gamma in enumerate(gammas):
                out[i, j] += float(np.mean(fold.predict(c, gamma) == y_test))
    return out / len(folds)


def fit_pattern_svm(X: Any, y: Any, groups: Any, *,
                    c_exponents: Sequence[int] = SVM_C_EXPONENTS,
                    gamma_exponents: Sequence[int] = SVM_GAMMA_EXPONENTS,
                    search_max_samples: int = SEARCH_MAX_SAMPLES,
                    fit_max_samples: int | None = FIT_MAX_SAMPLES,
                    ) -> tuple[PatternSVC, dict[str, Any], np.ndarray]:
    """Choose C and gamma by grid search, then fit the SVM.

    The search is a leave-one-group-out cross-validation (one group = one repetition of every
    pattern, so samples of one recording never sit on both sides) over every pair
    ``(2^c, 2^g)``, on an even subsample of at most ``search_max_samples`` samples spread
    over the (class, group) cells. Ties go to the smaller C, then the smaller gamma. The chosen
    pair is fitted on at most ``fit_max_samples`` samples spread the same way (every sample
    when None); their indices are returned, so that a training success ratio can be measured
    on exactly the samples the SVM was fitted on.

    Parameters
    ----------
    X : array (n_samples, n_channels)
        Electrode amplitudes (V), finite.
    y : array (n_samples,)
        Pattern numbers.
    groups : array (n_samples,)
        Repetition (group) of each sample; at least two distinct values.
    c_exponents, gamma_exponents : sequence of int
        The grid, log2 of C and of gamma (V^-2); default the paper's.
    search_max_samples : int, default :data:`SEARCH_MAX_SAMPLES`
        Size of the grid search's subsample.
    fit_max_samples : int or None, default :data:`FIT_MAX_SAMPLES`
        Size of the fitting subsample; None fits on every sample.

    Returns
    -------
    svm : PatternSVC
        Fitted, ``decision_function_shape="ovo"`` (an :class:`sklearn.svm.SVC` that keeps its
        training samples, see :mod:`handlab.models.svm`).
    info : dict
        ``C, gamma, log2_C, log2_gamma, cv_accuracy, n_search, n_fit, n_classes,
        n_binary_classifiers``.
    fitted : array of int
        Increasing indices into ``X`` of the samples ``svm`` was fitted on.
    """
    X = np.asarray(X, dtype=float)
    y = np.asarray(y)
    groups = np.asarray(groups)
    if X.ndim != 2 or len(X) != len(y) or len(y) != len(groups) or len(y) == 0:
        raise PatternError(f"X, y and groups must have the same non-zero length; got shapes "
                           f"{X.shape}, {y.shape}, {groups.shape}")
    if len(np.unique(groups)) < 2:
        raise PatternError(f"Invalid value for the 'groups' parameter: the grid search needs at "
                           f"least two groups (repetitions), but got {np.unique(groups).tolist()}"
                           " instead.")
    if len(np.unique(y)) < 2:
        raise PatternError(f"Invalid value for the 'y' parameter: expected at least two "
                           f"patterns, but got {np.unique(y).tolist()} instead.")
    if not c_exponents or not gamma_exponents:
        raise PatternError("the C and gamma grids must not be empty")
    if not np.isfinite(X).all():
        bad = np.argwhere(~np.isfinite(X))[0]
        raise PatternError(f"Invalid value for the 'X' parameter: expected finite amplitudes, "
                           f"but got {float(X[tuple(bad)])!r} at sample {bad[0]}, channel {bad[1]} "
                           "instead.")
    sub = _subsample(y, groups, search_max_samples)
    cs = [2.0**e for e in sorted(set(c_exponents))]
    gammas = [2.0**e for e in sorted(set(gamma_exponents))]
    scores = _cv_scores(X[sub], y[sub], groups[sub], cs, gammas)      # (n_C, n_gamma)
    flat = scores.ravel()
    best = int(np.flatnonzero(flat >= flat.max() - 1e-12)[0])         # C outer, gamma inner
    params = {"C": cs[best // len(gammas)], "gamma": gammas[best % len(gammas)]}
    fit_idx = (np.arange(len(y)) if fit_max_samples is None
               else _subsample(y, groups, fit_max_samples))
    svm = make_svm(params["C"], params["gamma"]).fit(X[fit_idx], y[fit_idx])
    n = len(svm.classes_)
    return svm, {"C": float(params["C"]), "gamma": float(params["gamma"]),
                 "log2_C": float(np.log2(params["C"])),
                 "log2_gamma": float(np.log2(params["gamma"])),
                 "cv_accuracy": float(flat[best]), "n_search": int(len(sub)),
                 "n_fit": int(len(fit_idx)), "n_classes": n,
                 "n_binary_classifiers": n * (n - 1) // 2}, fit_idx


def success_ratios(y_true: Any, y_pred: Any,
                   patterns: Sequence[int] | None = None) -> list[dict[str, Any]]:
    """Per pattern, the fraction of its samples classified as that pattern.

    Returns
    -------
    list of dict
        ``pattern, n_samples, n_correct, success_ratio`` (NaN when the pattern has no sample),
        one per pattern of ``patterns`` (default: those present in ``y_true``, sorted).
    """
    t, p = np.asarray(y_true), np.asarray(y_pred)
    if t.shape != p.shape:
        raise PatternError(f"y_true and y_pred differ in shape: {t.shape} and {p.shape}")
    pats = sorted(set(t.tolist())) if patterns is None else list(patterns)
    out = []
    for pat in pats:
        m = t == pat
        n = int(m.sum())
        k = int((p[m] == pat).sum())
        out.append({"pattern": int(pat), "n_samples": n, "n_correct": k,
                    "success_ratio": k / n if n else float("nan")})
    return out
