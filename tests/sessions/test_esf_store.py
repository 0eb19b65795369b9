"""The ESF study in a shared store: a subject who never closes the hand gives counted failed
grasps ("no-close"), and the report section reads only the esf-grasp rows and keeps two runs
with the same subject ids apart (write_report itself refuses a store of two protocols)."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest

import handlab.devices.sim.esf
from handlab.analysis.errors import AnalysisError
from handlab.analysis.render import render_md
from handlab.analysis.report import write_report
from handlab.analysis.sections import ReportContext, run_section
from handlab.analysis.store_io import attempts_table, session_protocol, trials_table
from handlab.devices.sim.esf import esf_cohort
from handlab.sessions.prompts import AutoPrompter
from handlab.sessions.runner import run_session
from handlab.sessions.store import StoreReader

pytestmark = pytest.mark.slow


def _esf_session(folder: Path, examples_dir: Path, session_id: str) -> Path:
    text = (examples_dir / "esf-grasp-dry-run.toml").read_text()
    for old, new in (("repetitions = { nesf = 10, wesf = 10, wvm = 10 }",
                      "repetitions = { nesf = 1, wesf = 1, wvm = 1 }"),
                     ('"../../protocols/library/esf-grasp-sets.toml"', '"library:esf-grasp-sets"'),
                     ('ids = ["sim-01", "sim-02", "amp-01"]', 'ids = ["sim-01", "amp-01"]'),
                     ('id = "esf-grasp-dry-run"', f'id = "{session_id}"')):
        assert text.count(old) == 1, old
        text = text.replace(old, new)
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"{session_id}.toml"
    path.write_text(text)
    return path


@pytest.fixture(scope="module")
def shared_store(tmp_path_factory: pytest.TempPathFactory, examples_dir: Path,
                 short_session) -> dict:
    root = tmp_path_factory.mktemp("esf-store")
    store = root / "shared.sqlite"
    first = run_session(_esf_session(root, examples_dir, "esf-a"), store_path=store,
                        prompter_factory=AutoPrompter)
    mp = pytest.MonkeyPatch()
    try:   # a cohort too weak to cross the flexor threshold: nobody closes the hand
        mp.setattr(handlab.devices.sim.esf, "esf_cohort", lambda subjects, seed: [
            dataclasses.replace(p, effort=0.02) for p in esf_cohort(subjects, seed)])
        weak = run_session(_esf_session(root, examples_dir, "esf-b"), store_path=store,
                           prompter_factory=AutoPrompter)
    finally:
        mp.undo()
    other = run_session(short_session.write(root / "force"), store_path=store,
                        prompter_factory=AutoPrompter)
    with StoreReader(store) as reader:
        trials = trials_table(reader)
        ctx = ReportContext(reader=reader, store_path=store, sessions=reader.sessions(),
                            trials=trials_table(reader, with_kind=True),
                            attempts=attempts_table(reader),
                            protocol=session_protocol(reader, "esf-a"),
                            out_dir=root / "report", fig_dir=root / "report" / "figures")
        ctx.fig_dir.mkdir(parents=True)
        md = render_md(run_section("esf-success-ratios", ctx))
    with pytest.raises(AnalysisError, match=r"the sessions ran different protocol texts"):
        write_report(store, root / "refused")
    return {"first": first, "weak": weak, "other": other, "trials": trials, "md": md}


def test_a_grasp_never_closed_is_a_counted_failure(shared_store: dict) -> None:
    weak = shared_store["weak"]
    assert weak.failed == 0 and weak.completed == 2 * 3 * 10
    t = shared_store["trials"]
    b = t[t["session"] == "esf-b"]
    assert len(b) == 2 * 3 * 10
    assert (b["outcome"] == "no-close").all() and (b["success"] == 0).all()
    assert (b["closure"] == 0.0).all() and not b["closed_by_subject"].any()
    a = t[t["session"] == "esf-a"]
    assert len(a) == 60 and "no-close" not in set(a["outcome"]) and a["success"].sum() > 0


def test_report_keeps_sessions_apart_and_reads_only_esf_rows(shared_store: dict) -> None:
    md, t = shared_store["md"], shared_store["trials"]
    assert shared_store["other"].completed > 0
    assert {"esf-a", "esf-b", "short-run"} <= set(t["session"])     # sim-01 in all three
    per_subject = md[md.index("## Success ratio per subject"):md.index("## Summary")]
    for s in ("esf-b/sim-01", "esf-b/amp-01"):
        assert f"| {s} | {'amputee' if 'amp' in s else 'healthy'} | 0.0 % (0/10) | " \
               "0.0 % (0/10) | 0.0 % (0/10) |" in per_subject
    a = t[(t["session"] == "esf-a") & (t["subject"] == "sim-01")]
    cells = []
    for cond in ("NESF", "WESF", "WVM"):
        k = int(a.loc[a["condition"] == cond, "success"].sum())
        cells.append(f"{10.0 * k:.1f} % ({k}/10)")
    assert f"| esf-a/sim-01 | healthy | {' | '.join(cells)} |" in per_subject
    assert "short-run" not in per_subject and "| sim-01 |" not in per_subject
    healthy = md[md.index("## Healthy subjects"):md.index("## Amputee")]
    assert "(esf-a/sim-01, esf-b/sim-01)" in healthy
    total = [ln for ln in healthy.splitlines() if ln.startswith("| all objects |")][0]
    assert total.count("/20)") == 3              # 2 sessions x 10 objects, no other rows
    amputee = md[md.index("## Amputee"):md.index("## Success ratio per subject")]
    assert "(esf-a/amp-01, esf-b/amp-01)" in amputee
