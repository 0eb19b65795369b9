"""End to end: a shortened dry run of the smart-glove gesture study (paper 003), its export and
report, and a hand-over run in which a recognised pinch releases the gripper."""

from __future__ import annotations

import csv
import re
from pathlib import Path

import numpy as np
import pytest

from handlab.cli import main
from handlab.sessions.store import StoreReader

pytestmark = pytest.mark.slow

REPS = 20          # the library protocol has 50 per gesture; 20 keep the run short


def _session(folder: Path, examples_dir: Path, protocol_text: str,
             ids: str = '"sim-01", "sim-02", "sim-03"') -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    proto = folder / "gesture-short.toml"
    proto.write_text(protocol_text)
    text = (examples_dir / "gesture-elm-dry-run.toml").read_text()
    text = text.replace('"../../protocols/library/gesture-elm.toml"', f'"{proto}"')
    text = re.sub(r"ids = \[.*\]", f"ids = [{ids}]", text)
    path = folder / "session.toml"
    path.write_text(text)
    return path


def _short_protocol(library_dir: Path) -> str:
    text = (library_dir / "gesture-elm.toml").read_text()
    assert text.count("repetitions = 50") == 1
    return text.replace("repetitions = 50", f"repetitions = {REPS}")


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory, library_dir: Path,
        examples_dir: Path) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("gesture")
    session = _session(root, examples_dir, _short_protocol(library_dir))
    store = root / "g.sqlite"
    assert main(["run", str(session), "--store", str(store), "-q",
                 "--report", str(root / "report")]) == 0
    assert main(["export", str(store), "--format", "csv", "--out", str(root / "export")]) == 0
    return {"store": store, "report": root / "report", "export": root / "export"}


def _rows(run: dict[str, Path]) -> list[dict[str, str]]:
    with open(run["export"] / "trials.csv", newline="") as fh:
        return list(csv.DictReader(fh))


def test_every_planned_trial_has_a_row(run: dict[str, Path]) -> None:
    rows = _rows(run)
    for col in ("subject", "gesture", "repetition", "predicted", "correct", "status",
                "duration_s", "sample_accuracy", "gripper_command"):
        assert col in rows[0], col
    with StoreReader(run["store"]) as reader:
        plan = reader.sessions()[0]["plan"]
    planned = [(e["subject"], e["conditions"]["gesture"], e["repetition"]) for e in plan
               if e["kind"] == "gesture"]
    assert len(planned) == 3 * 3 * REPS
    got = [(r["subject"], r["gesture"], int(r["repetition"])) for r in rows]
    assert got == planned                                   # one row each, in plan order
    assert {r["status"] for r in rows} == {"completed"}
    assert {r["correct"] for r in rows} <= {"0", "1"}
    for r in rows:
        assert (r["predicted"] == r["gesture"]) == (r["correct"] == "1")
        assert 3.0 < float(r["duration_s"]) < 6.0


def test_calibration_holds_out_whole_repetitions(run: dict[str, Path]) -> None:
    with StoreReader(run["store"]) as reader:
        cals = [a for a in reader.attempts("completed") if a["kind"] == "gesture-calibration"]
    assert len(cals) == 3
    for a in cals:
        s = a["summary"]
        assert s["split"] == "repetition"
        held = s["test_repetitions"]
        assert len(held) == 3 and len(set(held)) == 3 and set(held) <= set(range(10))
        per_hold = 150                        # record_s 3 s at 50 Hz
        assert s["samples_by_gesture"] == {g: 10 * per_hold for g in ("relaxed", "fist",
                                                                      "pinch")}
        assert s["n_test"] == 3 * 3 * per_hold and s["n_train"] == 7 * 3 * per_hold


def _relaxed_hold_distances(run: dict[str, Path]) -> dict[bool, list[float]]:
    """For every relaxed trial, the distance (flex codes) of its hold window to the nearest
    relaxed hold the user's ELM was trained on; by whether the trial was recognised."""
    out: dict[bool, list[float]] = {True: [], False: []}
    with StoreReader(run["store"]) as reader:
        atts = reader.attempts("completed")
        for cal in (a for a in atts if a["kind"] == "gesture-calibration"):
            glove = reader.stream(cal["id"], "glove")
            cues = [e for e in reader.events(cal["id"]) if e["kind"] == "cue"
                    and e["text"] == "calibrate:relaxed"]
            seen = []
            for rep, e in enumerate(cues):
                if rep in cal["summary"]["test_repetitions"]:
                    continue
                sel = (glove.t_s > e["t_s"] + 1.5) & (glove.t_s <= e["t_s"] + 4.5)
                seen.append(glove.data[sel, :2].mean(axis=0))
            assert len(seen) == 7
            for a in atts:
                if a["kind"] != "gesture" or a["subject"] != cal["subject"]:
                    continue
                res = reader.results(a["id"])[0]
                if res["gesture"] != "relaxed":
                    continue
                g = reader.stream(a["id"], "glove")
                sel = (g.t_s > res["hold_start_s"] + 1e-9) & (g.t_s <= res["hold_end_s"] + 1e-9)
                d = np.min(np.linalg.norm(np.array(seen) - g.data[sel, :2].mean(axis=0), axis=1))
                out[bool(res["correct"])].append(float(d))
    return out


def test_misrecognised_relaxed_hands_lie_outside_the_training(run: dict[str, Path]) -> None:
    """Training and trials draw the relaxed hand from one distribution; the trials the ELM
    gets wrong are relaxed hands far from every relaxed hold it was trained on."""
    dist = _relaxed_hold_distances(run)
    assert len(dist[True]) + len(dist[False]) == 3 * REPS
    assert len(dist[False]) >= 2
    assert np.median(dist[False]) > 2 * np.median(dist[True])


def test_gestures_drive_the_gripper(run: dict[str, Path]) -> None:
    with StoreReader(run["store"]) as reader:
        events = [e for e in reader.events() if e["kind"] == "gripper"]
    rows = _rows(run)
    expected = {"relaxed": "open", "pinch": "close", "fist": "none"}
    for r in rows:
        assert r["gripper_command"] == expected[r["predicted"]]
    asked = [r for r in rows if r["gripper_command"] != "none"]
    assert len(events) == len(asked) > 0
    assert {e["data"]["status"] for e in events} == {"sent"}


def test_report_has_table_one_and_the_confusion_matrix(run: dict[str, Path]) -> None:
    md = (run["report"] / "report.md").read_text()
    assert "Table I: gesture recognition results" in md
    assert "| user | RELAXED - 0 | FIST - 1 | PINCH - 2 | overall | trials |" in md
    for k, s in enumerate(("sim-01", "sim-02", "sim-03")):
        assert f"| USER {k + 1} ({s}) |" in md
    assert re.search(r"\| all users \| (\d+\.\d\d % \| ){4}" + str(9 * REPS) + r" \|", md)
    assert "Sample accuracy (comparable with the paper's Table I)" in md
    assert "cannot be shares of the paper's 50 trials per gesture" in md
    assert f"With {REPS} trials per user and gesture, trial accuracies here are multiples of 5 %" \
        in md
    assert "| prompted | relaxed | fist | pinch | n |" in md
    rows = _rows(run)
    acc = {g: np.mean([int(r["correct"]) for r in rows if r["gesture"] == g])
           for g in ("relaxed", "fist", "pinch")}
    assert f"Least accurate gesture over all users: {min(acc, key=acc.get)} " in md
    assert "## Gripper commands" in md
    assert (run["report"] / "report.html").stat().st_size > 2000
    assert (run["report"] / "figures" / "confusion_matrix.png").stat().st_size > 5000


def test_handover_releases_on_a_recognised_pinch(tmp_path: Path, library_dir: Path,
                                                 examples_dir: Path) -> None:
    text = (library_dir / "gesture-elm.toml").read_text().replace("repetitions = 5 ",
                                                              "repetitions = 2 ")
    start = text.index('id = "recognition"')
    block = ('id = "handover"\nrepetitions = 3\n[[blocks.trials]]\nkind = "gesture"\n'
             'gesture = "pinch"\nhandover = true\n\n[analysis]\nmetrics = []\n')
    session = _session(tmp_path, examples_dir, text[:start] + block, ids='"sim-01"')
    store = tmp_path / "h.sqlite"
    assert main(["run", str(session), "--store", str(store), "-q"]) == 0
    with StoreReader(store) as reader:
        atts = [a for a in reader.attempts("completed") if a["kind"] == "gesture"]
        assert len(atts) == 3
        for a in atts:
            res = reader.results(a["id"])[0]
            cmds = [(e["text"], e["data"]["status"]) for e in reader.events(a["id"])
                    if e["kind"] == "gripper"]
            assert res["handover"] == 1
            if res["predicted"] == "pinch":
                assert cmds == [("close", "sent"), ("release", "sent")]
                assert res["gripper_command"] == "release" and res["gripper_sent"] == 1
            else:
                assert cmds == [("close", "sent")]


def test_report_keeps_sessions_with_the_same_subject_ids_apart(tmp_path: Path, library_dir: Path,
                                                               examples_dir: Path) -> None:
    from handlab.analysis.report import write_report

    text = (library_dir / "gesture-elm.toml").read_text().replace(
        "repetitions = 10 ", "repetitions = 3 ").replace("repetitions = 50", "repetitions = 2")
    store = tmp_path / "two.sqlite"
    for name in ("run-a", "run-b"):
        session = _session(tmp_path / name, examples_dir, text, ids='"sim-01", "sim-02"')
        session.write_text(session.read_text().replace('id = "gesture-elm-dry-run"',
                                                       f'id = "{name}"'))
        assert main(["run", str(session), "--store", str(store), "-q"]) == 0
    write_report(store, tmp_path / "report")
    md = (tmp_path / "report" / "report.md").read_text()
    for k, subject in enumerate(("run-a/sim-01", "run-a/sim-02", "run-b/sim-01",
                                 "run-b/sim-02")):
        assert f"| USER {k + 1} ({subject}) | " in md
        assert f"\n| {subject} | " in md                   # its own training row
    assert "| USER 5" not in md
    assert re.search(r"\| all users \| (\d+\.\d\d % \| ){4}24 \|", md)


def test_calibration_refuses_a_split_that_leaves_nothing_to_train(
        tmp_path: Path, library_dir: Path, examples_dir: Path) -> None:
    text = (library_dir / "gesture-elm.toml").read_text().replace(
        "repetitions = 10 ", "repetitions = 1 ").replace("repetitions = 50", "repetitions = 1")
    session = _session(tmp_path, examples_dir, text, ids='"sim-01"')
    store = tmp_path / "bad.sqlite"
    main(["run", str(session), "--store", str(store), "-q"])
    with StoreReader(store) as reader:
        cal = [a for a in reader.attempts() if a["kind"] == "gesture-calibration"]
    assert cal and all(a["status"] == "failed" for a in cal)
    assert ("test_fraction = 0.3 holds out 1 of repetitions = 1 whole repetitions"
            in cal[0]["outcome"]["reason"])
