"""Tidy tables, CSV export and the force-level-tracking report, on a synthetic store.

The store is written with ``sessions.store.Store`` the way the runner writes it: 4 subjects x
3 objects x 3 force levels, thumb forces built so that every settling time is known exactly
(the force is outside the +-0.03 N band until ``start + tau`` and inside after it), sim-03's
box level at 0.6 N never settles, one attempt is aborted by a "crash" and one fails (both are
run again and completed).
"""

from __future__ import annotations

import gzip
import hashlib
import io
import re
import time
from typing import Any
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from handlab.analysis.errors import AnalysisError
from handlab.analysis.export import export_csv
from handlab.analysis.report import write_report
from handlab.analysis.store_io import attempts_table, force_trace, trials_table
from handlab.sessions.store import Store, StoreReader, TrialRecord

PROTOCOL_PATH = Path(__file__).resolve().parents[1] / "protocols" / "library" / \
    "force-level-tracking.toml"
SUBJECTS = ("sim-01", "sim-02", "sim-03", "sim-04")
OBJECTS = ("box", "cylinder", "sphere")
LEVELS = (0.2, 0.4, 0.6)
RATE_HZ = 100.0
GRASP_S = 10.0
RELEASE_S = 10.0
TOL_N = 0.03
UNSETTLED = ("sim-03", "box", 2)          # (subject, object, level index) that never settles
ABORTED = ("sim-02", "cylinder")           # first attempt aborted (runner crash), then rerun
FAILED = ("sim-04", "sphere")              # first attempt failed (grasp timeout), then rerun
SEED = 20190701
SESSION = "force-tracking-dry-run"


def settling_times(level_s: float, subjects: tuple[str, ...] = SUBJECTS) -> dict[
        tuple[str, str, int], float]:
    """Designed settling times in s (multiples of 0.01 s, 5-40 % of the level)."""
    rng = np.random.default_rng(SEED)
    lo, hi = int(0.05 * level_s * RATE_HZ), int(0.4 * level_s * RATE_HZ)
    return {(s, o, li): int(rng.integers(lo, hi)) / RATE_HZ
            for s in subjects for o in OBJECTS for li in range(len(LEVELS))}


def _thumb_force(rng: np.random.Generator, subject: str, obj: str, level_s: float,
                 taus: dict, unsettled: tuple | None) -> np.ndarray:
    """|f_T| in N at 100 Hz over grasp + 3 levels + release, with known settling."""
    n_grasp, n_level = int(GRASP_S * RATE_HZ), int(level_s * RATE_HZ)
    parts = [np.linspace(0.0, 0.1, n_grasp, endpoint=False)]
    for li, target in enumerate(LEVELS):
        k = np.arange(n_level)
        n_tau = int(round(taus[(subject, obj, li)] * RATE_HZ))
        f = np.empty(n_level)
        # transient: undershoot then overshoot, always >= 0.04 N from the target
        tr = k[:n_tau]
        mag = 0.04 + 0.08 * (1.0 - tr / n_tau)
        f[:n_tau] = target + np.where(tr < n_tau // 2, -1.0, 1.0) * mag
        # regulated part: within +-0.023 N of the target
        held = k[n_tau:]
        f[n_tau:] = (target + 0.015 * np.sin(2 * np.pi * held / 700.0)
                     + rng.uniform(-0.008, 0.008, len(held)))
        if (subject, obj, li) == unsettled:
            f[int(0.9 * n_level):] = target + 0.05      # drifts out of the band and stays out
        parts.append(f)
    parts.append(np.linspace(parts[-1][-1], 0.0, int(RELEASE_S * RATE_HZ)))
    return np.concatenate(parts)


def _track_record(rng: np.random.Generator, subject: str, obj: str, t0: float, level_s: float,
                  taus: dict, unsettled: tuple | None) -> tuple[TrialRecord, float]:
    f_t = _thumb_force(rng, subject, obj, level_s, taus, unsettled)
    n = len(f_t)
    t = t0 + np.arange(n) / RATE_HZ
    force = np.zeros((n, 9))
    force[:, 0:3] = f_t[:, None] * np.array([0.6, 0.0, 0.8])    # unit vector: |f| preserved
    force[:, 3:6] = 0.5 * f_t[:, None] * np.array([0.0, 0.6, 0.8])
    force[:, 6:9] = 0.5 * f_t[:, None] * np.array([0.8, 0.6, 0.0])
    channels = [f"{f}_{a}" for f in ("thumb", "index", "middle") for a in "xyz"]
    results, target = [], np.zeros(n)
    for li, level in enumerate(LEVELS):
        i0 = int((GRASP_S + li * level_s) * RATE_HZ)
        i1 = i0 + int(level_s * RATE_HZ)
        # like the runner: the object is repeated in the result row
        results.append({"level_index": li, "level_n": level, "start_s": float(t[i0]),
                        "end_s": float(t0 + i1 / RATE_HZ), "tolerance_n": TOL_N,
                        "finger": "thumb", "object": obj})
        target[i0:i1] = level
    err = f_t - target
    control = np.column_stack([rng.uniform(-0.5, 0.5, n), np.zeros(n), target,
                               np.clip(np.abs(err) / 0.2, 0, 1), np.sign(err)])
    emg_t = t0 + np.arange(2000) / 1000.0
    emg = rng.normal(0, 1e-4, (2000, 2)).astype(np.float32)
    n_vib = int(3 * level_s)
    vib_t = np.sort(t0 + GRASP_S + np.arange(n_vib) + rng.uniform(0, 0.01, n_vib))
    record = TrialRecord(
        status="completed", duration_s=n / RATE_HZ, outcome={"released": True},
        summary={"object": obj}, results=results,
        streams=[("fingertip_force", force, t, "N", channels, RATE_HZ),
                 ("control", control, t, "1",
                  ["sigma_input", "sigma", "target_n", "nu", "error_sign"], RATE_HZ),
                 ("emg", emg, emg_t, "V", ["fds", "edc"], 1000.0),
                 ("vibration", rng.uniform(0, 1, n_vib), vib_t, "s", ["on_s"], None)])
    return record, n / RATE_HZ


def _create_session(store: Store, plan: list[dict], subjects: tuple[str, ...],
                    protocol_id: str = "force-level-tracking") -> int:
    text = PROTOCOL_PATH.read_text()
    return store.create_session(
        name=SESSION, study="force-level-tracking",
        session_text="[session]\nid = 'force-tracking-dry-run'\n",
        session_sha256=hashlib.sha256(b"session").hexdigest(),
        protocol_id=protocol_id, protocol_text=text,
        protocol_sha256=hashlib.sha256(text.encode()).hexdigest(), seed=SEED,
        software={"handlab": "0.1.0", "python": "3.11.7", "numpy": "2.4.6"},
        devices={r: {"driver": "simulated"} for r in ("emg", "hand", "vibration", "screen")},
        plan=plan, created_utc="2026-01-01T00:00:00Z",
        subjects={s: {"cohort": "default"} for s in subjects})


def build_store(path: Path, *, subjects: tuple[str, ...] = SUBJECTS, level_s: float = 100.0,
                unsettled: tuple | None = UNSETTLED, aborted: tuple | None = ABORTED,
                failed: tuple | None = FAILED) -> Path:
    """Write the synthetic force-level-tracking store described in the module docstring."""
    taus = settling_times(level_s, subjects)
    rng = np.random.default_rng(SEED)
    plan, index = [], 0
    for s in subjects:
        plan.append({"index": index, "subject": s, "block": "myocontrol-calibration", "trial": 0,
                     "kind": "synergy-calibration", "conditions": {}})
        index += 1
        for ti, o in enumerate(OBJECTS):
            plan.append({"index": index, "subject": s, "block": "force-tracking", "trial": ti,
                         "kind": "track-force-levels", "conditions": {"object": o}})
            plan.append({"index": index + 1, "subject": s, "block": "force-tracking",
                         "trial": ti, "kind": "rest", "conditions": {"object": o}})
            index += 2
    with Store(path) as store:
        sid = _create_session(store, plan, subjects)
        clock = 0.0
        for entry in plan:
            s, kind = entry["subject"], entry["kind"]
            obj = entry["conditions"].get("object")
            if kind == "synergy-calibration":
                aid = store.begin_attempt(sid, entry, clock)
                store.finish_attempt(sid, aid, TrialRecord(
                    status="completed", duration_s=12.0,
                    summary={"c_scale": 1.7, "c_offset": 0.05}))
                clock += 12.0
            elif kind == "rest":
                aid = store.begin_attempt(sid, entry, clock)
                store.finish_attempt(sid, aid, TrialRecord(status="completed", duration_s=600.0))
                clock += 600.0
            else:
                if (s, obj) == aborted:
                    store.begin_attempt(sid, entry, clock)
                    store.mark_running_aborted(sid, "runner stopped during the trial")
                    clock += 50.0
                if (s, obj) == failed:
                    aid = store.begin_attempt(sid, entry, clock)
                    store.finish_attempt(sid, aid, TrialRecord(
                        status="failed", duration_s=30.0,
                        outcome={"reason": "no tripod grasp within 30 s"}))
                    clock += 30.0
                aid = store.begin_attempt(sid, entry, clock)
                record, dur = _track_record(rng, s, obj, clock, level_s, taus, unsettled)
                store.finish_attempt(sid, aid, record)
                clock += dur
        store.set_session_status(sid, "completed")
    return path


def tiny_store(path: Path, *, kind: str, results: list[dict], subject: str = "sim-01",
               protocol_id: str = "force-level-tracking") -> Path:
    """A store with one completed attempt of ``kind`` holding ``results`` (no streams)."""
    entry = {"index": 0, "subject": subject, "block": "b", "trial": 0, "kind": kind,
             "conditions": {}}
    with Store(path) as store:
        sid = _create_session(store, [entry], (subject,), protocol_id)
        aid = store.begin_attempt(sid, entry, 0.0)
        store.finish_attempt(sid, aid, TrialRecord(status="completed", duration_s=1.0,
                                                   results=results))
    return path


@pytest.fixture(scope="module")
def full_store(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The study at its real size: 4 x 3 trials of 320 s, 100 s per level."""
    return build_store(tmp_path_factory.mktemp("full") / "study.sqlite")


SMALL_LEVEL_S = 5.0


@pytest.fixture(scope="module")
def small_store(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The same design with 5 s levels, to keep the export tests fast."""
    return build_store(tmp_path_factory.mktemp("small") / "study.sqlite", level_s=SMALL_LEVEL_S)


@pytest.fixture(scope="module")
def exported(small_store: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[Path,
                                                                                 list[Path]]:
    """One CSV export of the small store: (folder, files returned by export_csv)."""
    out = tmp_path_factory.mktemp("export")
    return out, export_csv(small_store, out)


EXPECTED_TRIAL_COLUMNS = [
    "subject", "session", "protocol", "block", "trial", "status", "started_s", "duration_s",
    "object", "level_index", "level_n", "level_start_s", "level_end_s", "tolerance_n", "finger",
    "settled", "settling_time_s", "sse_n2", "mean_force_n", "sd_force_n"]
APA_F = re.compile(r"F\(\d+(\.\d+)?, \d+(\.\d+)?\) = \d+\.\d\d, p [=<] \.\d{3}")


# -- tidy tables ----------------------------------------------------------------------------------

def test_trials_table_has_one_row_per_level_with_the_designed_settling_times(
        small_store: Path) -> None:
    with StoreReader(small_store) as reader:
        df = trials_table(reader)
    assert len(df) == 36
    assert list(df.columns) == EXPECTED_TRIAL_COLUMNS
    assert set(df["status"]) == {"completed"}
    assert df.groupby(["subject", "object"]).size().eq(3).all()
    taus = settling_times(SMALL_LEVEL_S)
    unsettled = df[~df["settled"]]
    assert [(r.subject, r.object, r.level_index) for r in unsettled.itertuples()] == [UNSETTLED]
    assert unsettled["settling_time_s"].isna().all() and unsettled["mean_force_n"].isna().all()
    settled = df[df["settled"]]
    expected = [taus[(r.subject, r.object, r.level_index)] for r in settled.itertuples()]
    np.testing.assert_allclose(settled["settling_time_s"], expected, rtol=0, atol=1e-9)
    np.testing.assert_allclose(settled["mean_force_n"], settled["level_n"], rtol=0, atol=TOL_N)
    assert (df["sse_n2"] > 0).all()
    # the rerun of the aborted attempt is the one in the table
    rerun = df[(df["subject"] == ABORTED[0]) & (df["object"] == ABORTED[1])]
    assert len(rerun) == 3


def test_attempts_table_lists_every_attempt_with_its_reason(small_store: Path) -> None:
    with StoreReader(small_store) as reader:
        df = attempts_table(reader)
    assert list(df.columns) == ["session", "subject", "plan_index", "attempt", "block", "trial",
                                "kind", "status", "started_s", "duration_s", "reason"]
    assert len(df) == 4 * 7 + 2
    aborted = df[df["status"] == "aborted"]
    assert aborted[["subject", "attempt", "kind", "reason"]].values.tolist() == [
        ["sim-02", 1, "track-force-levels", "runner stopped during the trial"]]
    assert np.isnan(aborted["duration_s"].iloc[0])
    failed = df[df["status"] == "failed"]
    assert failed[["subject", "reason"]].values.tolist() == [
        ["sim-04", "no tripod grasp within 30 s"]]


def test_force_trace_gives_finger_norms_and_the_target(small_store: Path) -> None:
    with StoreReader(small_store) as reader:
        att = next(a for a in reader.attempts(status="completed")
                   if a["kind"] == "track-force-levels")
        tr = force_trace(reader, att["id"])
        res = reader.results(att["id"])
    assert list(tr.columns) == ["t_s", "force_thumb_n", "force_index_n", "force_middle_n",
                                "target_n"]
    np.testing.assert_allclose(tr["force_index_n"], 0.5 * tr["force_thumb_n"], rtol=1e-12)
    for r in res:
        inside = (tr["t_s"] >= r["start_s"]) & (tr["t_s"] < r["end_s"] - 1e-9)
        assert (tr.loc[inside, "target_n"] == r["level_n"]).all()
    assert (tr.loc[tr["t_s"] < res[0]["start_s"] - 1e-9, "target_n"] == 0).all()


def test_unknown_measurement_kind_with_results_is_an_error(tmp_path: Path) -> None:
    path = tiny_store(tmp_path / "s.sqlite", kind="perform-gesture", results=[{"target": 1}])
    with StoreReader(path) as reader, pytest.raises(
            AnalysisError, match=r"kind 'perform-gesture'\) has 1 result row\(s\) but "
                                 r"analysis\.store_io has no table builder.*KIND_ROWS"):
        trials_table(reader)


def test_completed_tracking_trial_without_results_is_an_error(tmp_path: Path) -> None:
    path = tiny_store(tmp_path / "s.sqlite", kind="track-force-levels", results=[])
    with StoreReader(path) as reader, pytest.raises(
            AnalysisError, match=r"completed 'track-force-levels' trial without result rows"):
        trials_table(reader)


# -- export -----------------------------------------------------------------------------------

def _all_files(folder: Path) -> dict[str, bytes]:
    return {p.relative_to(folder).as_posix(): p.read_bytes()
            for p in sorted(folder.rglob("*")) if p.is_file()}


def test_export_writes_tables_and_streams_reproducibly(small_store: Path, exported: tuple,
                                                      tmp_path: Path) -> None:
    folder, files = exported
    export_csv(small_store, tmp_path)
    a, b = _all_files(folder), _all_files(tmp_path)
    assert sorted(a) == sorted(p.relative_to(folder).as_posix() for p in files)
    assert len(a) == 2 + 12 * 4
    assert a == b                                   # byte for byte, .csv.gz included
    lines = a["trials.csv"].decode().splitlines()
    assert lines[0].split(",") == EXPECTED_TRIAL_COLUMNS
    assert len(lines) == 37
    trials = pd.read_csv(io.BytesIO(a["trials.csv"]), keep_default_na=False)
    col = EXPECTED_TRIAL_COLUMNS.index("settling_time_s")
    row = trials[(trials["subject"] == "sim-03") & (trials["object"] == "box")
                 & (trials["level_index"] == 2)]
    assert row["settled"].tolist() == [False]
    assert row["settling_time_s"].tolist() == [""]           # empty field, not "nan"
    raw = next(l for l in lines[1:] if l.startswith("sim-03") and ",box,2," in l)
    assert raw.split(",")[col] == ""
    attempts = pd.read_csv(io.BytesIO(a["attempts.csv"]))
    assert attempts[attempts["status"] == "aborted"]["reason"].tolist() == [
        "runner stopped during the trial"]
    # the rerun (attempt 2) of the aborted plan entry has streams, the aborted attempt none
    rerun = [k for k in a if k.startswith(f"streams/{SESSION}/sim-02/010-")]
    assert sorted(rerun) == [f"streams/{SESSION}/sim-02/010-2-track-force-levels-{s}.csv.gz"
                             for s in ("control", "emg", "fingertip_force", "vibration")]
    gz = a[f"streams/{SESSION}/sim-01/001-1-track-force-levels-emg.csv.gz"]
    assert gz[3] & 0x08 == 0                        # no file name in the gzip header
    assert gz[4:8] == b"\x00\x00\x00\x00"           # mtime 0


def test_exported_streams_read_back_to_the_stored_numbers(small_store: Path,
                                                          exported: tuple) -> None:
    with StoreReader(small_store) as reader:
        att = reader.attempts(status="completed")[1]
        folder = exported[0] / "streams" / SESSION / att["subject"]
        for name in ("fingertip_force", "emg", "vibration", "control"):
            stream = reader.stream(att["id"], name)
            path = folder / f"{att['plan_index']:03d}-{att['attempt']}-{att['kind']}-{name}.csv.gz"
            with gzip.open(path, "rt") as fh:
                header = fh.readline().rstrip("\n").split(",")
                values = np.loadtxt(fh, delimiter=",", ndmin=2)
            assert header == ["t_s", *stream.channels]
            np.testing.assert_array_equal(values[:, 0], stream.t_s)
            np.testing.assert_array_equal(values[:, 1:].astype(stream.data.dtype), stream.data)


def test_export_refuses_to_overwrite_unless_asked(small_store: Path, tmp_path: Path) -> None:
    export_csv(small_store, tmp_path)
    stale = tmp_path / "streams" / SESSION / "sim-09" / "001-1-track-force-levels-emg.csv.gz"
    stale.parent.mkdir(parents=True)
    stale.write_bytes(b"old")
    with pytest.raises(AnalysisError, match=r"trials\.csv' already exists and is not empty; "
                                            r"export into an empty folder, or pass "
                                            r"overwrite=True \(handlab export --overwrite\)"):
        export_csv(small_store, tmp_path)
    assert stale.exists()
    export_csv(small_store, tmp_path, overwrite=True)
    assert not stale.exists()                       # the folder mirrors the store again


def test_export_tsv(small_store: Path, tmp_path: Path) -> None:
    files = export_csv(small_store, tmp_path, sep="\t")
    assert files[0].name == "trials.tsv" and files[1].name == "attempts.tsv"
    assert all(p.name.endswith(".tsv.gz") for p in files[2:])
    header = (tmp_path / "trials.tsv").read_text().splitlines()[0]
    assert header.split("\t") == EXPECTED_TRIAL_COLUMNS
    with gzip.open(files[2], "rt") as fh:
        assert fh.readline().startswith("t_s\t")


def test_export_rejects_a_bad_separator(small_store: Path, tmp_path: Path) -> None:
    with pytest.raises(AnalysisError, match=r"'sep' parameter.*',' \(csv\) and '\\t' \(tsv\), "
                                            r"but got ';' instead"):
        export_csv(small_store, tmp_path, sep=";")


def test_export_rejects_names_that_are_not_safe_paths(tmp_path: Path) -> None:
    path = tiny_store(tmp_path / "s.sqlite", kind="rest", results=[], subject="../evil")
    with Store(path) as store:       # give the attempt a stream so that a file would be written
        entry = {"index": 1, "subject": "../evil", "block": "b", "trial": 0, "kind": "rest",
                 "conditions": {}}
        aid = store.begin_attempt(1, entry, 2.0)
        store.finish_attempt(1, aid, TrialRecord(
            status="completed", duration_s=1.0,
            streams=[("emg", np.zeros((3, 1)), np.arange(3.0), "V", ["a"], 1.0)]))
    with pytest.raises(AnalysisError, match=r"subject name '\.\./evil' cannot be used as a file "
                                            r"or folder name"):
        export_csv(path, tmp_path / "out")


def test_export_of_a_missing_store_says_what_to_do(tmp_path: Path) -> None:
    with pytest.raises(OSError, match=r"does not exist; run a session first"):
        export_csv(tmp_path / "nothing.sqlite", tmp_path / "out")


# -- report ----------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def report(full_store: Path, tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """write_report on the full-size store, timed."""
    out = tmp_path_factory.mktemp("report")
    t0 = time.perf_counter()
    path = write_report(full_store, out)
    seconds = time.perf_counter() - t0
    return {"out": out, "path": path, "seconds": seconds,
            "html": (out / "report.html").read_text(encoding="utf-8"),
            "md": (out / "report.md").read_text(encoding="utf-8")}


def test_report_files_and_speed(report: dict) -> None:
    assert report["path"] == report["out"] / "report.html"
    assert (report["out"] / "report.md").is_file()
    assert report["seconds"] < 30.0, f"write_report took {report['seconds']:.1f} s"


@pytest.mark.parametrize("fmt", ["html", "md"])
def test_report_header(report: dict, full_store: Path, fmt: str) -> None:
    text = report[fmt]
    sha = hashlib.sha256(PROTOCOL_PATH.read_text().encode()).hexdigest()
    assert "force-level-tracking version 1" in text
    assert sha in text
    assert f"{SESSION} (status completed, seed {SEED})" in text
    assert "Subjects: 4 (sim-01, sim-02, sim-03, sim-04)" in text
    assert "handlab 0.1.0" in text and "numpy 2.4.6" in text
    assert "30 in all, 28 completed, 1 aborted, 1 failed" in text
    assert "all data come from simulated subjects and simulated hardware" in text
    assert "runner stopped during the trial" in text and "no tripod grasp within 30 s" in text


@pytest.mark.parametrize("fmt", ["html", "md"])
def test_report_names_the_excluded_subject_and_why(report: dict, fmt: str) -> None:
    text = report[fmt]
    assert "sim-03 left out of the settling-time ANOVA: box at 0.6 N never settled." in text
    assert "left out of the SSE ANOVA" not in text
    assert "3 subjects in the analysis (sim-01, sim-02, sim-04)" in text
    assert "4 subjects in the analysis (sim-01, sim-02, sim-03, sim-04)" in text


def test_report_anova_tables_and_apa_sentences(report: dict) -> None:
    md, html_text = report["md"], report["html"]
    header = "| effect | F | df | p | GG eps | p GG | HF eps | p HF | Mauchly W | p Mauchly |"
    assert md.count(header) == 2
    assert html_text.count("<th>Mauchly W</th>") == 2
    assert len(APA_F.findall(md)) >= 6 and len(APA_F.findall(html_text)) >= 6
    rows = [l for l in md.splitlines() if l.startswith("| object * force level |")]
    assert len(rows) == 2
    for row, n in zip(rows, (3, 4)):
        cells = [c.strip() for c in row.strip("|").split("|")]
        assert cells[2] in ("4, 8", "4, 12")
        # Mauchly's test of the 4-df interaction is undefined with <= 4 subjects: text only
        assert cells[8] == f"not computable: 4 df but only {n} subjects, needs at least 5"
        assert cells[9] == "not computable"


@pytest.mark.parametrize("fmt", ["html", "md"])
def test_report_pools_when_nothing_is_significant(report: dict, fmt: str) -> None:
    taus = settling_times(100.0)
    used = [v for (s, _o, _l), v in taus.items() if s != UNSETTLED[0]]
    mean, sd = np.mean(used), np.std(used, ddof=1)
    expected = (f"pooled over objects and levels: settling time {mean:.2f} ± {sd:.2f} s "
                "(n = 27 values from 3 subjects)")
    assert re.search(r"No effect on settling time was significant at α = \.05", report[fmt])
    assert expected in report[fmt]


def test_report_per_level_table(report: dict) -> None:
    rows = {tuple(c.strip() for c in l.strip("|").split("|")[:3])
            for l in report["md"].splitlines() if l.startswith("| box |")}
    assert ("box", "0.6 N", "3/4") in rows and ("box", "0.2 N", "4/4") in rows


def test_report_figures_exist_are_relative_and_html_is_self_contained(report: dict) -> None:
    out, html_text, md = report["out"], report["html"], report["md"]
    srcs = re.findall(r'<img src="([^"]+)"', html_text)
    expected = [f"figures/fig6_trace_{s}.png" for s in SUBJECTS] + [
        "figures/fig7_regulated_force.png", "figures/fig8_boxplots.png"]
    assert srcs == expected
    assert re.findall(r"!\[[^\]]*\]\(([^)]+)\)", md) == expected
    for src in srcs:
        png = out / src
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert png.stat().st_size > 5_000
    lowered = html_text.lower()
    assert "<script" not in lowered and "http://" not in lowered and "https://" not in lowered
    assert "<style>" in lowered and "<link" not in lowered


def test_report_with_too_few_complete_subjects_says_why(tmp_path: Path) -> None:
    store = build_store(tmp_path / "s.sqlite", subjects=("sim-01", "sim-02"), level_s=5.0,
                        unsettled=("sim-02", "sphere", 0), aborted=None, failed=None)
    text = (write_report(store, tmp_path / "rep").parent / "report.md").read_text()
    assert "sim-02 left out of the settling-time ANOVA: sphere at 0.2 N never settled." in text
    assert ("The settling-time ANOVA cannot be run: it needs at least 2 subjects with a value "
            "in every object × level cell, and 1 (sim-01) of 2 have one.") in text
    assert "The settling time ANOVA could not be run (see above)." in text
    # the SSE ANOVA still runs on both subjects
    assert "2 subjects in the analysis (sim-01, sim-02)" in text


def test_report_refuses_another_study(tmp_path: Path) -> None:
    store = tiny_store(tmp_path / "s.sqlite", kind="perform-gesture", results=[],
                       protocol_id="sign-language")
    with pytest.raises(AnalysisError, match=r"write_report handles the 'force-level-tracking' "
                                            r"study and the studies \['target-acquisition', "
                                            r"'balance', 'aan-grasp', 'esf-grasp-sets', "
                                            r"'gesture-elm', 'motion-patterns-svm'\], each in a "
                                            r"store of its own, but the store holds "
                                            r"protocol\(s\) \['sign-language'\]"):
        write_report(store, tmp_path / "rep")
    assert not (tmp_path / "rep").exists()   # nothing written for a store it cannot report


def test_report_needs_a_completed_tracking_trial(tmp_path: Path) -> None:
    store = tiny_store(tmp_path / "s.sqlite", kind="rest", results=[])
    with pytest.raises(AnalysisError, match=r"has no completed 'track-force-levels' trial"):
        write_report(store, tmp_path / "rep")


def test_stored_result_rows_name_what_a_row_lacks_and_drop_condition_columns() -> None:
    from handlab.analysis.store_io import KIND_ROWS

    attempt = {"id": 7, "subject": "S01", "conditions": {"condition": "WESF"}}
    with pytest.raises(AnalysisError, match=r"attempt 7 \(subject 'S01'\): esf-grasp result row "
                                            r"lacks \['repetition', 'success'\]"):
        KIND_ROWS["esf-grasp"](None, attempt, [{"object": "G1", "condition": "WESF"}])
    rows = KIND_ROWS["esf-grasp"](None, attempt, [{"object": "G1", "condition": "WESF",
                                                   "repetition": 2, "success": 1}])
    assert rows[0]["object"] == "G1" and rows[0]["success"] == 1 and "condition" not in rows[0]
    assert rows[0]["slip_after_s"] is None          # a column the trial did not fill is empty
