"""``handlab datasets evaluate`` on the real Myo armband recordings (read from ../shared)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from handlab.cli import main


def test_evaluate_one_subject_as_json(shared_data: Path,
                                      capsys: pytest.CaptureFixture[str]) -> None:
    myo = shared_data / "myo-armband-evaluation"
    if not myo.is_dir():
        pytest.skip(f"Myo armband data set not found at {myo}; it lives in ../shared/data")
    status = main(["datasets", "evaluate", "myo-armband", str(myo), "--decoder", "lda",
                   "--subjects", "Male0", "--json"])
    out = capsys.readouterr().out
    assert status == 0
    res = json.loads(out)
    assert res["decoder"] == "lda" and list(res["subjects"]) == ["Male0"]
    assert res["mean_accuracy"] > 0.95
    assert 0.9 < res["subjects"]["Male0"]["test0"] <= 1.0


def test_evaluate_a_missing_folder_is_a_clear_error(tmp_path: Path,
                                                    capsys: pytest.CaptureFixture[str]) -> None:
    missing = tmp_path / "nowhere"
    status = main(["datasets", "evaluate", "myo-armband", str(missing), "--decoder", "lda"])
    err = capsys.readouterr().err
    assert status == 2
    assert str(missing) in err and "Traceback" not in err
