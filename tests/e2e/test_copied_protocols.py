"""A study is its protocol file: every library protocol, copied under a new id with other factor
levels (and a shorter schedule), validates, runs on simulated subjects and gets the full report
of the study it came from, with tables built from the copy's own levels."""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path

import pytest

from handlab.cli import main
from handlab.protocols import LIBRARY_DIR
from handlab.sessions import EXAMPLES_DIR

pytestmark = pytest.mark.slow


@dataclass(frozen=True)
class Copy:
    """A library protocol copied with ``edits`` (old text -> new text, each replaced wherever it
    stands, at least once), run by its example session with other ``subjects`` and a
    ``schedule`` table; the report must contain every text of ``expect``."""

    library: str
    example: str
    new_id: str
    edits: tuple[tuple[str, str], ...]
    subjects: tuple[str, ...]
    expect: tuple[str, ...]
    schedule: str = ""
    absent: tuple[str, ...] = field(default=())


ANGLES = "[0.0, 0.7853981633974483, 1.5707963267948966]"
ESF_OBJECTS = '["G1", "G2", "G3", "G4", "G5", "G6", "G7", "H1", "H2", "P1"]'

COPIES = [
    Copy("force-level-tracking", "force-tracking-dry-run", "force-level-tracking-4lv",
         (("levels_n = [0.2, 0.4, 0.6]", "levels_n = [0.2, 0.3, 0.4, 0.5]"),
          ("level_duration_s = 100", "level_duration_s = 8"),
          ("rest_after_s = 600", "rest_after_s = 2"),
          ('object = ["box", "cylinder", "sphere"]', 'object = ["box", "sphere"]')),
         ("sim-01", "sim-02", "sim-03"),
         ("| box | 0.3 N |", "| sphere | 0.5 N |", "settling time", "Mauchly"),
         absent=("cylinder",)),
    Copy("target-acquisition", "target-acquisition-dry-run", "target-acquisition-2d",
         (("distance = [0.5, 0.75, 1.0]", "distance = [0.4, 0.8]"),
          ("n_targets = 16", "n_targets = 8")),
         ("sim-01", "sim-02", "sim-03"),
         ("3 subjects x 2 decoders x 2 distances x 8 targets", "NMF + LR", "80 % distance")),
    Copy("balance", "balance-dry-run", "balance-2-angles",
         ((f"angle_rad = {ANGLES}", "angle_rad = [0.0, 1.5707963267948966]"),),
         ("sim-01", "sim-02", "sim-03"), ("| γ ≈ 0 |", "| γ ≈ π/2 |"), absent=("π/4",)),
    Copy("aan-grasp", "aan-grasp-dry-run", "aan-grasp-2-objects",
         (('object = ["soft-bottle", "thin-book", "bottle", "thick-box"]',
           'object = ["bottle", "thick-box"]'),),
         ("sim-01", "sim-02"), ("thick-box", "MSE"), absent=("thin-book", "soft-bottle")),
    Copy("esf-grasp-sets", "esf-grasp-dry-run", "esf-grasp-3-objects",
         ((ESF_OBJECTS, '["G1", "H1", "P1"]'),),
         ("sim-01", "amp-01"), ("| G1 | grasp |", "| H1 |", "| P1 |", "WESF"),
         schedule='[schedule]\nrepetitions = { nesf = 3, wesf = 3, wvm = 3 }\n',
         absent=("G7",)),
    Copy("gesture-elm", "gesture-elm-dry-run", "gesture-elm-2-gestures",
         (('gesture = ["relaxed", "fist", "pinch"]', 'gesture = ["fist", "pinch"]'),
          ("repetitions = 50", "repetitions = 5"), ("repetitions = 10 ", "repetitions = 4 ")),
         ("sim-01", "sim-02"), ("FIST - 1", "PINCH - 2", "| 20 |")),
    Copy("motion-patterns-svm", "motion-patterns-svm-dry-run", "motion-patterns-6",
         (("record_s = 5.0, prepare_s = 2.0 }",
           "record_s = 2.0, prepare_s = 0.5, patterns = [1, 2, 7, 10, 15, 26] }"),),
         ("sim-01",), ("| pattern | 1 | 2 | 7 | 10 | 15 | 26 |", "(I,III)", "(II,III)"),
         schedule=('[schedule]\nrepetitions = { assembly-1 = 2, assembly-2 = 1, '
                   'assembly-3 = 1, assembly-4 = 1 }\n')),
]


def _write_copy(tmp_path: Path, c: Copy) -> Path:
    text = (LIBRARY_DIR / f"{c.library}.toml").read_text()
    text = text.replace(f'id = "{c.library}"', f'id = "{c.new_id}"', 1)
    for old, new in c.edits:
        assert old in text, f"{old!r} not in {c.library}.toml"
        text = text.replace(old, new)
    proto = tmp_path / f"{c.new_id}.toml"
    proto.write_text(text)
    session = (EXAMPLES_DIR / f"{c.example}.toml").read_text()
    session = re.sub(r'(?m)^protocol = ".*"$', f'protocol = "{proto}"', session)
    session = re.sub(r'(?m)^id = ".*"$', f'id = "{c.new_id}-run"', session)
    session = re.sub(r'(?m)^ids = \[.*\]$', "ids = [" + ", ".join(f'"{s}"' for s in c.subjects)
                     + "]", session)
    session = session.split("\n[schedule]")[0].rstrip("\n") + "\n\n" + c.schedule
    path = tmp_path / f"{c.new_id}-run.toml"
    path.write_text(session)
    return path


@pytest.mark.parametrize("copy", COPIES, ids=[c.library for c in COPIES])
def test_copied_protocol_gets_the_full_report(tmp_path: Path, copy: Copy,
                                              capsys: pytest.CaptureFixture) -> None:
    session = _write_copy(tmp_path, copy)
    assert main(["validate", str(session)]) == 0
    assert f"runs protocol '{copy.new_id}'" in capsys.readouterr().out
    store, out = tmp_path / "copy.sqlite", tmp_path / "report"
    assert main(["run", str(session), "--store", str(store), "-q", "--report", str(out)]) == 0
    md = (out / "report.md").read_text()
    assert copy.new_id in md
    tables = [line for line in md.splitlines() if line.startswith("|")]
    assert len(tables) > 3, "the report has no tables"
    for text in copy.expect:
        assert text in md, f"{text!r} missing from the report of {copy.new_id}"
    for text in copy.absent:
        assert text not in md, f"{text!r} (a level the copy dropped) is in the report"
    assert (out / "report.html").is_file() and list((out / "figures").glob("*.png"))
