"""End to end: the README's dry run of the force-level-tracking study, its export and report.

One run of ``sessions/examples/force-tracking-dry-run.toml`` (4 simulated subjects, about
4000 s of simulated trials) is shared by the tests of this module.
"""

from __future__ import annotations

import csv
import re
from pathlib import Path

import numpy as np
import pytest

from handlab.cli import main

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def dry_run(tmp_path_factory: pytest.TempPathFactory, examples_dir: Path) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("dry-run")
    store = root / "store.sqlite"
    assert main(["run", str(examples_dir / "force-tracking-dry-run.toml"), "--store", str(store),
                 "-q"]) == 0
    assert main(["export", str(store), "--format", "csv", "--out", str(root / "export")]) == 0
    assert main(["report", str(store), "--out", str(root / "report")]) == 0
    return {"store": store, "export": root / "export", "report": root / "report"}


def _trials(dry_run: dict[str, Path]) -> list[dict[str, str]]:
    with open(dry_run["export"] / "trials.csv", newline="") as fh:
        return list(csv.DictReader(fh))


def test_export_has_one_row_per_subject_object_level(dry_run: dict[str, Path]) -> None:
    rows = _trials(dry_run)
    assert len(rows) == 36
    required = ["subject", "session", "protocol", "block", "trial", "status", "started_s",
                "duration_s", "object", "level_n", "settled", "settling_time_s", "sse_n2"]
    assert all(c in rows[0] for c in required)
    cells = {(r["subject"], r["object"], float(r["level_n"])) for r in rows}
    assert len(cells) == 36
    assert {r["object"] for r in rows} == {"box", "cylinder", "sphere"}
    assert all(r["status"] == "completed" for r in rows)
    # objects in the paper's fixed order within each subject
    for s in {r["subject"] for r in rows}:
        order = [r["object"] for r in rows if r["subject"] == s and float(r["level_n"]) == 0.2]
        assert order == ["box", "cylinder", "sphere"]
    for r in rows:
        if r["settled"] == "False":
            assert r["settling_time_s"] == ""
    streams = list((dry_run["export"] / "streams").rglob("*.csv.gz"))
    assert any("fingertip_force" in p.name for p in streams)
    assert any("-emg" in p.name for p in streams)


def test_default_cohort_lands_near_the_paper(dry_run: dict[str, Path]) -> None:
    rows = _trials(dry_run)
    settle = [float(r["settling_time_s"]) for r in rows if r["settling_time_s"]]
    sse = [float(r["sse_n2"]) for r in rows]
    # paper: 23.28 s and 25.92 N^2; the issue asks for 10-40 s and 5-80 N^2
    assert 10.0 <= np.mean(settle) <= 40.0, np.mean(settle)
    assert 5.0 <= np.mean(sse) <= 80.0, np.mean(sse)
    assert len(settle) >= 30          # nearly every level settles, as in the paper


def test_report_has_tables_sentences_and_figures(dry_run: dict[str, Path]) -> None:
    html = (dry_run["report"] / "report.html").read_text()
    md = (dry_run["report"] / "report.md").read_text()
    for text in (html, md):
        assert "Settling time: two-way repeated-measures ANOVA" in text
        assert "SSE: two-way repeated-measures ANOVA" in text
        assert re.search(r"F\(\d+(\.\d+)?, \d+(\.\d+)?\) = \d+\.\d\d, p [=<] \.\d{3}", text)
        # the interaction's Mauchly test is undefined with 4 subjects: a reason, no number
        assert "not computable: 4 df but only 4 subjects" in text
    figs = sorted(p.name for p in (dry_run["report"] / "figures").glob("*.png"))
    assert [f for f in figs if f.startswith("fig6_")] == [
        f"fig6_trace_sim-0{i}.png" for i in range(1, 5)]
    assert "fig7_regulated_force.png" in figs and "fig8_boxplots.png" in figs
    assert all((dry_run["report"] / "figures" / f).stat().st_size > 5000 for f in figs)
