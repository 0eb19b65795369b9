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
    Lines typed while no question was pending are not taken as answers to the next question.

    Parameters
    ----------
    rig : SessionRig
    stream : text file, optional
        Where the experimenter types (default ``sys.stdin``).
    """

    STOP_KEYS = ("e",)

    def __init__(self, rig: Any, stream: Any = None) -> None:
        super().__init__(rig)
        self._in = stream if stream is not None else sys.stdin
        self._lines: queue.Queue[str | None] = queue.Queue()
        self._asking = threading.Event()
        self._reader = threading.Thread(target=self._read, name="console-keys", daemon=True)
        self._reader.start()

    def _read(self) -> None:
        for line in iter(self._in.readline, ""):
            estop = getattr(self.rig, "estop", None)
            if (not self._asking.is_set() and estop is not None
                    and line.strip().lower() in self.STOP_KEYS):
                estop.request("console key")
                continue
            self._lines.put(line)
        self._lines.put(None)                    # end of input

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
