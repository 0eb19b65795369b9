"""End to end: the motion-pattern SVM study on simulated testees M and F and the amputee,
from the session script to the report and the export (two sessions of the first assembly)."""

from __future__ import annotations

import time

import numpy as np
import pytest

from handlab.analysis.export import export_csv
from handlab.analysis.report import write_report
from handlab.analysis.store_io import PATTERN_COLUMNS, trials_table
from handlab.protocols.plan import expand_plan
from handlab.sessions.runner import run_session
from handlab.sessions.schema import load_session
from handlab.sessions.store import Store, StoreReader

SESSION = """
[session]
id = "patterns-e2e"
study = "motion-patterns-svm"
protocol = "{protocol}"
seed = 11

[subjects]
ids = ["sim-01", "sim-02", "amp-01"]
simulated = true

[devices]
emg = {{ driver = "simulated" }}
screen = {{ driver = "simulated" }}

[schedule]
repetitions = {{ assembly-1 = 2 }}
"""


@pytest.fixture(scope="module")
def run(tmp_path_factory, library_dir):
    folder = tmp_path_factory.mktemp("patterns")
    text = (library_dir / "motion-patterns-svm.toml").read_text()
    cut = text.index("[[blocks]]                     # with the half hour")
    analysis = text[text.index("\n[analysis]\n"):]
    (folder / "protocol.toml").write_text(text[:cut] + analysis)   # the first assembly only
    script = folder / "session.toml"
    script.write_text(SESSION.format(protocol=folder / "protocol.toml"))
    store = folder / "store.sqlite"
    t0 = time.perf_counter()
    summary = run_session(script, store_path=store)
    wall = time.perf_counter() - t0
    with StoreReader(store) as r:
        trials = trials_table(r)
    return folder, store, summary, trials, wall


def test_the_run_completes_fast(run):
    _, _, summary, trials, wall = run
    assert summary.completed == summary.planned == 3 * 2 * 7
    assert summary.failed == 0
    assert summary.simulated_s > 100 * wall        # faster than 100 x real time


def test_rows_and_columns(run):
    trials = run[3]
    for c in ["subject", "session_index", "pattern", "dataset", "row", "success_ratio",
              "n_samples"]:
        assert c in trials.columns
    assert set(PATTERN_COLUMNS) <= set(trials.columns)
    assert set(trials["session_index"]) == {1, 2}
    assert set(trials["row"]) == {"(I)", "(II)", "(I,III)", "(II,III)", "(I,IV)", "(II,IV)"}
    one = trials[(trials["subject"] == "sim-01") & (trials["session_index"] == 2)]
    # relaxation: no Threshold data, so only (II) (Raw data) has pattern 1
    assert set(one[one["pattern"] == 1]["row"]) == {"(II)"}
    assert set(one[one["row"] == "(II)"]["pattern"]) == {1, 2, 7, 9, 10, 15, 19, 24, 26, 27}
    assert set(one[one["row"] == "(I)"]["pattern"]) == {2, 7, 9, 10, 15, 19, 24, 26, 27}
    assert (one["n_samples"] > 0).all()
    assert set(one[one["row"] == "(II)"]["dataset"]) == {"steady", "raw"}
    assert set(one[one["row"] == "(I,IV)"]["dataset"]) == {"transient"}
    # two transients of L = 25 samples per proof recording
    assert (one[one["row"] == "(I,IV)"]["n_samples"] == 50).all()
    for c in ("C", "gamma"):
        e = np.log2(trials[c].to_numpy(dtype=float))
        assert np.all(e == np.round(e))
    assert np.log2(trials["C"]).between(2, 8).all() and np.log2(trials["gamma"]).between(-4, 2).all()


def _mean(trials, subject, row, session, patterns=None):
    t = trials[(trials["subject"] == subject) & (trials["row"] == row)
               & (trials["session_index"] == session)]
    if patterns is not None:
        t = t[t["pattern"].isin(patterns)]
    return float(t["success_ratio"].mean())


def test_healthy_subjects_exceed_90_percent_in_proof(run):
    trials = run[3]
    for subject in ("sim-01", "sim-02"):
        for row in ("(I,III)", "(II,III)"):
            t = trials[(trials["subject"] == subject) & (trials["row"] == row)
                       & (trials["session_index"] == 2)]
            assert (t["success_ratio"] > 0.90).all(), (subject, row, t["success_ratio"].min())


def test_untrained_subject_improves_and_trained_one_is_stable(run):
    trials = run[3]
    assert _mean(trials, "sim-02", "(I,III)", 2) > _mean(trials, "sim-02", "(I,III)", 1)
    assert _mean(trials, "sim-01", "(I,III)", 1) > 0.95


def test_amputee_is_weaker_on_patterns_2_and_10(run):
    trials = run[3]
    for session in (1, 2):
        weak = _mean(trials, "amp-01", "(I,III)", session, [2, 10])
        rest = _mean(trials, "amp-01", "(I,III)", session, [7, 9, 15, 19, 24, 26, 27])
        assert weak < rest - 0.1
        assert rest > 0.9
        healthy = _mean(trials, "sim-01", "(I,III)", session, [2, 10])
        assert weak < healthy - 0.1


def test_models_are_saved_with_the_session(run):
    _, store, *_ = run
    with Store(store) as st:
        sid, _ = st.find_session("patterns-e2e")
        svm = st.load_model(sid, "sim-01", "motion-pattern-svm:assembly-1#2:II")
        svm_i = st.load_model(sid, "sim-01", "motion-pattern-svm:assembly-1#1:I")
        groups = st.load_models(sid, "sim-01", "motion-pattern-group:assembly-1#2:")
    assert svm.decision_function_shape == "ovo" and len(svm.classes_) == 10
    assert len(svm_i.classes_) == 9 and 1 not in svm_i.classes_
    assert sorted(g["group"] for g in groups) == [1, 2, 3, 4, 5]
    assert all(x.shape == (500, 6) for g in groups for x in g["recordings"].values())


def test_the_library_protocol_has_the_papers_schedule(library_dir, examples_dir):
    proto = load_session(examples_dir / "motion-patterns-svm-dry-run.toml").protocol
    from handlab.protocols.loader import load_protocol

    full = load_protocol(library_dir / "motion-patterns-svm.toml").model
    assemblies = [b for b in full.blocks if b.id.startswith("assembly")]
    assert [b.repetitions for b in assemblies] == [4, 4, 3, 3]
    assert all(b.rest_after_s == 1800 for b in assemblies)
    intervals = [b.trials[0].duration_s for b in full.blocks if b.id.startswith("interval")]
    assert intervals == [5400, 5400, 5400]          # + the half hour = two hours
    rec = [t for t in assemblies[0].trials if t.kind == "motion-pattern-calibration"]
    assert [t.group for t in rec] == [1, 2, 3, 4, 5]
    assert all(t.record_s == 5.0 and len(t.patterns) == 10 for t in rec)
    assert proto.model.protocol.id == full.protocol.id


def test_report_and_export(run):
    folder, store, *_ = run
    html = write_report(store, folder / "report")
    md = (folder / "report" / "report.md").read_text()
    assert html.is_file()
    # two sessions only: the 5th (the paper's Table 6) is asked for, the last one is shown
    assert "## Success ratios of session 5 (Table 6 layout)" in md
    assert ("Subject amp-01, session 2: success ratios (%); table6_session = 5 was asked for, "
            "but this subject has only 2 session(s), so the last session (2) is shown") in md
    assert ("leave-one-group-out grid search over 2^2..2^8 x 2^-4..2^2 (gamma in V^-2) on an "
            "even subsample of the training samples, at most 600 samples, i.e. 16 per "
            "(pattern, group) cell of clustering I (36 cells) and 15 per cell of clustering II "
            "(40 cells)") in md
    assert ("fitted on at most 4000 training samples spread evenly over the (pattern, group) "
            "cells. (I) and (II) are the training success ratios on exactly the samples the "
            "SVM was fitted on") in md
    assert "| (I,III) |  |" in md                     # no Threshold value for pattern 1
    assert (folder / "report" / "figures" / "learning_curve.png").stat().st_size > 1000
    csv = (folder / "report" / "success_ratios.csv").read_text().splitlines()
    assert csv[0] == ",".join(["subject"] + PATTERN_COLUMNS)
    files = export_csv(store, folder / "export")
    trials_csv = (folder / "export" / "trials.csv").read_text()
    assert files[0].name == "trials.csv" and "success_ratio" in trials_csv.splitlines()[0]


def test_the_example_dry_run_has_five_sessions(examples_dir):
    loaded = load_session(examples_dir / "motion-patterns-svm-dry-run.toml")
    plan = expand_plan(loaded.protocol.model, list(loaded.model.subjects.ids), 0)
    svm = [e for e in plan if e.kind == "motion-pattern-svm" and e.subject == "sim-01"]
    assert len(svm) == 5
    full = load_session(examples_dir / "motion-patterns-svm-dry-run.toml").protocol.model
    assert [b.repetitions for b in full.blocks if b.id.startswith("assembly")] == [2, 1, 1, 1]


def test_table6_session_is_the_asked_one_or_the_last():
    import pandas as pd
    from pydantic import ValidationError

    from handlab.analysis.report_patterns import table6_session
    from handlab.protocols.kinds.patterns import MotionPatternSvmTrial

    rows = pd.DataFrame({"subject": ["a"] * 3 + ["b"] * 2, "session_index": [1, 2, 6, 1, 2],
                         "row": "(I)", "pattern": 2, "success_ratio": 1.0})
    assert table6_session(rows, "a", 2) == (2, "")
    k, note = table6_session(rows, "a", 5)
    assert k == 6 and "this subject has no session 5" in note
    k, note = table6_session(rows, "b", 5)
    assert k == 2 and "this subject has only 2 session(s)" in note
    assert MotionPatternSvmTrial(kind="motion-pattern-svm").table6_session == 5
    with pytest.raises(ValidationError, match=r"table6_session"):
        MotionPatternSvmTrial(kind="motion-pattern-svm", table6_session=0)
