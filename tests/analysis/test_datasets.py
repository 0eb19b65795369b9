"""Tests for analysis.datasets: the Myo armband reader and the offline decoder evaluation.

Tests marked by the ``real_data`` fixture read the data set from ../shared/data and skip when
it is absent; the others write small fake data sets in ``tmp_path``.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest

from handlab.analysis.datasets import (
    DECODERS,
    GESTURES,
    N_FILES,
    SESSIONS,
    DatasetError,
    evaluate_myo_armband,
    read_myo_armband,
)
from handlab.analysis.errors import AnalysisError


@pytest.fixture
def real_data(shared_data: Path) -> Path:
    data = shared_data / "myo-armband-evaluation"
    if not (data / "Male0" / "training0").is_dir():
        pytest.skip(f"Myo armband data set not found at {data}; it lives in ../shared/data")
    return data


def _write_fake(root: Path, subjects=("S0", "S1"), n_samples: int = 200, seed: int = 0) -> Path:
    """A fake data set: gesture g is noise of amplitude 5 + 10 g on channel g (and 2 elsewhere)."""
    rng = np.random.default_rng(seed)
    for subject in subjects:
        for session in SESSIONS:
            folder = root / subject / session
            folder.mkdir(parents=True)
            for i in range(N_FILES):
                scale = np.full(8, 2.0)
                scale[i % 7] = 5.0 + 10.0 * (i % 7)
                emg = np.round(rng.normal(size=(n_samples, 8)) * scale).astype("<i2")
                emg.tofile(folder / f"classe_{i}.dat")
    return root


# --------------------------------------------------------------------------- reader, real data


def test_reader_on_one_real_subject(real_data):
    data = read_myo_armband(real_data, subjects=["Male0"])
    assert data.subjects == ("Male0",)
    assert data.sessions == SESSIONS
    assert len(data.recordings) == 3 * 28
    for session in SESSIONS:
        recs = data.session("Male0", session)
        assert len(recs) == 28
        assert [r.index for r in recs] == list(range(28))
        assert [r.gesture for r in recs] == [i % 7 for i in range(28)]
        assert [r.cycle for r in recs] == [i // 7 for i in range(28)]
        for r in recs:
            assert r.emg.dtype == np.int16 and r.emg.ndim == 2 and r.emg.shape[1] == 8
            assert 900 <= r.emg.shape[0] <= 1100  # about 5 s at 200 Hz
            assert r.path == real_data / "Male0" / session / f"classe_{r.index}.dat"
            assert r.emg.shape[0] * 16 == r.path.stat().st_size
            assert -128 <= r.emg.min() and r.emg.max() <= 127  # the Myo's 8-bit ADC
    rec = data.session("Male0", "Test0")[9]
    assert (rec.gesture, rec.gesture_name) == (2, "wrist flexion")
    assert data.session("Male0", "training0")[13].gesture_name == "hand open"
    np.testing.assert_array_equal(
        rec.emg, np.fromfile(real_data / "Male0" / "Test0" / "classe_9.dat", "<i2").reshape(-1, 8))
    frame = data.to_frame()
    assert frame.columns.tolist() == ["subject", "session", "index", "gesture", "gesture_name",
                                      "cycle", "n_samples", "duration_s", "path"]
    assert frame.groupby("session").size().to_dict() == {s: 28 for s in SESSIONS}
    assert set(frame["gesture_name"]) == set(GESTURES)


def test_reader_finds_all_real_subjects_in_natural_order(real_data):
    data = read_myo_armband(real_data, sessions=["Test1"])
    assert data.subjects == ("Female0", "Female1") + tuple(f"Male{i}" for i in range(16))
    assert data.sessions == ("Test1",)
    assert len(data.recordings) == 18 * 28


# --------------------------------------------------------------------------- reader errors


def test_missing_root(tmp_path):
    missing = tmp_path / "nowhere"
    with pytest.raises(DatasetError, match=re.escape(
            f"Myo armband data set not found: {missing} does not exist")):
        read_myo_armband(missing)
    (tmp_path / "file.txt").write_text("x")
    with pytest.raises(DatasetError, match=re.escape(f"{tmp_path / 'file.txt'} is not a folder")):
        read_myo_armband(tmp_path / "file.txt")


def test_root_without_subjects(tmp_path):
    with pytest.raises(DatasetError, match=re.escape(f"{tmp_path}: no subject folders found")):
        read_myo_armband(tmp_path)


def test_unknown_subject_names_the_folder(tmp_path):
    root = _write_fake(tmp_path / "myo", subjects=("Male1",))
    with pytest.raises(DatasetError, match=re.escape(
            f"'Male2' is not in {root}; allowed: Male1. Did you mean 'Male1'?")):
        read_myo_armband(root, subjects=["Male2"])
    with pytest.raises(DatasetError, match=r"expected a list of names such as \['Male1'\]"):
        read_myo_armband(root, subjects="Male1")


def test_unknown_session(tmp_path):
    root = _write_fake(tmp_path / "myo", subjects=("S0",))
    with pytest.raises(DatasetError, match=r"'test0' is not in the data set's sessions; "
                                           r"allowed: training0, Test0, Test1\. Did you mean"):
        read_myo_armband(root, sessions=["test0"])


def test_missing_session_folder(tmp_path):
    root = _write_fake(tmp_path / "myo", subjects=("S0",))
    for f in (root / "S0" / "Test1").iterdir():
        f.unlink()
    (root / "S0" / "Test1").rmdir()
    with pytest.raises(DatasetError, match=re.escape(
            f"{root / 'S0' / 'Test1'}: session folder not found (every subject folder must "
            "hold training0, Test0, Test1)")):
        read_myo_armband(root)
    assert len(read_myo_armband(root, sessions=["training0"]).recordings) == 28


def test_missing_file(tmp_path):
    root = _write_fake(tmp_path / "myo", subjects=("S0",))
    (root / "S0" / "Test0" / "classe_5.dat").unlink()
    with pytest.raises(DatasetError, match=re.escape(
            f"{root / 'S0' / 'Test0'}: expected 28 files classe_0.dat .. classe_27.dat, "
            "found 27; missing classe_5.dat")):
        read_myo_armband(root)


def test_truncated_file(tmp_path):
    root = _write_fake(tmp_path / "myo", subjects=("S0",))
    path = root / "S0" / "training0" / "classe_3.dat"
    path.write_bytes(path.read_bytes()[:-3])  # 200 samples x 16 bytes - 3 = 3197 bytes
    with pytest.raises(DatasetError, match=re.escape(
            f"{path}: 3197 bytes is not a whole number of samples (each sample is 8 channels x "
            "int16 = 16 bytes; 13 bytes left over): the file is truncated")):
        read_myo_armband(root)


def test_empty_file_and_unexpected_name(tmp_path):
    root = _write_fake(tmp_path / "myo", subjects=("S0",))
    empty = root / "S0" / "Test1" / "classe_0.dat"
    empty.write_bytes(b"")
    with pytest.raises(DatasetError, match=re.escape(f"{empty}: the file is empty")):
        read_myo_armband(root)
    _write_fake(tmp_path / "other", subjects=("S0",))
    extra = tmp_path / "other" / "S0" / "Test0" / "classe_28.dat"
    extra.write_bytes(b"\0" * 16)
    with pytest.raises(DatasetError, match=re.escape(
            f"{extra}: unexpected file name (expected classe_0.dat .. classe_27.dat)")):
        read_myo_armband(tmp_path / "other")


def test_public_constants_and_error_class():
    assert DECODERS == ("lda", "svm", "elm")
    assert GESTURES[0] == "neutral" and GESTURES[6] == "hand open" and len(GESTURES) == 7
    assert issubclass(DatasetError, AnalysisError) and issubclass(DatasetError, ValueError)


def test_session_lookup_errors(tmp_path):
    data = read_myo_armband(_write_fake(tmp_path / "myo", subjects=("S0",)), sessions=["Test0"])
    with pytest.raises(DatasetError, match=r"'S1' was not read; read subjects are S0"):
        data.session("S1", "Test0")
    with pytest.raises(DatasetError, match=r"'Test1' was not read; read sessions are Test0"):
        data.session("S0", "Test1")


# --------------------------------------------------------------------------- evaluation


def test_evaluation_result_on_fake_data(tmp_path):
    root = _write_fake(tmp_path / "myo")
    result = evaluate_myo_armband(root, "lda")
    assert json.loads(json.dumps(result)) == result  # JSON-serialisable as it is
    assert result["dataset"] == "myo-armband" and result["decoder"] == "lda"
    assert result["n_subjects"] == 2 and list(result["subjects"]) == ["S0", "S1"]
    for r in result["subjects"].values():
        # 200 samples -> 1 + (200 - 40) // 10 = 17 windows per file, 28 files per session
        assert r["n_train_windows"] == 28 * 17
        assert (r["n_test0_windows"], r["n_test1_windows"]) == (28 * 17, 28 * 17)
        assert r["n_test_windows"] == 2 * 28 * 17
        assert r["accuracy"] == pytest.approx((r["test0"] + r["test1"]) / 2)
        assert r["accuracy"] > 0.9
    assert result["mean_accuracy"] == pytest.approx(
        np.mean([r["accuracy"] for r in result["subjects"].values()]))
    settings = result["settings"]
    assert (settings["window"], settings["step"]) == (40, 10)
    assert (settings["window_ms"], settings["step_ms"]) == (200.0, 50.0)
    assert settings["accuracy"].startswith("windowed")
    assert settings["features"] == ["mav", "rms", "wl", "zc", "ssc", "var", "ar"]
    assert settings["n_feature_columns"] == 8 * 10  # 6 features + 4 AR coefficients
    assert settings["classifier"]["name"] == "LinearDiscriminantAnalysis"
    subset = evaluate_myo_armband(root, "lda", subjects=["S1"], window=20, step=20,
                                  features=("mav", "wl"))
    assert list(subset["subjects"]) == ["S1"]
    assert subset["subjects"]["S1"]["n_train_windows"] == 28 * 10
    assert subset["settings"]["n_feature_columns"] == 16


@pytest.mark.parametrize("decoder", ["svm", "elm"])
def test_tuned_decoders_on_fake_data(tmp_path, decoder):
    # 120 samples -> 9 windows per file: small enough for the full grid searches
    root = _write_fake(tmp_path / "myo", subjects=("S0",), n_samples=120)
    result = evaluate_myo_armband(root, decoder, random_state=5)
    assert json.loads(json.dumps(result)) == result
    r = result["subjects"]["S0"]
    assert r["n_train_windows"] == 28 * 9 and r["accuracy"] > 0.9
    chosen, settings = r["selected"], result["settings"]["classifier"]
    assert 0 < chosen["cv_accuracy"] <= 1
    if decoder == "svm":
        assert np.log2(chosen["C"]) in range(2, 9)
        assert np.log2(chosen["gamma_per_feature"]) in range(-4, 3)
        assert chosen["gamma"] == pytest.approx(chosen["gamma_per_feature"] / 80)
        assert settings["C_grid"] == [4.0, 8.0, 16.0, 32.0, 64.0, 128.0, 256.0]
        assert settings["gamma_grid"] == [0.0625, 0.125, 0.25, 0.5, 1.0, 2.0, 4.0]
    else:
        assert chosen["n_hidden"] in (100, 200, 400, 800)
        assert settings["random_state"] == 5 and settings["alpha"] == 0.0


@pytest.mark.parametrize("kwargs, match", [
    ({"decoder": "svn"}, (r"Invalid value for the 'decoder' parameter. Allowed values are "
                          r"'lda', 'svm', 'elm', but got 'svn' instead\. Did you mean 'svm'\?")),
    ({"decoder": "lda", "window": 2}, (r"Invalid feature settings: window must be >= 5 samples "
                                       r"for features \('mav', .*'ar'\) with ar_order=4, got 2")),
    ({"decoder": "lda", "features": ("mav", "hist")},
     r"Invalid feature settings: unknown feature 'hist'"),
    ({"decoder": "svm", "search_subsample": 0},
     r"'search_subsample' parameter: expected an integer >= 1, got 0"),
])
def test_evaluation_parameter_errors(tmp_path, kwargs, match):
    with pytest.raises(DatasetError, match=match):
        evaluate_myo_armband(tmp_path, **kwargs)


def test_evaluation_recordings_shorter_than_a_window(tmp_path):
    root = _write_fake(tmp_path / "myo", subjects=("S0",), n_samples=30)
    with pytest.raises(DatasetError, match=r"training0: too few windows of 40 samples \(0 in all"):
        evaluate_myo_armband(root, "lda")


def test_lda_on_two_real_subjects(real_data):
    result = evaluate_myo_armband(real_data, "lda", subjects=["Male0", "Female1"])
    assert list(result["subjects"]) == ["Male0", "Female1"]
    for name, r in result["subjects"].items():
        assert r["accuracy"] > 0.9, name
        assert r["test0"] > 0.9 and r["test1"] > 0.9, name
        assert 28 * 90 <= r["n_train_windows"] <= 28 * 100
        assert r["n_test_windows"] == r["n_test0_windows"] + r["n_test1_windows"]
    assert result["mean_accuracy"] > 0.9
    json.dumps(result)
