"""Models saved with a session are stored as data and loaded again without running code from
the store: a blob replaced by a pickle is refused (and never unpickled) with a StoreError that
names the store, session, subject and model and says what to do."""

from __future__ import annotations

import hashlib
import json
import pickle
import re
import sqlite3
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from handlab.models.errors import ModelError
from handlab.models.persist import MAGIC, read_model_header
from handlab.models.synergy import SynergyDecoder
from handlab.sessions.store import Store, StoreError, TrialRecord

SESSION = "model-store"
SUBJECT = "sim-01"
FIXTURES = Path(__file__).resolve().parents[1] / "data" / "models"


def _envelope() -> np.ndarray:
    t = np.linspace(0, 4 * np.pi, 200)
    drives = np.vstack([np.clip(np.sin(t), 0, None), np.clip(-np.sin(t), 0, None)])
    return (np.array([[0.9, 0.2], [0.1, 0.8]]) @ drives).T


def _calibration(angle: float, rows: int) -> dict[str, Any]:
    rng = np.random.default_rng(rows)
    mav = rng.random((rows, 8))
    return {"mav": mav, "activations": rng.random((rows, 4)), "forearm_angle_rad": angle,
            "rest": mav[:3]}


@pytest.fixture
def stored(tmp_path: Path):
    """A store with one completed calibration (a decoder, two calibration data sets and a
    reference force) and one failed attempt whose model must never be loaded."""
    path = tmp_path / "s.sqlite"
    plan = [{"index": i, "subject": SUBJECT, "block": "calibration", "trial": i,
             "kind": "synergy-calibration", "conditions": {}} for i in range(2)]
    decoder = SynergyDecoder(random_state=0).fit(_envelope())
    with Store(path) as store:
        sid = store.create_session(
            name=SESSION, study="model-store", session_text="[session]\n",
            session_sha256=hashlib.sha256(b"s").hexdigest(), protocol_id="p", protocol_text="",
            protocol_sha256=hashlib.sha256(b"").hexdigest(), seed=1, software={},
            devices={}, plan=plan, created_utc="2026-01-01T00:00:00Z", subjects={SUBJECT: None})
        aid = store.begin_attempt(sid, plan[0], 0.0)
        store.finish_attempt(sid, aid, TrialRecord(status="completed", duration_s=1.0, models=[
            ("decoder", "synergy-nmf", {"n_samples": 200}, decoder),
            ("calibration-data@0.0000", "calibration-data", {}, _calibration(0.0, 30)),
            ("calibration-data@1.5708", "calibration-data", {}, _calibration(1.5708, 20)),
            ("reference-force:box", "reference-force", {"f_ref_n": 2.5}, 2.5)]))
        aid = store.begin_attempt(sid, plan[1], 1.0)
        store.finish_attempt(sid, aid, TrialRecord(status="failed", duration_s=1.0))
        yield store, sid, decoder, path


def _replace_blob(path: Path, name: str, blob: bytes) -> None:
    con = sqlite3.connect(path)
    try:
        with con:
            n = con.execute("UPDATE models SET blob=? WHERE name=?", (blob, name)).rowcount
    finally:
        con.close()
    assert n == 1


def test_models_come_back_from_the_store_as_they_were_saved(stored):
    store, sid, decoder, _ = stored
    loaded = store.load_model(sid, SUBJECT, "decoder")
    assert isinstance(loaded, SynergyDecoder) and loaded is not decoder
    np.testing.assert_array_equal(loaded.sigma_input(_envelope()), decoder.sigma_input(_envelope()))
    assert store.load_model(sid, SUBJECT, "reference-force:box") == 2.5
    sets = store.load_models(sid, SUBJECT, "calibration-data")
    assert [d["forearm_angle_rad"] for d in sets] == [0.0, 1.5708]
    for got, rows in zip(sets, (30, 20)):
        want = _calibration(got["forearm_angle_rad"], rows)
        assert list(got) == list(want)
        for key in ("mav", "activations", "rest"):
            np.testing.assert_array_equal(got[key], want[key])


def test_the_store_holds_the_model_format_not_pickles(stored):
    *_, path = stored
    con = sqlite3.connect(path)
    try:
        rows = con.execute("SELECT name, kind, blob FROM models ORDER BY id").fetchall()
    finally:
        con.close()
    kinds = {name: (kind, read_model_header(blob)["kind"]) for name, kind, blob in rows}
    assert kinds == {"decoder": ("synergy-nmf", "synergy-decoder"),
                     "calibration-data@0.0000": ("calibration-data", "calibration-data"),
                     "calibration-data@1.5708": ("calibration-data", "calibration-data"),
                     "reference-force:box": ("reference-force", "float")}
    assert all(blob.startswith(MAGIC) for *_, blob in rows)


def test_an_object_without_a_stored_kind_is_refused_when_the_trial_is_written(stored):
    store, sid, *_ = stored
    entry = {"index": 5, "subject": SUBJECT, "block": "b", "trial": 0, "kind": "k",
             "conditions": {}}
    aid = store.begin_attempt(sid, entry, 3.0)
    with pytest.raises(ModelError, match=r"^model 'notes': a builtins\.set cannot be stored as "
                                         r"data kind 'notes': no stored kind is registered"):
        store.finish_attempt(sid, aid, TrialRecord(status="completed", duration_s=1.0,
                                                   models=[("notes", "notes", {}, {1, 2})]))
    assert store.completed_plan_indices(sid) == {0}       # nothing of that trial was written


class _Planted:
    """Unpickling this creates a file: proof that code from the store ran."""

    def __init__(self, path: Path) -> None:
        self.path = path

    def __reduce__(self) -> tuple[Any, ...]:
        return (Path.write_text, (self.path, "code from the store ran"))


def _pickle_message(path: Path, model: str) -> str:
    return (rf"^store '{re.escape(str(path))}': model '{re.escape(model)}' of subject 'sim-01' "
            rf"in session 'model-store' was stored as a Python pickle, the model format of "
            r"earlier handlab releases; handlab no longer loads pickles, because unpickling runs "
            r"whatever code the stored bytes name\. The model has to be fitted again; to go on, "
            r"run the session again in a new store \(handlab run SESSION\.toml --store "
            r"NEW\.sqlite\): its calibration trial fits the model anew$")


def test_a_pickle_planted_in_the_store_is_refused_without_running(stored, tmp_path):
    store, sid, _, path = stored
    planted = tmp_path / "ran.txt"
    _replace_blob(path, "decoder", pickle.dumps(_Planted(planted), protocol=5))
    with pytest.raises(StoreError, match=_pickle_message(path, "decoder")) as info:
        store.load_model(sid, SUBJECT, "decoder")
    assert isinstance(info.value.__cause__, ModelError)
    assert not planted.exists()


def test_a_pickle_among_several_models_is_refused_naming_that_model(stored, tmp_path):
    store, sid, _, path = stored
    planted = tmp_path / "ran.txt"
    _replace_blob(path, "calibration-data@1.5708", pickle.dumps(_Planted(planted), protocol=2))
    with pytest.raises(StoreError, match=_pickle_message(path, "calibration-data@1.5708")):
        store.load_models(sid, SUBJECT, "calibration-data")
    assert not planted.exists()


def test_a_legacy_pickled_model_is_refused_with_what_to_do(stored):
    store, sid, decoder, path = stored
    _replace_blob(path, "decoder", pickle.dumps(decoder, protocol=5))   # as 0.1.0 stored it
    with pytest.raises(StoreError, match=_pickle_message(path, "decoder")):
        store.load_model(sid, SUBJECT, "decoder")


def test_a_damaged_blob_is_a_store_error_naming_session_subject_and_model(stored):
    store, sid, _, path = stored
    _replace_blob(path, "reference-force:box", b"\x00\x01garbage")
    with pytest.raises(StoreError, match=rf"^store '{re.escape(str(path))}': model "
                                         r"'reference-force:box' of subject 'sim-01' in session "
                                         r"'model-store' is not a stored handlab model: it "
                                         r"starts with b'\\x00\\x01garbag', expected "
                                         r"b'\\x89HLMODEL'$"):
        store.load_model(sid, SUBJECT, "reference-force:box")


EXPECTED = json.loads((FIXTURES / "expected.json").read_text())


@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_a_model_stored_by_0_1_0_loads_through_the_store(stored, name):
    store, sid, _, path = stored
    entry = EXPECTED[name]
    _replace_blob(path, "decoder", (FIXTURES / entry["file"]).read_bytes())
    model = store.load_model(sid, SUBJECT, "decoder")
    call = entry["calls"][0]
    if call["method"] == "float":
        got = float(model)
    elif call["method"] == "[]":
        got = model
        for key in call["args"]:
            got = got[key]
    else:
        got = getattr(model, call["method"])(*[np.asarray(a) if isinstance(a, list) else a
                                               for a in call["args"]])
    np.testing.assert_allclose(np.asarray(got, dtype=float), np.asarray(call["output"], float),
                               rtol=1e-12, atol=1e-14)
