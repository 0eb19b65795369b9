"""Recording metadata: the protocol's per-role ``recording`` tables and the session script's
subject facts, site and device models are validated with messages naming the key; the CSV
export keeps each stream's units and rate (JSON sidecar), the events and the texts."""

from __future__ import annotations

import json
from pathlib import Path

import pandas as pd
import pytest

from handlab.analysis.export import export_csv
from handlab.protocols import LIBRARY_DIR
from handlab.protocols.errors import ProtocolError
from handlab.protocols.loader import load_protocol
from handlab.sessions.runner import run_session
from handlab.sessions.schema import load_session
from handlab.sessions.store import StoreReader

from .bids_short import write_short

MYO = LIBRARY_DIR / "balance.toml"


def _protocol(tmp_path: Path, old: str, new: str) -> Path:
    text = MYO.read_text()
    assert text.count(old) == 1
    path = tmp_path / "p.toml"
    path.write_text(text.replace(old, new))
    return path


def test_counts_without_a_gain_are_refused(tmp_path: Path) -> None:
    path = _protocol(tmp_path, "gain = 10.0                    # uV per count\n", "")
    with pytest.raises(ProtocolError, match=r"roles\.emg.*recording\.gain is missing: the role "
                                            r"stores 'int8' values; give the uV per stored value"):
        load_protocol(path)


def test_one_target_muscle_per_channel(tmp_path: Path) -> None:
    path = _protocol(tmp_path, 'reference = "Bipolar"\n',
                     'reference = "Bipolar"\ntarget_muscles = ["FDS", "EDC"]\n')
    with pytest.raises(ProtocolError, match=r"recording\.target_muscles has 2 entries but "
                                            r"channels = 8; expected one muscle per channel"):
        load_protocol(path)


def test_unknown_power_line_frequency_is_refused(tmp_path: Path) -> None:
    path = _protocol(tmp_path, "power_line_hz = 50 ", "power_line_hz = 55 ")
    with pytest.raises(ProtocolError, match=r"roles\.emg\.recording\.power_line_hz"):
        load_protocol(path)


@pytest.mark.parametrize("facts, message", [
    ('[subjects.facts.sim-01]\nname = "Alice"\n', r"'name' identifies a person: handlab keeps "
                                                   r"subjects pseudonymous"),
    ('[subjects.facts.sim-01]\nbirth_date = "1990-01-01"\n', r"'birth_date' identifies a person"),
    ('[subjects.facts.sim-09]\nage_years = 30\n', r"facts names subject 'sim-09', which is not "
                                                  r"in ids"),
    ('[subjects.facts.sim-01]\nage_years = 300\n', r"subjects\.facts\.sim-01\.age_years"),
    ('[subjects.facts.sim-01]\nsex = "female"\n', r"subjects\.facts\.sim-01\.sex"),
])
def test_subject_facts_are_checked(tmp_path: Path, facts: str, message: str) -> None:
    path = write_short(tmp_path, "force-tracking-dry-run", facts=facts)
    with pytest.raises(ProtocolError, match=message):
        load_session(path)


def test_facts_site_and_device_models_load(tmp_path: Path) -> None:
    facts = ('[subjects.facts.sim-01]\nage_years = 44\nsex = "M"\ngroup = "amputee"\n'
             'amputation = { level = "transradial", side = "left", years_since = 6, '
             'cause = "traumatic" }\n[site]\ninstitution = "Example Lab"\n')
    path = write_short(tmp_path, "force-tracking-dry-run", facts=facts)
    text = path.read_text().replace('emg = { driver = "simulated" }',
                                    'emg = { driver = "simulated", model = "Cerebro", '
                                    'serial_number = "CB-0042" }')
    path.write_text(text)
    s = load_session(path)
    f = s.model.subjects.facts["sim-01"]
    assert (f.age_years, f.amputation.level, f.amputation.years_since) == (44, "transradial", 6)
    assert s.model.site.institution == "Example Lab"
    assert s.model.devices["emg"].serial_number == "CB-0042"


@pytest.fixture(scope="module")
def csv_export(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    tmp = tmp_path_factory.mktemp("csv")
    store = tmp / "s.sqlite"
    run_session(write_short(tmp, "force-tracking-dry-run"), store_path=store)
    out = tmp / "out"
    export_csv(store, out)
    return store, out


@pytest.mark.slow
def test_csv_stream_sidecars_carry_units_and_rate(csv_export: tuple[Path, Path]) -> None:
    store, out = csv_export
    with StoreReader(store) as reader:
        att = next(a for a in reader.attempts() if a["kind"] == "track-force-levels")
        stem = f"{att['plan_index']:03d}-{att['attempt']}-{att['kind']}"
        folder = out / "streams" / att["session"] / att["subject"]
        for name in reader.stream_names(att["id"]):
            stream = reader.stream(att["id"], name)
            side = json.loads((folder / f"{stem}-{name}.json").read_text())
            assert side["rate_hz"] == stream.rate_hz
            assert side["stored_units"] == stream.units
            assert [c["name"] for c in side["columns"]] == ["t_s", *stream.channels]
            assert side["n_samples"] == len(stream.t_s)
        emg = json.loads((folder / f"{stem}-emg.json").read_text())
        assert emg["columns"][1]["units"] == "uV" and emg["columns"][1]["scale_to_units"] == 1e6
        force = json.loads((folder / f"{stem}-fingertip_force.json").read_text())
        assert {c["units"] for c in force["columns"][1:]} == {"N"}


@pytest.mark.slow
def test_csv_export_has_events_and_texts(csv_export: tuple[Path, Path]) -> None:
    store, out = csv_export
    events = pd.read_csv(out / "events.csv", keep_default_na=False)
    with StoreReader(store) as reader:
        stored = reader.events()
        row = reader.sessions()[0]
    assert len(events) == len(stored)
    assert list(events.columns) == ["session", "subject", "plan_index", "attempt", "t_s", "kind",
                                    "text", "data"]
    assert "devices-opened" in set(events["kind"])
    folder = out / "sessions" / row["name"]
    assert (folder / "protocol.toml").read_text() == row["protocol_text"]
    assert (folder / "session.toml").read_text() == row["session_text"]
    assert json.loads((folder / "session.json").read_text())["seed"] == row["seed"]
