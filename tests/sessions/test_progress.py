"""What ``handlab run`` shows while a session runs, and the experimenter's notes."""

from __future__ import annotations

import io
import os
import select
import subprocess
import sys
import time
from pathlib import Path

import pytest

from handlab.protocols.plan import PlanEntry
from handlab.sessions.progress import (RunProgress, StepProgress, format_conditions,
                                       format_duration, format_value)
from handlab.sessions.prompts import AutoPrompter, ConsolePrompter
from handlab.sessions.runner import run_session
from handlab.sessions.store import StoreReader


def test_numbers_are_written_as_people_write_them() -> None:
    assert format_value("angle_rad", 1.5707963267948966) == "90°"
    assert format_value("angle_rad", 0.7853981633974483) == "45°"
    assert format_value("distance", 0.7500000001) == "0.75"
    assert format_value("gain", 123456.789) == "1.23e+05"
    assert format_value("n", 12) == "12"
    assert format_value("on", True) == "True"
    assert format_conditions({"angle_rad": 1.5707963267948966, "compensation": "on",
                              "distance": 1.0}) == "angle=90° compensation=on distance=1"
    assert format_duration(3725.4) == "1:02:05" and format_duration(65) == "1:05"
    assert format_duration(None) == "?"


class _Protocol:
    """Enough of a protocol for the planned durations of rest trials."""


def _plan(n: int, duration_s: float = 10.0) -> list[PlanEntry]:
    return [PlanEntry(index=i, subject="sim-01", subject_index=0, block="b", block_index=0,
                      trial=i + 1, kind="rest", spec={"kind": "rest", "duration_s": duration_s})
            for i in range(n)]


class _Wall:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def test_plain_lines_carry_count_elapsed_time_left_and_failures() -> None:
    out, wall = io.StringIO(), _Wall()
    plan = _plan(4, duration_s=10.0)
    p = RunProgress(plan, set(), _Protocol(), stream=out, live=False, wall=wall)
    assert p.left_s() == pytest.approx(40.0)              # planned: 4 x 10 s, wall clock
    p.trial_started(plan[0])
    wall.t = 12.0
    p.trial_ended(plan[0], "completed", None, 12.0)       # measured 12 s replaces planned 10 s
    assert p.left_s() == pytest.approx(36.0)
    p.trial_started(plan[1])
    wall.t = 14.0
    p.trial_ended(plan[1], "failed", "grasp timeout", 2.0)
    p.trial_ended(plan[1], "skipped", "grasp timeout", None)
    lines = out.getvalue().splitlines()
    assert lines[0] == ("[1/4] sim-01 b #1 rest: completed · 1/4 done · elapsed 0:12 · about "
                        "0:36 left · 0 failed, 0 skipped")
    assert lines[1].startswith("[2/4] sim-01 b #2 rest: failed (grasp timeout) · 1/4 done")
    assert lines[1].endswith("1 failed, 0 skipped")
    assert lines[2].endswith("about 0:24 left · 1 failed, 1 skipped")
    assert p.facts()["completed"] == 2 and p.facts()["n"] == 3


def test_a_dry_run_turns_session_time_left_into_wall_time_by_its_pace() -> None:
    wall = _Wall()
    plan = _plan(3, duration_s=100.0)
    p = RunProgress(plan, {0}, _Protocol(), simulated_clock=True, stream=io.StringIO(),
                    live=False, wall=wall)
    assert p.left_s() is None                              # no pace measured yet
    p.trial_started(plan[1])
    wall.t = 2.0
    p.trial_ended(plan[1], "completed", None, 100.0)       # 100 s of session time in 2 s
    assert p.left_s() == pytest.approx(2.0)                # 100 s left at 50x
    assert p.position() == 3


def test_step_progress_stays_quiet_for_short_work_then_reports() -> None:
    out, wall = io.StringIO(), _Wall()
    with StepProgress("export", 10, stream=out, live=False, wall=wall) as p:
        p.advance()
        assert out.getvalue() == ""                        # under a second: nothing
        wall.t = 1.5
        p.advance(item="emg")
        wall.t = 2.0
        p.advance()                                        # within every_s: no new line
        wall.t = 7.0
        p.advance()
    assert out.getvalue().splitlines() == ["export: 2/10 emg · elapsed 0:02",
                                           "export: 4/10 · elapsed 0:07"]


def test_run_on_a_terminal_shows_one_live_status(tmp_path: Path, short_session) -> None:
    """``handlab run -q`` on a pseudo-terminal: a live status line with the count, elapsed
    and remaining time, redrawn in place, and no trial lines."""
    path = short_session.write(tmp_path)
    master, slave = os.openpty()
    proc = subprocess.Popen([sys.executable, "-m", "handlab.cli", "run", str(path), "--store",
                             str(tmp_path / "s.sqlite"), "-q"], stdin=subprocess.DEVNULL,
                            stdout=slave, stderr=slave, env={**os.environ, "COLUMNS": "200"})
    os.close(slave)
    chunks = []
    deadline = time.monotonic() + 300
    while time.monotonic() < deadline:
        ready, _, _ = select.select([master], [], [], 1.0)
        if ready:
            try:
                data = os.read(master, 65536)
            except OSError:
                break
            if not data:
                break
            chunks.append(data)
        elif proc.poll() is not None:
            break
    proc.wait(timeout=60)
    os.close(master)
    text = b"".join(chunks).decode("utf-8", "replace")
    assert proc.returncode == 0, text[-2000:]
    assert "\r\x1b[2K" in text                             # redrawn in place
    statuses = [s for s in text.replace("\r\n", "\r").split("\r")
                if s.startswith(("[", "\x1b[2K["))]
    assert any("elapsed, about" in s and "left · 0 failed, 0 skipped · sim-01" in s
               for s in statuses), statuses[:5]
    assert ": completed" not in text                       # -q: no trial lines
    assert "plan entries completed" in text


class _NotingPrompter(AutoPrompter):
    """Takes a note at the first prompt of a trial (the subject said the electrode slipped)."""

    def prompt(self, t_s, text, **kw):
        if not getattr(self, "noted", False):
            self.noted = True
            self.add_note("  electrode   slipped ")
        return super().prompt(t_s, text, **kw)


def test_notes_are_stored_with_the_trial_or_the_session(tmp_path: Path, short_session) -> None:
    path = short_session.write(tmp_path)
    prompters = []

    def make(rig):
        p = _NotingPrompter(rig)
        p.pending_notes.append((0.0, "subject arrived late"))   # taken before the first trial
        prompters.append(p)
        return p

    store = tmp_path / "s.sqlite"
    run_session(path, store_path=store, prompter_factory=make,
                stop_when=lambda e: e.kind == "track-force-levels")
    with StoreReader(store) as r:
        notes = [e for e in r.events() if e["kind"] == "note"]
    assert [(n["text"], n["attempt_id"] is None) for n in notes] == [
        ("subject arrived late", True), ("electrode slipped", False)]
    assert notes[1]["data"] == {"by": "experimenter"}
    assert prompters[0].pending_notes == []


class _Rig:
    estop = None

    def __init__(self) -> None:
        self.t = 5.0

    def now(self) -> float:
        return self.t


class _Recorder:
    def __init__(self) -> None:
        self.events = []

    def event(self, t_s, kind, text, data=None):
        self.events.append((t_s, kind, text, data))


def test_console_note_keys(capsys) -> None:
    """``n TEXT`` and Enter is a note at once; ``n`` alone takes the time, then the text;
    a note is never taken as the answer to a question."""
    r, w = os.pipe()
    stream = os.fdopen(r, "r")
    rig = _Rig()
    p = ConsolePrompter(rig, stream=stream)
    rec = _Recorder()
    p.recorder = rec
    os.write(w, b"n electrode slipped\n")
    _wait(lambda: rec.events)
    assert rec.events == [(5.0, "note", "electrode slipped", {"by": "experimenter"})]
    os.write(w, b"n\n")
    _wait(lambda: "note (Enter to store)" in capsys.readouterr().err)
    rig.t = 9.0
    p.recorder = None                                      # between trials
    os.write(w, b"subject coughed\n")
    _wait(lambda: p.pending_notes)
    assert p.take_pending_notes() == [(5.0, "subject coughed")]   # the time "n" was typed
    os.write(w, b"ok\n")
    os.close(w)
    assert p.prompt(9.0, "Ready?", choices=("ok", "stop")) == "ok"


def _wait(cond, timeout_s: float = 5.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not cond():
        if time.monotonic() > deadline:
            raise AssertionError("timed out")
        time.sleep(0.01)
