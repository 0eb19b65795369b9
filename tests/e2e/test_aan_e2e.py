"""End to end: the assist-as-needed glove dry run (paper 000), its export and report."""

from __future__ import annotations

import csv
from pathlib import Path

import pytest

from handlab.cli import main

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def aan_run(tmp_path_factory: pytest.TempPathFactory, examples_dir: Path) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("aan")
    store = root / "aan.sqlite"
    assert main(["run", str(examples_dir / "aan-grasp-dry-run.toml"), "--store", str(store), "-q",
                 "--report", str(root / "report")]) == 0
    assert main(["export", str(store), "--format", "csv", "--out", str(root / "export")]) == 0
    return {"store": store, "export": root / "export", "report": root / "report"}


def _rows(run: dict[str, Path]) -> list[dict[str, str]]:
    with open(run["export"] / "trials.csv", newline="") as fh:
        return list(csv.DictReader(fh))


def test_export_has_every_phase_for_every_subject(aan_run: dict[str, Path]) -> None:
    rows = _rows(aan_run)
    for col in ("subject", "phase", "object", "status", "duration_s", "mse_rbf_n2",
                "mse_bp_n2", "f_ref_n", "mean_assist_n"):
        assert col in rows[0], col
    assert {r["subject"] for r in rows} == {"sim-01", "sim-02", "sim-03"}
    per_subject = {}
    for r in rows:
        per_subject.setdefault(r["subject"], []).append((r["phase"], r["object"]))
    expected = [("calibration", "steel-cylinder"), ("verification", "wood-block"),
                ("verification", "screwdriver"), ("comparison", "soft-bottle"),
                ("comparison", "thin-book"), ("comparison", "bottle"),
                ("comparison", "thick-box"), ("reference", "wood-block"),
                ("reference", "screwdriver"), ("aan", "wood-block"), ("aan", "screwdriver")]
    assert all(v == expected for v in per_subject.values())


def test_screwdriver_fsr_reads_far_below_emg_and_the_trial_completes(
        aan_run: dict[str, Path]) -> None:
    rows = [r for r in _rows(aan_run) if r["object"] == "screwdriver"]
    for r in rows:
        assert r["status"] == "completed"
        if r["phase"] in ("verification", "reference"):
            assert float(r["mean_f_fsr_n"]) < 0.5 * float(r["mean_f_emg_n"])
    refs = [r for r in rows if r["phase"] == "reference"]
    assert {r["source"] for r in refs} == {"emg"}        # poor contact: F_ref by EMG


def test_glove_supplies_part_of_the_reference_force(aan_run: dict[str, Path]) -> None:
    for r in (r for r in _rows(aan_run) if r["phase"] == "aan"):
        share = float(r["assist_share"])
        assert 0.0 < share < 1.0
        assert float(r["mean_assist_n"]) <= float(r["f_ref_n"])


def test_report(aan_run: dict[str, Path]) -> None:
    md = (aan_run["report"] / "report.md").read_text()
    assert "Table 2: MSE of the RBF and BP networks per object" in md
    for obj in ("soft-bottle", "thin-book", "bottle", "thick-box"):
        assert f"| {obj} |" in md
    for fig in ("online_estimation.png", "aan_traces.png"):
        assert (aan_run["report"] / "figures" / fig).stat().st_size > 5000
