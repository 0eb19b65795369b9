"""``handlab power`` opens with the calibration table: of a tiny simulated population of the
gesture study, and of a pilot store too small for a power analysis (then the report is the
calibration alone)."""

from __future__ import annotations

from pathlib import Path

import pandas as pd
import pytest

from handlab.analysis.calibration import CALIBRATION_COLUMNS
from handlab.cli import main

pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[2]


def _replace_once(text: str, old: str, new: str) -> str:
    assert text.count(old) == 1, old
    return text.replace(old, new)


@pytest.fixture(scope="module")
def gesture_power(tmp_path_factory) -> dict:
    folder = tmp_path_factory.mktemp("calibration")
    proto = (ROOT / "protocols/library/gesture-elm.toml").read_text(encoding="utf-8")
    proto = _replace_once(proto, "repetitions = 50", "repetitions = 4")
    (folder / "gesture.toml").write_text(proto, encoding="utf-8")
    script = (ROOT / "sessions/examples/gesture-elm-dry-run.toml").read_text(encoding="utf-8")
    script = _replace_once(script, 'protocol = "../../protocols/library/gesture-elm.toml"',
                           f'protocol = "{folder / "gesture.toml"}"')
    (folder / "session.toml").write_text(script, encoding="utf-8")
    out = folder / "out"
    code = main(["power", str(folder / "session.toml"), "--population", "2", "--n", "2",
                 "--draws", "5", "--workers", "1", "--out", str(out)])
    return {"code": code, "out": out, "folder": folder}


def test_the_report_opens_with_the_calibration(gesture_power):
    out = gesture_power["out"]
    assert gesture_power["code"] == 0
    cal = pd.read_csv(out / "calibration.csv")
    assert list(cal.columns) == CALIBRATION_COLUMNS
    assert set(cal["condition"]) >= {"relaxed", "fist", "pinch"}
    assert (cal["n_subjects"] == 2).all() and (cal["status"] == "ok").all()
    md = (out / "power.md").read_text(encoding="utf-8")
    assert md.index("## Calibration against the paper") < md.index("## Simulated power")
    assert "| accuracy | relaxed | % | 64.90 ± 10.80 [52.62, 72.92] |" in md


def test_a_pilot_too_small_for_power_gets_the_calibration(gesture_power, capsys):
    store = gesture_power["out"].with_name("out.population") / "subjects" / "000001" \
        / "store.sqlite"
    out = gesture_power["folder"] / "pilot"
    assert main(["power", str(store), "--pilot", "--n", "4", "--out", str(out)]) == 0
    assert "calibration only" in capsys.readouterr().out
    assert not (out / "power.csv").exists()
    cal = pd.read_csv(out / "calibration.csv")
    assert (cal["n_subjects"] == 1).all()
    md = (out / "power.md").read_text(encoding="utf-8")
    assert md.index("## Calibration against the paper") < md.index("No power:")
