"""The trial store: one SQLite database (WAL) per study.

Layout
------
``meta``        key/value facts about the store (schema version).
``sessions``    one row per run of a session script: its text and hash, the protocol text and
                hash, seed, software versions, the expanded plan (JSON) and status.
``subjects``    pseudonymous ids per session, with the simulated profile where there is one.
``attempts``    one row per attempt at a plan entry; inserted as ``running`` when the trial
                starts (its own small transaction) and completed in one transaction with all
                its data when it ends. After a crash the ``running`` row is marked ``aborted``.
``results``     the trial's result rows (e.g. one per force level) as JSON.
``events``      timestamped events and experimenter prompts with their answers.
``streams``     raw and derived streams in chunks: float32/float64 sample blocks with their
                timestamps (regular streams store ``t0`` and ``rate_hz`` only).
``models``      trained decoders saved with the session that trained them.

Every time is on the session clock in seconds (``*_s``); wall-clock UTC appears only in
``sessions.created_utc`` and never in exports.
"""

from __future__ import annotations

import json
import pickle
import sqlite3
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .errors import StoreError

# StoreError is defined in sessions.errors; it is re-exported here for the store's callers
__all__ = ["StoreError", "Store", "StoreReader", "TrialRecord", "StreamData", "SCHEMA_VERSION"]

SCHEMA_VERSION = 1
CHUNK_SAMPLES = 10_000

_SCHEMA = """
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS sessions (
    id INTEGER PRIMARY KEY,
    name TEXT NOT NULL UNIQUE,
    study TEXT NOT NULL,
    session_text TEXT NOT NULL, session_sha256 TEXT NOT NULL,
    protocol_id TEXT NOT NULL, protocol_text TEXT NOT NULL, protocol_sha256 TEXT NOT NULL,
    seed INTEGER NOT NULL,
    software TEXT NOT NULL,
    devices TEXT NOT NULL,
    plan TEXT NOT NULL,
    created_utc TEXT NOT NULL,
    status TEXT NOT NULL
);
CREATE TABLE IF NOT EXISTS subjects (
    session_id INTEGER NOT NULL REFERENCES sessions(id),
    subject TEXT NOT NULL,
    profile TEXT,
    PRIMARY KEY (session_id, subject)
);
CREATE TABLE IF NOT EXISTS attempts (
    id INTEGER PRIMARY KEY,
    session_id INTEGER NOT NULL REFERENCES sessions(id),
    plan_index INTEGER NOT NULL,
    attempt INTEGER NOT NULL,
    subject TEXT NOT NULL, block TEXT NOT NULL, trial INTEGER NOT NULL, kind TEXT NOT NULL,
    conditions TEXT NOT NULL,
    status TEXT NOT NULL CHECK (status IN ('running', 'completed', 'failed', 'aborted')),
    started_s REAL NOT NULL, duration_s REAL,
    outcome TEXT, summary TEXT,
    UNIQUE (session_id, plan_index, attempt)
);
CREATE TABLE IF NOT EXISTS results (
    attempt_id INTEGER NOT NULL REFERENCES attempts(id),
    row INTEGER NOT NULL,
    data TEXT NOT NULL,
    PRIMARY KEY (attempt_id, row)
);
CREATE TABLE IF NOT EXISTS events (
    id INTEGER PRIMARY KEY,
    session_id INTEGER NOT NULL REFERENCES sessions(id),
    attempt_id INTEGER REFERENCES attempts(id),
    t_s REAL NOT NULL, kind TEXT NOT NULL, text TEXT NOT NULL, data TEXT
);
CREATE TABLE IF NOT EXISTS streams (
    attempt_id INTEGER NOT NULL REFERENCES attempts(id),
    name TEXT NOT NULL, chunk INTEGER NOT NULL,
    n_samples INTEGER NOT NULL, n_channels INTEGER NOT NULL,
    dtype TEXT NOT NULL, units TEXT NOT NULL, channels TEXT NOT NULL,
    t0_s REAL NOT NULL, rate_hz REAL, timestamps BLOB, data BLOB NOT NULL,
    PRIMARY KEY (attempt_id, name, chunk)
);
CREATE TABLE IF NOT EXISTS models (
    id INTEGER PRIMARY KEY,
    session_id INTEGER NOT NULL REFERENCES sessions(id),
    attempt_id INTEGER NOT NULL REFERENCES attempts(id),
    subject TEXT NOT NULL, name TEXT NOT NULL, kind TEXT NOT NULL,
    params TEXT NOT NULL, blob BLOB NOT NULL
);
CREATE INDEX IF NOT EXISTS attempts_by_session ON attempts (session_id, plan_index);
CREATE INDEX IF NOT EXISTS events_by_attempt ON events (attempt_id);
"""


@dataclass
class StreamData:
    """A stream of one attempt: ``data`` (n_samples, n_channels) and ``t_s`` (n_samples,)."""

    name: str
    data: np.ndarray
    t_s: np.ndarray
    units: str
    channels: list[str]
    rate_hz: float | None


@dataclass
class TrialRecord:
    """What a finished trial hands to the store in one transaction."""

    status: str
    duration_s: float
    outcome: dict[str, Any] = field(default_factory=dict)
    summary: dict[str, Any] = field(default_factory=dict)
    results: list[dict[str, Any]] = field(default_factory=list)
    events: list[tuple[float, str, str, dict[str, Any] | None]] = field(default_factory=list)
    streams: list[tuple[str, np.ndarray, np.ndarray, str, list[str], float | None]] = field(
        default_factory=list)
    models: list[tuple[str, str, dict[str, Any], Any]] = field(default_factory=list)


def _connect(path: Path, *, readonly: bool) -> sqlite3.Connection:
    if readonly:
        if path.is_dir():
            raise StoreError(f"{str(path)!r} is a folder; expected a handlab store file "
                             "(the .sqlite file written by handlab run)")
        if not path.is_file():
            raise StoreError(f"store {str(path)!r} does not exist; run a session first "
                             "(handlab run SESSION.toml --store PATH)")
        con = sqlite3.connect(f"file:{path}?mode=ro", uri=True)
    else:
        path.parent.mkdir(parents=True, exist_ok=True)
        con = sqlite3.connect(path, isolation_level=None)
        con.execute("PRAGMA journal_mode=WAL")
        con.execute("PRAGMA synchronous=NORMAL")
    con.execute("PRAGMA foreign_keys=ON")
    try:
        con.execute("SELECT count(*) FROM sqlite_master").fetchone()
    except sqlite3.DatabaseError as exc:
        con.close()
        raise StoreError(f"{str(path)!r} is not a handlab store ({exc})") from None
    return con


def _is_regular(t: np.ndarray, rate_hz: float | None) -> bool:
    if rate_hz is None or len(t) == 0:
        return False
    expected = t[0] + np.arange(len(t)) / rate_hz
    return bool(np.max(np.abs(t - expected)) < 1e-9)


class Store:
    """Write side of the store, used by the session runner.

    Parameters
    ----------
    path : str or Path
        The SQLite file; created with its parent folders when missing.
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self._con = _connect(self.path, readonly=False)
        self._con.executescript(_SCHEMA)
        row = self._con.execute("SELECT value FROM meta WHERE key='schema_version'").fetchone()
        if row is None:
            self._con.execute("INSERT INTO meta VALUES ('schema_version', ?)", (str(SCHEMA_VERSION),))
        elif int(row[0]) != SCHEMA_VERSION:
            raise StoreError(f"store {str(self.path)!r} has schema {row[0]}; this handlab "
                             f"writes schema {SCHEMA_VERSION}")

    def close(self) -> None:
        self._con.close()

    def __enter__(self) -> "Store":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- sessions ---------------------------------------------------------------------------

    def find_session(self, name: str) -> tuple[int, str] | None:
        row = self._con.execute("SELECT id, status FROM sessions WHERE name=?", (name,)).fetchone()
        return None if row is None else (row[0], row[1])

    def create_session(self, *, name: str, study: str, session_text: str, session_sha256: str,
                       protocol_id: str, protocol_text: str, protocol_sha256: str, seed: int,
                       software: dict[str, str], devices: dict[str, Any],
                       plan: list[dict[str, Any]], created_utc: str,
                       subjects: dict[str, dict[str, Any] | None]) -> int:
        """Insert the session with its expanded plan, before any trial runs."""
        with self._con:
            self._con.execute("BEGIN")
            cur = self._con.execute(
                "INSERT INTO sessions (name, study, session_text, session_sha256, protocol_id, "
                "protocol_text, protocol_sha256, seed, software, devices, plan, created_utc, status)"
                " VALUES (?,?,?,?,?,?,?,?,?,?,?,?, 'running')",
                (name, study, session_text, session_sha256, protocol_id, protocol_text,
                 protocol_sha256, seed, json.dumps(software, sort_keys=True),
                 json.dumps(devices, sort_keys=True), json.dumps(plan), created_utc))
            sid = int(cur.lastrowid)
            self._con.executemany(
                "INSERT INTO subjects VALUES (?,?,?)",
                [(sid, s, None if p is None else json.dumps(p, sort_keys=True))
                 for s, p in subjects.items()])
        return sid

    def set_session_status(self, session_id: int, status: str) -> None:
        self._con.execute("UPDATE sessions SET status=? WHERE id=?", (status, session_id))

    def session_row(self, session_id: int) -> dict[str, Any]:
        cur = self._con.execute("SELECT * FROM sessions WHERE id=?", (session_id,))
        names = [d[0] for d in cur.description]
        return dict(zip(names, cur.fetchone()))

    def completed_plan_indices(self, session_id: int) -> set[int]:
        rows = self._con.execute(
            "SELECT plan_index FROM attempts WHERE session_id=? AND status='completed'",
            (session_id,))
        return {r[0] for r in rows}

    def last_completed_end_s(self, session_id: int) -> float:
        """Session time at which the last completed attempt ended (0 when none has)."""
        row = self._con.execute(
            "SELECT max(started_s + duration_s) FROM attempts WHERE session_id=? AND "
            "status='completed'", (session_id,)).fetchone()
        return 0.0 if row[0] is None else float(row[0])

    def mark_running_aborted(self, session_id: int, reason: str) -> list[int]:
        """Mark attempts left ``running`` (by a crash) as aborted; return their plan indices."""
        rows = self._con.execute(
            "SELECT id, plan_index FROM attempts WHERE session_id=? AND status='running'",
            (session_id,)).fetchall()
        with self._con:
            self._con.execute("BEGIN")
            for aid, _ in rows:
                self._con.execute(
                    "UPDATE attempts SET status='aborted', outcome=? WHERE id=?",
                    (json.dumps({"reason": reason}), aid))
        return [r[1] for r in rows]

    # -- attempts ---------------------------------------------------------------------------

    def begin_attempt(self, session_id: int, entry: dict[str, Any], started_s: float) -> int:
        """Record that a trial has started (committed at once, so a crash leaves a trace)."""
        n = self._con.execute(
            "SELECT count(*) FROM attempts WHERE session_id=? AND plan_index=?",
            (session_id, entry["index"])).fetchone()[0]
        cur = self._con.execute(
            "INSERT INTO attempts (session_id, plan_index, attempt, subject, block, trial, kind, "
            "conditions, status, started_s) VALUES (?,?,?,?,?,?,?,?, 'running', ?)",
            (session_id, entry["index"], n + 1, entry["subject"], entry["block"], entry["trial"],
             entry["kind"], json.dumps(entry["conditions"], sort_keys=True), started_s))
        return int(cur.lastrowid)

    def finish_attempt(self, session_id: int, attempt_id: int, record: TrialRecord) -> None:
        """Write everything the trial produced and its status in one transaction."""
        con = self._con
        with con:
            con.execute("BEGIN")
            con.execute(
                "UPDATE attempts SET status=?, duration_s=?, outcome=?, summary=? WHERE id=?",
                (record.status, record.duration_s, json.dumps(record.outcome, sort_keys=True),
                 json.dumps(record.summary, sort_keys=True), attempt_id))
            con.executemany("INSERT INTO results VALUES (?,?,?)",
                            [(attempt_id, i, json.dumps(r, sort_keys=True))
                             for i, r in enumerate(record.results)])
            con.executemany(
                "INSERT INTO events (session_id, attempt_id, t_s, kind, text, data) "
                "VALUES (?,?,?,?,?,?)",
                [(session_id, attempt_id, t, k, txt, None if d is None else json.dumps(d, sort_keys=True))
                 for t, k, txt, d in record.events])
            for name, data, t, units, channels, rate in record.streams:
                self._write_stream(attempt_id, name, data, t, units, channels, rate)
            for name, kind, params, obj in record.models:
                con.execute(
                    "INSERT INTO models (session_id, attempt_id, subject, name, kind, params, blob) "
                    "SELECT session_id, id, subject, ?, ?, ?, ? FROM attempts WHERE id=?",
                    (name, kind, json.dumps(params, sort_keys=True),
                     pickle.dumps(obj, protocol=5), attempt_id))

    def _write_stream(self, attempt_id: int, name: str, data: np.ndarray, t: np.ndarray,
                      units: str, channels: list[str], rate_hz: float | None) -> None:
        data = np.asarray(data)
        if data.ndim == 1:
            data = data[:, None]
        t = np.asarray(t, dtype=np.float64)
        if len(t) != len(data):
            raise StoreError(f"stream {name!r}: {len(data)} samples but {len(t)} timestamps")
        dtype = "float32" if data.dtype == np.float32 else "float64"
        data = np.ascontiguousarray(data, dtype=dtype)
        regular = _is_regular(t, rate_hz)
        rows = []
        for k, start in enumerate(range(0, max(len(data), 1), CHUNK_SAMPLES)):
            part = data[start:start + CHUNK_SAMPLES]
            ts = t[start:start + CHUNK_SAMPLES]
            t0 = float(ts[0]) if len(ts) else 0.0
            rows.append((attempt_id, name, k, len(part), data.shape[1], dtype, units,
                         json.dumps(channels), t0, rate_hz if regular else None,
                         None if regular else ts.tobytes(), part.tobytes()))
        self._con.executemany("INSERT INTO streams VALUES (?,?,?,?,?,?,?,?,?,?,?,?)", rows)

    def add_event(self, session_id: int, t_s: float, kind: str, text: str,
                  data: dict[str, Any] | None = None) -> None:
        """An event outside any trial (committed at once)."""
        self._con.execute(
            "INSERT INTO events (session_id, attempt_id, t_s, kind, text, data) VALUES (?,?,?,?,?,?)",
            (session_id, None, t_s, kind, text, None if data is None else json.dumps(data)))

    def load_models(self, session_id: int, subject: str, prefix: str) -> list[Any]:
        """Every model of ``subject`` in this session whose name starts with ``prefix``,
        from completed attempts, oldest first."""
        rows = self._con.execute(
            "SELECT m.blob FROM models m JOIN attempts a ON a.id = m.attempt_id "
            "WHERE m.session_id=? AND m.subject=? AND substr(m.name, 1, ?)=? "
            "AND a.status='completed' ORDER BY m.id", (session_id, subject, len(prefix), prefix))
        return [pickle.loads(r[0]) for r in rows]

    def load_model(self, session_id: int, subject: str, name: str) -> Any:
        """The most recent model ``name`` trained for ``subject`` in this session."""
        row = self._con.execute(
            "SELECT m.blob FROM models m JOIN attempts a ON a.id = m.attempt_id "
            "WHERE m.session_id=? AND m.subject=? AND m.name=? AND a.status='completed' "
            "ORDER BY m.id DESC LIMIT 1", (session_id, subject, name)).fetchone()
        if row is None:
            raise StoreError(f"no model {name!r} for subject {subject!r} in this session; "
                             "the calibration trial must run first")
        return pickle.loads(row[0])


class StoreReader:
    """Read side of the store, used by analysis and export (opens read-only)."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self._con = _connect(self.path, readonly=True)
        try:
            self._con.execute("SELECT value FROM meta WHERE key='schema_version'").fetchone()
        except sqlite3.DatabaseError:
            self._con.close()
            raise StoreError(f"{str(self.path)!r} is not a handlab store") from None

    def close(self) -> None:
        self._con.close()

    def __enter__(self) -> "StoreReader":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _dicts(self, sql: str, args: tuple = ()) -> list[dict[str, Any]]:
        cur = self._con.execute(sql, args)
        names = [d[0] for d in cur.description]
        return [dict(zip(names, r)) for r in cur.fetchall()]

    def sessions(self) -> list[dict[str, Any]]:
        """Sessions with their protocol text, seed, plan and status (JSON fields decoded)."""
        rows = self._dicts("SELECT * FROM sessions ORDER BY id")
        for r in rows:
            for k in ("software", "devices", "plan"):
                r[k] = json.loads(r[k])
        return rows

    def subjects(self) -> list[dict[str, Any]]:
        rows = self._dicts("SELECT s.name AS session, j.subject, j.profile FROM subjects j "
                           "JOIN sessions s ON s.id = j.session_id ORDER BY s.id, j.subject")
        for r in rows:
            r["profile"] = None if r["profile"] is None else json.loads(r["profile"])
        return rows

    def attempts(self, status: str | None = None) -> list[dict[str, Any]]:
        """Attempts in plan order, with session name; JSON fields decoded."""
        sql = ("SELECT a.*, s.name AS session, s.protocol_id AS protocol FROM attempts a "
               "JOIN sessions s ON s.id = a.session_id")
        args: tuple = ()
        if status is not None:
            sql += " WHERE a.status = ?"
            args = (status,)
        rows = self._dicts(sql + " ORDER BY a.session_id, a.plan_index, a.attempt", args)
        for r in rows:
            for k in ("conditions", "outcome", "summary"):
                r[k] = {} if r[k] is None else json.loads(r[k])
        return rows

    def results(self, attempt_id: int) -> list[dict[str, Any]]:
        rows = self._con.execute("SELECT data FROM results WHERE attempt_id=? ORDER BY row",
                                 (attempt_id,))
        return [json.loads(r[0]) for r in rows]

    def events(self, attempt_id: int | None = None) -> list[dict[str, Any]]:
        if attempt_id is None:
            rows = self._dicts("SELECT * FROM events ORDER BY id")
        else:
            rows = self._dicts("SELECT * FROM events WHERE attempt_id=? ORDER BY id", (attempt_id,))
        for r in rows:
            r["data"] = None if r["data"] is None else json.loads(r["data"])
        return rows

    def stream_names(self, attempt_id: int) -> list[str]:
        rows = self._con.execute(
            "SELECT DISTINCT name FROM streams WHERE attempt_id=? ORDER BY name", (attempt_id,))
        return [r[0] for r in rows]

    def stream(self, attempt_id: int, name: str) -> StreamData:
        """Reassemble a stream from its chunks."""
        rows = self._con.execute(
            "SELECT n_samples, n_channels, dtype, units, channels, t0_s, rate_hz, timestamps, data "
            "FROM streams WHERE attempt_id=? AND name=? ORDER BY chunk", (attempt_id, name)).fetchall()
        if not rows:
            raise StoreError(f"attempt {attempt_id} has no stream {name!r}; it has "
                             f"{self.stream_names(attempt_id)}")
        datas, times = [], []
        for n, c, dtype, _units, _ch, t0, rate, ts, blob in rows:
            datas.append(np.frombuffer(blob, dtype=dtype).reshape(n, c))
            times.append(t0 + np.arange(n) / rate if ts is None else np.frombuffer(ts, np.float64))
        _, _, _, units, channels, _, rate, _, _ = rows[0]
        return StreamData(name, np.concatenate(datas), np.concatenate(times), units,
                          json.loads(channels), rate)

    def iter_streams(self, attempt_id: int) -> Iterator[StreamData]:
        for name in self.stream_names(attempt_id):
            yield self.stream(attempt_id, name)
