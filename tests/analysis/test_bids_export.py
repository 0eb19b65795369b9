"""BIDS export: every study's dry run exports as a dataset the official validator accepts with
zero errors, and reads back (BDF samples, rates, channel names, event onsets) to the store's
values within the writer's quantisation; an aborted attempt is exported as such."""

from __future__ import annotations

import csv
import gzip
import json
from pathlib import Path

import edfio
import numpy as np
import pytest

from handlab.analysis.bids import export_bids, run_validator
from handlab.cli import main
from handlab.sessions.runner import run_session
from handlab.sessions.store import Store, StoreReader, TrialRecord

from .bids_short import examples, write_short

pytestmark = pytest.mark.slow

FACTS = ('[subjects.facts.@ID@]\nage_years = 31\nsex = "F"\nhandedness = "R"\n'
         'tested_side = "right"\ntested_side_is = "dominant"\n')


def _store(tmp: Path, example: str) -> Path:
    src = write_short(tmp, example)
    subject = src.read_text().split('ids = ["', 1)[1].split('"', 1)[0]
    path = write_short(tmp, example, facts=FACTS.replace("@ID@", subject))
    store = tmp / f"{example}.sqlite"
    run_session(path, store_path=store)
    return store


@pytest.fixture(scope="module", params=examples())
def study_store(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory
                ) -> Path:
    return _store(tmp_path_factory.mktemp(request.param), request.param)


def _read_tsv(path: Path) -> list[dict[str, str]]:
    with open(path, newline="", encoding="utf-8") as f:
        return list(csv.DictReader(f, delimiter="\t"))


def test_every_study_exports_a_valid_bids_dataset(study_store: Path, tmp_path: Path) -> None:
    out = tmp_path / "bids"
    assert main(["export", str(study_store), "--format", "bids", "--out", str(out)]) == 0
    result = run_validator(out)
    assert result.errors == [], result.summary()
    desc = json.loads((out / "dataset_description.json").read_text())
    assert desc["BIDSVersion"].startswith("1.11")
    participants = _read_tsv(out / "participants.tsv")
    assert len(participants) == 1
    p = participants[0]
    assert (p["age"], p["sex"], p["handedness"], p["tested_side"]) == ("31.0", "F", "R", "right")
    assert p["simulated"] == "true"
    for name in ("README", "CHANGES", "participants.json"):
        assert (out / name).is_file()
    session = next((out / "sourcedata" / "handlab").iterdir())
    with StoreReader(study_store) as reader:
        row = reader.sessions()[0]
        assert (session / "protocol.toml").read_text() == row["protocol_text"]
        assert (session / "session.toml").read_text() == row["session_text"]
        n_attempts = len(reader.attempts())
    scans = _read_tsv(next(out.glob("sub-*/ses-*/*_scans.tsv")))
    assert len(scans) == n_attempts
    assert {s["status"] for s in scans} == {"completed"}
    assert (out / "derivatives" / "handlab" / "trials.tsv").is_file()


@pytest.fixture(scope="module")
def force_store(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The short force-tracking dry run plus an aborted attempt holding 0.5 s of EMG."""
    tmp = tmp_path_factory.mktemp("force")
    path = _store(tmp, "force-tracking-dry-run")
    with Store(path) as store:
        sid, _ = store.find_session("force-tracking-dry-run-short")
        entry = {"index": 99, "subject": "sim-01", "block": "extra", "trial": 0,
                 "kind": "track-force-levels", "conditions": {"object": "box"}}
        aid = store.begin_attempt(sid, entry, 5000.0)
        emg = np.linspace(-1e-4, 1e-4, 1000, dtype=np.float32).reshape(500, 2)
        t = 5000.0 + np.arange(500) / 1000.0
        store.finish_attempt(sid, aid, TrialRecord(
            status="aborted", duration_s=0.5, outcome={"reason": "emergency stop"},
            events=[(5000.25, "fault", "emergency stop", None)],
            streams=[("emg", emg, t, "V", ["flexor digitorum superficialis",
                                           "extensor digitorum communis"], 1000.0)]))
    return path


@pytest.fixture(scope="module")
def force_bids(force_store: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("force-bids") / "bids"
    export_bids(force_store, out)
    return out


def test_bdf_reads_back_to_the_stored_samples(force_store: Path, force_bids: Path) -> None:
    with StoreReader(force_store) as reader:
        attempts = [a for a in reader.attempts() if "emg" in reader.stream_names(a["id"])]
        assert attempts
        for run, att in enumerate(reader.attempts(), start=1):
            if att not in attempts:
                continue
            stem = (f"sub-sim01_ses-forcetrackingdryrunshort_task-forceleveltracking_"
                    f"run-{run}")
            folder = force_bids / "sub-sim01" / "ses-forcetrackingdryrunshort" / "emg"
            stream = reader.stream(att["id"], "emg")
            bdf = edfio.read_bdf(folder / f"{stem}_emg.bdf")
            channels = _read_tsv(folder / f"{stem}_channels.tsv")
            sidecar = json.loads((folder / f"{stem}_emg.json").read_text())
            assert sidecar["SamplingFrequency"] == stream.rate_hz == 1000.0
            assert sidecar["PowerLineFrequency"] == 50
            assert sidecar["EMGChannelCount"] == 2
            assert [c["name"] for c in channels] == ["EMG0", "EMG1"]
            for c, label in zip(channels, stream.channels):
                assert repr(label) in c["description"]
                assert c["units"] == "uV"
            for j, sig in enumerate(bdf.signals):
                assert sig.label == channels[j]["name"]
                assert sig.sampling_frequency == pytest.approx(1000.0, rel=1e-12)
                assert sig.physical_dimension == "uV"
                lo, hi = sig.physical_range
                step = (hi - lo) / (2 ** 24 - 1)
                expected = stream.data[:, j].astype(np.float64) * 1e6
                assert len(sig.data) == len(expected)
                np.testing.assert_allclose(sig.data, expected, rtol=0, atol=step)
            events = _read_tsv(folder / f"{stem}_events.tsv")
            trial = next(e for e in events if e["trial_type"] == "trial")
            assert float(trial["onset"]) == pytest.approx(att["started_s"] - stream.t_s[0],
                                                          abs=1e-9)
            end = att["started_s"] + att["duration_s"]
            stored = reader.events(att["id"]) + [    # session events during the attempt too
                e for e in reader.events() if e["attempt_id"] is None
                and e["session_id"] == att["session_id"] and att["started_s"] <= e["t_s"] <= end]
            onsets = sorted(float(e["onset"]) for e in events
                            if e["trial_type"] not in ("trial", "trial-aborted",
                                                       "stream-sample"))
            want = sorted(float(e["t_s"]) - float(stream.t_s[0]) for e in stored)
            np.testing.assert_allclose(onsets, want, atol=1e-9)


def test_physio_streams_keep_units_rates_and_values(force_store: Path, force_bids: Path) -> None:
    with StoreReader(force_store) as reader:
        att = next(a for a in reader.attempts() if a["kind"] == "track-force-levels")
        run = [a["id"] for a in reader.attempts()].index(att["id"]) + 1
        force = reader.stream(att["id"], "fingertip_force")
        emg_t0 = reader.stream(att["id"], "emg").t_s[0]
    base = (force_bids / "sub-sim01" / "ses-forcetrackingdryrunshort" / "emg" /
            f"sub-sim01_ses-forcetrackingdryrunshort_task-forceleveltracking_run-{run}"
            "_recording-fingertipforce_physio")
    meta = json.loads(base.with_suffix(".json").read_text())
    assert meta["SamplingFrequency"] == force.rate_hz
    assert meta["Columns"] == force.channels
    assert meta["thumb_z"]["Units"] == "N"
    assert meta["StartTime"] == pytest.approx(force.t_s[0] - emg_t0, abs=1e-12)
    with gzip.open(base.with_name(base.name + ".tsv.gz"), "rt") as f:
        values = np.loadtxt(f, delimiter="\t", ndmin=2)
    np.testing.assert_array_equal(values, force.data)


def test_aborted_attempt_is_exported_as_aborted(force_bids: Path) -> None:
    ses = force_bids / "sub-sim01" / "ses-forcetrackingdryrunshort"
    scans = _read_tsv(ses / "sub-sim01_ses-forcetrackingdryrunshort_scans.tsv")
    aborted = [s for s in scans if s["status"] == "aborted"]
    assert len(aborted) == 1 and aborted[0]["block"] == "extra"
    stem = aborted[0]["filename"].split("/")[1].replace("_emg.bdf", "")
    sidecar = json.loads((ses / "emg" / f"{stem}_emg.json").read_text())
    assert sidecar["SubjectArtefactDescription"].startswith("attempt aborted: this run is not "
                                                            "a complete trial (emergency stop)")
    events = _read_tsv(ses / "emg" / f"{stem}_events.tsv")
    kinds = [e["trial_type"] for e in events]
    assert "trial-aborted" in kinds and "fault" in kinds
    assert next(e for e in events if e["trial_type"] == "trial")["status"] == "aborted"
    assert all(c["status"] == "bad" for c in _read_tsv(ses / "emg" / f"{stem}_channels.tsv"))
    assert run_validator(force_bids).errors == []
