"""Offline gesture-recognition check of the project's decoders on the Myo armband data set.

Per subject: train on session ``training0``, test on ``Test0`` and ``Test1`` (recorded later
the same day); 7 gestures. Every recording is cut into windows of 40 samples (200 ms) every
10 samples (50 ms) separately, so no window straddles two recordings, and each window is one
example labelled with the recording's gesture (:mod:`handlab.models.features`). The figure is the
*windowed* accuracy: the fraction of test windows classified correctly (no majority vote over
a recording, no post-processing).

Decoders (:data:`DECODERS`):

``"lda"``
    :class:`~sklearn.discriminant_analysis.LinearDiscriminantAnalysis` (SVD solver) on the
    features; nothing tuned.
``"svm"``
    RBF :class:`~sklearn.svm.SVC` (one-vs-one: 21 binary machines for 7 gestures, as in the
    HIT/DLR paper) after :class:`~sklearn.preprocessing.StandardScaler`.
    C over 2^2..2^8 and gamma over 2^-4..2^2 (the paper's grid, all 49 pairs) by
    cross-validation on ``training0`` only. gamma is expressed per feature: the SVC gets
    ``gamma / n_features``, so that gamma = 1 is scikit-learn's ``gamma="scale"`` for
    standardised features. (With 80 standardised features the grid taken literally puts every
    kernel value near 0, and every pair but the smallest gamma scores near chance.) To keep
    the search affordable on two cores it uses every second training window (hop 100 ms
    instead of 50 ms; ``search_subsample``); the chosen pair is then refitted on all windows.
``"elm"``
    :class:`handlab.models.elm.ELMClassifier` (plain ``pinv``, as in paper 003) after
    ``StandardScaler``; ``n_hidden`` chosen from :data:`ELM_HIDDEN_GRID` by cross-validation
    on ``training0`` only; input weights seeded by ``random_state``. The grid stops at 800:
    with about 2000 training windows per fold, 1200 and 1600 nodes scored lower in the
    training-session cross-validation of the four weakest subjects tried (the minimum-norm
    solution starts to interpolate the training windows) and cost 3-6 times more.

Cross-validation is leave-one-cycle-out on ``training0``: a session holds four cycles of the
seven gestures (files ``i // 7`` = 0..3), so each fold trains on three repetitions of every
gesture and validates on the fourth; windows of one recording never sit on both sides.
Ties go to the smaller C, gamma, n_hidden. The test sessions are never used for any choice.

The default feature set (``mav, rms, wl, zc, ssc, var`` + 4 AR coefficients per channel, 80
columns; noise threshold 4 raw units for ZC and SSC) had the best mean leave-one-cycle-out LDA
accuracy on ``training0`` of the 18 subjects among the sets tried (Hudgins' four, with and
without AR4; the six time-domain features with thresholds 0, 1, 2, 4, 6, 8, with and without
AR4): it was chosen on the training sessions only. The differences were small (96.9 % for
Hudgins' four, 97.8 % for the six, 98.0 % for the default).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from sklearn.discriminant_analysis import LinearDiscriminantAnalysis
from sklearn.model_selection import GridSearchCV, LeaveOneGroupOut
from sklearn.pipeline import Pipeline
from sklearn.preprocessing import StandardScaler
from sklearn.svm import SVC

from handlab.models.elm import ELMClassifier
from handlab.models.features import EMGFeatures
from handlab.models.checks import check_int, check_option
from handlab.models.errors import ModelError

from .errors import DatasetError
from .myo_armband import GESTURES, N_CHANNELS, RATE_HZ, MyoRecording, read_myo_armband

__all__ = [
    "DECODERS",
    "EVALUATION_FEATURES",
    "SVM_C_EXPONENTS",
    "SVM_GAMMA_EXPONENTS",
    "ELM_HIDDEN_GRID",
    "evaluate_myo_armband",
]

logger = logging.getLogger(__name__)

#: Decoders :func:`evaluate_myo_armband` knows.
DECODERS: tuple[str, ...] = ("lda", "svm", "elm")
#: Default features of the evaluation (see the module notes for how they were chosen).
EVALUATION_FEATURES: tuple[str, ...] = ("mav", "rms", "wl", "zc", "ssc", "var", "ar")
#: log2 of the SVM's C grid (2^2 .. 2^8, the HIT/DLR paper's grid).
SVM_C_EXPONENTS: tuple[int, ...] = tuple(range(2, 9))
#: log2 of the SVM's gamma grid (2^-4 .. 2^2), gamma per feature (module notes).
SVM_GAMMA_EXPONENTS: tuple[int, ...] = tuple(range(-4, 3))
#: Numbers of ELM hidden nodes tried.
ELM_HIDDEN_GRID: tuple[int, ...] = (100, 200, 400, 800)

_TRAIN, _TESTS = "training0", ("Test0", "Test1")


def _session_features(
    recordings: Sequence[MyoRecording], extractor: EMGFeatures
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Stack the windows of every recording: X (n_windows, n_columns), gesture, cycle."""
    blocks, labels, cycles = [], [], []
    for rec in recordings:
        feats = extractor.transform(rec.emg)
        blocks.append(feats)
        labels.append(np.full(feats.shape[0], rec.gesture))
        cycles.append(np.full(feats.shape[0], rec.cycle))
    x = np.concatenate(blocks)
    y = np.concatenate(labels)
    if x.shape[0] == 0 or np.unique(y).size < len(GESTURES):
        rec = recordings[0]
        raise DatasetError(
            f"{rec.path.parent}: too few windows of {extractor.window} samples "
            f"({x.shape[0]} in all, gestures {sorted(np.unique(y).tolist())}): the recordings "
            "are shorter than one window"
        )
    return x, y, np.concatenate(cycles)


def _search(
    pipeline: Pipeline, grid: dict[str, list[Any]], x: np.ndarray, y: np.ndarray,
    groups: np.ndarray, n_jobs: int | None,
) -> GridSearchCV:
    search = GridSearchCV(pipeline, grid, cv=LeaveOneGroupOut(), refit=False, n_jobs=n_jobs,
                          error_score="raise")
    search.fit(x, y, groups=groups)
    return search


def _fit_decoder(
    decoder: str, x: np.ndarray, y: np.ndarray, groups: np.ndarray, *,
    search_subsample: int, random_state: int, n_jobs: int | None,
) -> tuple[Any, dict[str, Any]]:
    """Fit one decoder on the training windows; return it and the hyper-parameters chosen."""
    if decoder == "lda":
        return LinearDiscriminantAnalysis().fit(x, y), {}
    if decoder == "svm":
        n_features = x.shape[1]
        pipe = Pipeline([("scale", StandardScaler()), ("svc", SVC(kernel="rbf"))])
        grid = {"svc__C": [2.0**e for e in SVM_C_EXPONENTS],
                "svc__gamma": [2.0**e / n_features for e in SVM_GAMMA_EXPONENTS]}
        sub = slice(None, None, search_subsample)
        search = _search(pipe, grid, x[sub], y[sub], groups[sub], n_jobs)
        best = search.best_params_
        pipe.set_params(**best).fit(x, y)
        chosen = {"C": best["svc__C"], "gamma_per_feature": best["svc__gamma"] * n_features,
                  "gamma": best["svc__gamma"], "cv_accuracy": float(search.best_score_)}
        return pipe, chosen
    # "elm"
    pipe = Pipeline([("scale", StandardScaler()),
                     ("elm", ELMClassifier(random_state=random_state))])
    search = _search(pipe, {"elm__n_hidden": list(ELM_HIDDEN_GRID)}, x, y, groups, n_jobs)
    pipe.set_params(**search.best_params_).fit(x, y)
    return pipe, {"n_hidden": int(search.best_params_["elm__n_hidden"]),
                  "cv_accuracy": float(search.best_score_)}


def _settings(decoder: str, extractor: EMGFeatures, search_subsample: int,
              random_state: int) -> dict[str, Any]:
    names = extractor.get_feature_names_out().tolist()
    settings: dict[str, Any] = {
        "rate_hz": RATE_HZ,
        "window": int(extractor.window),
        "step": int(extractor.step),
        "window_ms": 1000.0 * extractor.window / RATE_HZ,
        "step_ms": 1000.0 * extractor.step / RATE_HZ,
        "features": list(extractor.features),
        "threshold": float(extractor.threshold),
        "threshold_unit": "raw Myo units (8-bit ADC counts), for zc and ssc",
        "ar_order": int(extractor.ar_order),
        "n_feature_columns": len(names),
        "train_session": _TRAIN,
        "test_sessions": list(_TESTS),
        "gestures": list(GESTURES),
        "accuracy": ("windowed: fraction of test windows classified correctly, each window "
                     "one example; 'accuracy' pools the windows of Test0 and Test1, 'test0' "
                     "and 'test1' are per session; mean_accuracy is the unweighted mean of "
                     "'accuracy' over subjects"),
        "cv": ("leave-one-cycle-out on training0 (4 folds; cycle = file index // 7); test "
               "sessions never used for any choice"),
    }
    if decoder == "lda":
        settings["classifier"] = {"name": "LinearDiscriminantAnalysis", "solver": "svd",
                                  "standardised": False}
    elif decoder == "svm":
        settings["classifier"] = {
            "name": "SVC", "kernel": "rbf", "multiclass": "one-vs-one (21 binary SVMs)",
            "standardised": True,
            "C_grid": [2.0**e for e in SVM_C_EXPONENTS],
            "gamma_grid": [2.0**e for e in SVM_GAMMA_EXPONENTS],
            "gamma_unit": ("per feature: the SVC's gamma is gamma / n_feature_columns, so "
                           "gamma = 1 equals gamma='scale' on standardised features"),
            "search": "full grid, 49 pairs",
            "search_subsample": search_subsample,
            "search_subsample_note": (f"the search uses one training window in "
                                      f"{search_subsample} (hop "
                                      f"{search_subsample * extractor.step} samples); the "
                                      "chosen pair is refitted on all training windows"),
        }
    else:
        settings["classifier"] = {"name": "ELMClassifier", "activation": "sigmoid",
                                  "weights": "uniform [-1, 1]", "alpha": 0.0,
                                  "standardised": True, "n_hidden_grid": list(ELM_HIDDEN_GRID),
                                  "random_state": random_state}
    return settings


def evaluate_myo_armband(
    root: Path | str,
    decoder: str,
    subjects: Sequence[str] | None = None,
    *,
    window: int = 40,
    step: int = 10,
    features: Sequence[str] = EVALUATION_FEATURES,
    threshold: float = 4.0,
    ar_order: int = 4,
    search_subsample: int = 2,
    random_state: int = 0,
    n_jobs: int | None = None,
) -> dict[str, Any]:
    """Train on ``training0`` and test on ``Test0`` and ``Test1``, per subject.

    Parameters
    ----------
    root : Path or str
        Folder of the data set (see :func:`~handlab.analysis.datasets.read_myo_armband`).
    decoder : {"lda", "svm", "elm"}
        Classifier (module notes).
    subjects : sequence of str or None, default=None
        Subjects to evaluate; None = every subject folder in ``root``.
    window, step : int, default=40, 10
        Window length and hop, samples at 200 Hz (200 ms, 50 ms).
    features : sequence of str, default=EVALUATION_FEATURES
        Feature names of :mod:`handlab.models.features`.
    threshold : float, default=4.0
        Noise threshold of ZC and SSC, raw Myo units.
    ar_order : int, default=4
        AR order when ``"ar"`` is in ``features``.
    search_subsample : int, default=2
        The SVM's grid search uses every ``search_subsample``-th training window (1 = all).
    random_state : int, default=0
        Seed of the ELM's input weights (logged and returned in the settings).
    n_jobs : int or None, default=None
        Parallel jobs of the cross-validation (None = 1).

    Returns
    -------
    dict
        JSON-serialisable::

            {"dataset": "myo-armband", "decoder": str, "mean_accuracy": float,
             "std_accuracy": float, "n_subjects": int, "wall_time_s": float,
             "subjects": {name: {"accuracy": float, "test0": float, "test1": float,
                                 "n_train_windows": int, "n_test_windows": int,
                                 "n_test0_windows": int, "n_test1_windows": int,
                                 "selected": {...chosen hyper-parameters...},
                                 "fit_time_s": float}},
             "settings": {...window, step, features, classifier and search...}}

        Accuracies are fractions in [0, 1], per window (module notes).

    Raises
    ------
    DatasetError
        For an unknown decoder, bad feature parameters, or a missing or malformed data set.
    """
    check_option("decoder", decoder, DECODERS, error=DatasetError)
    search_subsample = check_int(
        "search_subsample", search_subsample, minimum=1, error=DatasetError,
        message="Invalid value for the '{name}' parameter: expected {expected}, got {value!r}")
    extractor = EMGFeatures(window=window, step=step, features=features, threshold=threshold,
                            ar_order=ar_order)
    try:
        extractor.fit(np.zeros((1, N_CHANNELS)))
    except ModelError as exc:
        raise DatasetError(f"Invalid feature settings: {exc}") from exc

    started = time.perf_counter()
    data = read_myo_armband(root, subjects=subjects)
    logger.info("evaluating decoder %r on %d subjects (random_state=%d)", decoder,
                len(data.subjects), random_state)
    results: dict[str, dict[str, Any]] = {}
    for subject in data.subjects:
        t0 = time.perf_counter()
        x, y, groups = _session_features(data.session(subject, _TRAIN), extractor)
        model, chosen = _fit_decoder(decoder, x, y, groups, search_subsample=search_subsample,
                                     random_state=random_state, n_jobs=n_jobs)
        correct, counts = {}, {}
        for session in _TESTS:
            xt, yt, _ = _session_features(data.session(subject, session), extractor)
            correct[session] = int(np.count_nonzero(model.predict(xt) == yt))
            counts[session] = int(yt.shape[0])
        n_test = sum(counts.values())
        results[subject] = {
            "accuracy": sum(correct.values()) / n_test,
            "test0": correct["Test0"] / counts["Test0"],
            "test1": correct["Test1"] / counts["Test1"],
            "n_train_windows": int(x.shape[0]),
            "n_test_windows": n_test,
            "n_test0_windows": counts["Test0"],
            "n_test1_windows": counts["Test1"],
            "selected": chosen,
            "fit_time_s": time.perf_counter() - t0,
        }
        logger.info("%s %s: accuracy %.4f (Test0 %.4f, Test1 %.4f) %s", subject, decoder,
                    results[subject]["accuracy"], results[subject]["test0"],
                    results[subject]["test1"], chosen)
    accuracies = np.array([r["accuracy"] for r in results.values()])
    return {
        "dataset": "myo-armband",
        "decoder": decoder,
        "mean_accuracy": float(accuracies.mean()),
        "std_accuracy": float(accuracies.std(ddof=1)) if accuracies.size > 1 else 0.0,
        "n_subjects": int(accuracies.size),
        "wall_time_s": time.perf_counter() - started,
        "subjects": results,
        "settings": _settings(decoder, extractor, search_subsample, random_state),
    }
