"""End to end: a shortened dry run of the smart-glove gesture study (paper 003), its export and
report, and a hand-over run in which a recognised pinch releases the gripper."""

from __future__ import annotations

import csv
import re
from pathlib import Path

import pytest

from sessions.cli import main
from sessions.store import StoreReader

from .conftest import EXAMPLES, LIBRARY

pytestmark = pytest.mark.slow

REPS = 20          # the library protocol has 50 per gesture; 20 keep the run short


def _session(folder: Path, protocol_text: str, ids: str = '"sim-01", "sim-02", "sim-03"') -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    proto = folder / "gesture-short.toml"
    proto.write_text(protocol_text)
    text = (EXAMPLES / "gesture-elm-dry-run.toml").read_text()
    text = text.replace('"../../protocols/library/gesture-elm.toml"', f'"{proto}"')
    text = re.sub(r"ids = \[.*\]", f"ids = [{ids}]", text)
    path = folder / "session.toml"
    path.write_text(text)
    return path


def _short_protocol() -> str:
    text = (LIBRARY / "gesture-elm.toml").read_text()
    assert text.count("repetitions = 50") == 1
    return text.replace("repetitions = 50", f"repetitions = {REPS}")


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("gesture")
    session = _session(root, _short_protocol())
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


def test_relaxed_is_the_least_accurate_gesture(run: dict[str, Path]) -> None:
    rows = _rows(run)
    acc = {g: sum(int(r["correct"]) for r in rows if r["gesture"] == g) /
           sum(1 for r in rows if r["gesture"] == g) for g in ("relaxed", "fist", "pinch")}
    assert acc["relaxed"] < acc["fist"] and acc["relaxed"] < acc["pinch"]
    assert acc["pinch"] == 1.0
    assert 0.3 < acc["relaxed"] < 0.95      # wrong far more often than the others, not always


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
    assert re.search(r"\| all users \| \d+\.\d\d % \| \d+\.\d\d % \| 100\.00 % \|", md)
    assert "| prompted | relaxed | fist | pinch | n |" in md
    assert "Least accurate gesture over all users: relaxed" in md
    assert "## Gripper commands" in md
    assert (run["report"] / "report.html").stat().st_size > 2000
    assert (run["report"] / "figures" / "confusion_matrix.png").stat().st_size > 5000


def test_handover_releases_on_a_recognised_pinch(tmp_path: Path) -> None:
    text = (LIBRARY / "gesture-elm.toml").read_text().replace("repetitions = 5 ",
                                                              "repetitions = 2 ")
    start = text.index('id = "recognition"')
    block = ('id = "handover"\nrepetitions = 3\n[[blocks.trials]]\nkind = "gesture"\n'
             'gesture = "pinch"\nhandover = true\n\n[analysis]\nmetrics = []\n')
    session = _session(tmp_path, text[:start] + block, ids='"sim-01"')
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
