"""End to end: a short ESF grasp-set dry run (two healthy simulated subjects and the amputee,
3 grasps of every object per condition), its store, export and report."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest

from handlab.analysis.report import write_report
from handlab.analysis.store_io import trials_table
from handlab.protocols.plan import expand_plan
from handlab.sessions.prompts import AutoPrompter
from handlab.sessions.runner import run_session
from handlab.sessions.schema import load_session
from handlab.sessions.store import StoreReader
from handlab.cli import main

pytestmark = pytest.mark.slow
REPS = 3


@pytest.fixture(scope="module")
def esf_run(tmp_path_factory: pytest.TempPathFactory, examples_dir: Path) -> dict:
    root = tmp_path_factory.mktemp("esf")
    text = (examples_dir / "esf-grasp-dry-run.toml").read_text()
    old = "repetitions = { nesf = 10, wesf = 10, wvm = 10 }"
    assert text.count(old) == 1
    text = text.replace(old, f"repetitions = {{ nesf = {REPS}, wesf = {REPS}, wvm = {REPS} }}")
    text = text.replace('"../../protocols/library/esf-grasp-sets.toml"', '"library:esf-grasp-sets"')
    session = root / "esf-short.toml"
    session.write_text(text)
    store = root / "esf.sqlite"
    rigs = []

    def prompter(rig):
        rigs.append(rig)
        return AutoPrompter(rig)

    summary = run_session(session, store_path=store, prompter_factory=prompter)
    write_report(store, root / "report")
    assert main(["export", str(store), "--format", "csv", "--out", str(root / "export")]) == 0
    with StoreReader(store) as reader:
        trials = trials_table(reader)
        streams = {a["id"]: (a["conditions"]["condition"], reader.stream(a["id"], "hand"))
                   for a in reader.attempts("completed")}
    return {"summary": summary, "session": session, "trials": trials, "streams": streams,
            "root": root, "rig": rigs[0]}


def test_every_planned_grasp_has_one_row(esf_run: dict) -> None:
    loaded = load_session(esf_run["session"])
    plan = expand_plan(loaded.protocol.model, list(loaded.model.subjects.ids), 0)
    grasps = [e for e in plan if e.kind == "esf-grasp"]
    assert len(grasps) == 3 * 3 * 10 * REPS
    t = esf_run["trials"]
    assert esf_run["summary"].completed == len(plan) and esf_run["summary"].failed == 0
    for col in ("subject", "object", "condition", "repetition", "success", "status",
                "duration_s", "grasp_type", "target_grade", "coded_grade", "peak_torque_nm",
                "closed_by_subject"):
        assert col in t.columns, col
    planned = {(e.subject, e.conditions["condition"], e.conditions["object"], e.repetition)
               for e in grasps}
    rows = set(zip(t["subject"], t["condition"], t["object"], t["repetition"]))
    assert rows == planned and len(t) == len(planned)
    assert set(t["success"]) <= {0, 1}
    assert ((t["success"] == 1) == (t["outcome"] == "lifted")).all()
    assert (t["duration_s"] < 20).all()              # the grasp, not its 360 s slot
    assert np.diff(t.groupby("subject")["started_s"].min().sort_values().to_numpy()).min() > 0


def test_wesf_beats_nesf_for_the_default_cohort(esf_run: dict) -> None:
    t = esf_run["trials"]
    ratio = t.groupby("condition")["success"].mean()
    assert ratio["WESF"] > ratio["NESF"]
    for subject, g in t.groupby("subject"):
        r = g.groupby("condition")["success"].mean()
        assert r["WESF"] > r["NESF"], subject


def test_feedback_only_in_its_condition_and_within_the_caps(esf_run: dict) -> None:
    for cond, s in esf_run["streams"].values():
        ch = s.channels
        stim = s.data[:, [ch.index(f"stim_{c}_hz") for c in "abc"]]
        vib = s.data[:, [ch.index(f"vib_{c}_hz") for c in "abc"]]
        assert stim.max() <= 120.0 and vib.max() <= 120.0
        if cond != "WESF":
            assert stim.max() == 0.0
        if cond != "WVM":
            assert vib.max() == 0.0
        assert stim[-1].max() == 0.0 and vib[-1].max() == 0.0   # off when the trial ends
    delivered = [s.data[:, [s.channels.index(f"stim_{c}_hz") for c in "abc"]].max()
                 for cond, s in esf_run["streams"].values() if cond == "WESF"]
    # every WESF grasp commanded stimulation; that the subject's success comes from what it
    # feels of it is the control of test_esf_feedback_control.py
    assert min(delivered) > 0.0
    rig = esf_run["rig"]
    assert all(c.frequency_hz == 0.0 for c in rig.devices["stimulator"].state)
    assert rig.devices["vibration"].frequencies_hz == [0.0, 0.0, 0.0]


def test_report_and_export(esf_run: dict) -> None:
    root = esf_run["root"]
    md = (root / "report" / "report.md").read_text()
    assert (root / "report" / "report.html").is_file()
    assert "| object | grasp type | target grade | NESF | WESF | WVM |" in md
    assert "Fig. 9" in md and "Fig. 12" in md
    t = esf_run["trials"]
    for group, who, section in (("healthy", t["subject"] != "amp-01", "## Healthy subjects"),
                                ("amputee", t["subject"] == "amp-01", "## Amputee")):
        cells = []
        for cond in ("NESF", "WESF", "WVM"):
            g1 = t[who & (t["object"] == "G1") & (t["condition"] == cond)]
            k, n = int(g1["success"].sum()), len(g1)
            assert n == (2 if group == "healthy" else 1) * REPS
            cells.append(f"{100.0 * k / n:.1f} % ({k}/{n})")
        part = md[md.index(section):]
        rows = [ln for ln in part.splitlines() if ln.startswith("| G1 |")]
        assert rows[0] == "| G1 | grasp | 4 | " + " | ".join(cells) + " |", group
    assert "paired t-test" in md and "WESF success ratio over all grasps" in md
    for name in ("success_healthy.png", "success_amputee.png"):
        assert (root / "report" / "figures" / name).stat().st_size > 1000
    with open(root / "export" / "trials.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == len(t) and {"success", "condition", "object", "repetition"} <= set(rows[0])
