"""Experimenter prompts: answered on the console, or automatically (and logged) in dry runs."""

from __future__ import annotations

import queue
import sys
import threading
from typing import Any

__all__ = ["AutoPrompter", "ConsolePrompter"]


class AutoPrompter:
    """Answers every prompt with its first choice and performs the asked action on the
    simulated world. After a failed trial it retries until ``max_attempts``, then skips."""

    def __init__(self, rig: Any) -> None:
        self.rig = rig
        self.recorder = None
        #: notes taken while no trial was recording: ``(session time, text)``, which the
        #: runner stores as session events before the next trial
        self.pending_notes: list[tuple[float, str]] = []
        self._notes_lock = threading.Lock()

    def add_note(self, text: str, t_s: float | None = None) -> tuple[float, str]:
        """The experimenter marks the record (e.g. "electrode slipped"): an event of kind
        ``note`` at session time ``t_s`` (now by default) in the trial that is recording, or a
        session event when none is. Returns ``(t_s, text)``."""
        text = " ".join(str(text).split())
        if not text:
            raise ValueError("a note needs some text")
        if t_s is None:
            t_s = self.rig.now()
        with self._notes_lock:
            recorder = self.recorder
            if recorder is not None:
                recorder.event(t_s, "note", text, {"by": "experimenter"})
            else:
                self.pending_notes.append((t_s, text))
        return t_s, text

    def take_pending_notes(self) -> list[tuple[float, str]]:
        with self._notes_lock:
            notes, self.pending_notes = self.pending_notes, []
        return notes

    def prompt(self, t_s: float, text: str, *, action: str | None = None,
               choices: tuple[str, ...] = ("ok",), **data: Any) -> str:
        answer = choices[0]
        if action is not None:
            self.rig.perform(action, **data)
        if self.recorder is not None:
            self.recorder.event(t_s, "prompt", text,
                                {"answer": answer, "answered_by": "auto", "action": action})
        return answer

    def decide_after_failure(self, t_s: float, entry: Any, reason: str, attempts: int,
                             max_attempts: int) -> str:
        return "retry" if attempts < max_attempts else "skip"

    def decide_after_stop(self, t_s: float, entry: Any, reason: str) -> str:
        """After an emergency stop: an unattended run stops (resume it later)."""
        return "stop"


class ConsolePrompter(AutoPrompter):
    """Asks the experimenter on the terminal (stderr for the question, stdin for the answer).

    While no question is asked, typing ``e`` and Enter is an emergency stop, exactly as
    Ctrl-C: every actuator goes to its safe state at once and the trial ends at the next tick.
    ``n TEXT`` and Enter adds a note to the record at that moment (:meth:`add_note`), e.g.
    ``n electrode slipped``; ``n`` alone and Enter takes the time at once and the next line as
    its text. Other lines typed while no question was pending are not taken as answers to the
    next question.

    Parameters
    ----------
    rig : SessionRig
    stream : text file, optional
        Where the experimenter types (default ``sys.stdin``).
    """

    STOP_KEYS = ("e",)
    NOTE_KEYS = ("n", "note")

    def __init__(self, rig: Any, stream: Any = None) -> None:
        super().__init__(rig)
        self._in = stream if stream is not None else sys.stdin
        self._lines: queue.Queue[str | None] = queue.Queue()
        self._asking = threading.Event()
        self._reader = threading.Thread(target=self._read, name="console-keys", daemon=True)
        self._reader.start()

    def _read(self) -> None:
        note_at: float | None = None            # "n" alone: the note's time, its text next
        for line in iter(self._in.readline, ""):
            estop = getattr(self.rig, "estop", None)
            asking = self._asking.is_set()
            if not asking and estop is not None and line.strip().lower() in self.STOP_KEYS:
                estop.request("console key")
                continue
            if note_at is not None:
                self._note(line, note_at)
                note_at = None
                continue
            if not asking:
                key, _, text = line.strip().partition(" ")
                if key.lower() in self.NOTE_KEYS:
                    if text.strip():
                        self._note(text, None)
                    else:
                        note_at = self._now()
                        sys.stderr.write("[experimenter] note (Enter to store): ")
                        sys.stderr.flush()
                    continue
            self._lines.put(line)
        self._lines.put(None)                    # end of input

    def _now(self) -> float | None:
        try:
            return self.rig.now()
        except RuntimeError:                     # the session clock is not set yet
            return None

    def _note(self, text: str, t_s: float | None) -> None:
        if t_s is None:
            t_s = self._now()
        if t_s is None or not text.strip():
            sys.stderr.write("[experimenter] note not stored: "
                             + ("no text\n" if t_s is not None else "the session has not "
                                "started\n"))
            return
        t_s, text = self.add_note(text, t_s)
        sys.stderr.write(f"[experimenter] note at {t_s:.1f} s: {text}\n")
        sys.stderr.flush()

    def _ask(self, text: str, choices: tuple[str, ...]) -> str:
        while True:                               # drop what was typed before the question
            try:
                if self._lines.get_nowait() is None:
                    self._lines.put(None)
                    break
            except queue.Empty:
                break
        self._asking.set()
        try:
            while True:
                sys.stderr.write(f"\n[experimenter] {text} [{'/'.join(choices)}] ")
                sys.stderr.flush()
                line = self._lines.get()
                if line is None:
                    self._lines.put(None)
                    return choices[0]
                answer = line.strip().lower() or choices[0]
                if answer in choices:
                    return answer
                sys.stderr.write(f"please answer one of {', '.join(choices)}\n")
        finally:
            self._asking.clear()

    def prompt(self, t_s: float, text: str, *, action: str | None = None,
               choices: tuple[str, ...] = ("ok",), **data: Any) -> str:
        answer = self._ask(text, choices)
        if self.recorder is not None:
            self.recorder.event(t_s, "prompt", text,
                                {"answer": answer, "answered_by": "experimenter", "action": action})
        return answer

    def decide_after_failure(self, t_s: float, entry: Any, reason: str, attempts: int,
                             max_attempts: int) -> str:
        return self._ask(f"Trial failed: {reason}. What now?", ("retry", "skip", "stop"))

    def decide_after_stop(self, t_s: float, entry: Any, reason: str) -> str:
        return self._ask(f"{reason.capitalize()}: every actuator is in its safe state and the "
                         "trial is kept as aborted. What now?", ("retry", "skip", "stop"))
