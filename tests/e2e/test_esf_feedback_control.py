"""Control of the ESF study's simulated subject: the WESF and WVM advantage must come from
what the subject feels. The first block of the library protocol is run as NESF, as WESF and
as WVM on the same seeds (same subjects, plan indices and world draws); with the stimulator
(the vibration motors) silenced, i.e. every command sent but nothing delivered to the skin,
every grasp ends exactly as under NESF; with the feedback delivered, WESF succeeds more often
than NESF."""

from __future__ import annotations

from pathlib import Path

import pytest

from handlab.analysis.store_io import trials_table
from handlab.devices.sim.drivers import SimStimulator, SimVibrationMotors
from handlab.sessions.prompts import AutoPrompter
from handlab.sessions.runner import run_session
from handlab.sessions.store import StoreReader

pytestmark = pytest.mark.slow
REPS = 4
KEY = ["subject", "object", "repetition"]


def _replace_once(text: str, old: str, new: str) -> str:
    assert text.count(old) == 1, old
    return text.replace(old, new)


def _run(root: Path, library_dir: Path, examples_dir: Path, name: str,
         first_condition: str) -> tuple[list[dict], dict]:
    """Run the study with its first block under ``first_condition``; the first block's rows
    by (subject, object, repetition), and the rig."""
    folder = root / name
    folder.mkdir()
    proto = _replace_once((library_dir / "esf-grasp-sets.toml").read_text(),
                          'condition = ["NESF"]', f'condition = ["{first_condition}"]')
    (folder / "protocol.toml").write_text(proto)
    text = (examples_dir / "esf-grasp-dry-run.toml").read_text()
    text = _replace_once(text, "repetitions = { nesf = 10, wesf = 10, wvm = 10 }",
                         f"repetitions = {{ nesf = {REPS}, wesf = 1, wvm = 1 }}")
    text = _replace_once(text, '"../../protocols/library/esf-grasp-sets.toml"',
                         f'"{folder / "protocol.toml"}"')
    text = _replace_once(text, 'ids = ["sim-01", "sim-02", "amp-01"]', 'ids = ["sim-01", "amp-01"]')
    session = folder / "session.toml"
    session.write_text(text)
    rigs = []

    def prompter(rig):
        rigs.append(rig)
        return AutoPrompter(rig)

    summary = run_session(session, store_path=folder / "store.sqlite", prompter_factory=prompter)
    assert summary.failed == 0
    with StoreReader(folder / "store.sqlite") as reader:
        t = trials_table(reader)
    first = t[t["block"] == "nesf"]
    assert set(first["condition"]) == {first_condition}
    assert len(first) == 2 * 10 * REPS
    rows = first.sort_values(KEY).to_dict("records")
    return rows, rigs[0]


def _silence(monkeypatch: pytest.MonkeyPatch) -> dict:
    """Stimulator and vibration motors whose commands are sent (and kept) but never reach the
    subject's skin: a stimulator with its electrodes unplugged."""
    sent = {"stim": [], "vib": []}

    def stim_write(self, command) -> None:
        self.sent.append(command)
        sent["stim"].append(command)

    def vib_write(self, motor: int, frequency_hz: float) -> None:
        self.sent.append((motor, frequency_hz))
        sent["vib"].append(frequency_hz)

    monkeypatch.setattr(SimStimulator, "_write_channel", stim_write)
    monkeypatch.setattr(SimVibrationMotors, "_write_frequency", vib_write)
    return sent


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory, library_dir: Path, examples_dir: Path) -> dict:
    root = tmp_path_factory.mktemp("esf-control")
    dirs = (library_dir, examples_dir)
    out = {"NESF": _run(root, *dirs, "nesf", "NESF")[0],
           "WESF": _run(root, *dirs, "wesf", "WESF")[0]}
    mp = pytest.MonkeyPatch()
    try:
        sent = _silence(mp)
        out["WESF-silent"] = _run(root, *dirs, "wesf-silent", "WESF")[0]
        out["stim_sent"] = list(sent["stim"])
        out["WVM-silent"] = _run(root, *dirs, "wvm-silent", "WVM")[0]
        out["vib_sent"] = list(sent["vib"])
    finally:
        mp.undo()
    return out


def _ratio(rows: list[dict]) -> float:
    return sum(int(r["success"]) for r in rows) / len(rows)


@pytest.mark.parametrize("silent, sent_key", [("WESF-silent", "stim_sent"),
                                              ("WVM-silent", "vib_sent")])
def test_silenced_feedback_gives_the_nesf_outcome_grasp_for_grasp(runs: dict, silent: str,
                                                                  sent_key: str) -> None:
    # the trial did command feedback, the subject felt none of it
    assert any(getattr(c, "frequency_hz", c) > 0 for c in runs[sent_key])
    nesf, ctrl = runs["NESF"], runs[silent]
    assert [tuple(r[k] for k in KEY) for r in ctrl] == [tuple(r[k] for k in KEY) for r in nesf]
    for a, b in zip(nesf, ctrl):
        assert (b["outcome"], b["success"]) == (a["outcome"], a["success"]), (a, b)
        assert b["closure"] == pytest.approx(a["closure"], abs=1e-12), (a, b)
    assert _ratio(ctrl) == _ratio(nesf)


def test_delivered_feedback_beats_nesf_on_the_same_seeds(runs: dict) -> None:
    nesf, wesf = runs["NESF"], runs["WESF"]
    assert _ratio(wesf) > _ratio(nesf) + 0.15
    # grasps that changed did so because the subject stopped elsewhere
    changed = [(a, b) for a, b in zip(nesf, wesf) if a["success"] != b["success"]]
    assert changed and all(a["closure"] != b["closure"] for a, b in changed)
    for who in ("sim-01", "amp-01"):
        n = [r for r in nesf if r["subject"] == who]
        w = [r for r in wesf if r["subject"] == who]
        assert _ratio(w) > _ratio(n), who
