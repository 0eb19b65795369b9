"""The emergency stop: Ctrl-C (SIGINT) or the console key.

On the first stop every device refuses further commands at once (a latch, set in the handler:
nothing the rest of the current tick asks for reaches an actuator) and a thread of its own
puts every actuator in its safe state (not the handler itself: the main thread may be inside a
driver's lock when the signal lands). Inside a trial's tick loop the loop then ends the trial
at its next tick (:class:`handlab.protocols.context.EmergencyStopped`), elsewhere (a rest, a prompt)
the handler raises it directly. The runner marks the attempt as aborted, keeps everything it
recorded and asks the experimenter what to do (retry, skip, stop). A second Ctrl-C before that
question is answered stops the run at once.
"""

from __future__ import annotations

import _thread
import signal
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager

from handlab.protocols.context import EmergencyStopped

__all__ = ["EmergencyStop"]


class EmergencyStop:
    """One session's emergency stop.

    Parameters
    ----------
    safe_state : callable
        Puts every actuator in its safe state (``SessionRig.safe_state``).
    block : callable(bool) or None
        Latches (True) or releases (False) every device's commands
        (``SessionRig.block_commands``).
    """

    def __init__(self, safe_state: Callable[[], None],
                 block: Callable[[bool], None] | None = None) -> None:
        self._safe_state = safe_state
        self._block = block
        self._stopper: threading.Thread | None = None
        self._event = threading.Event()
        self._pending_source: str | None = None
        self.source: str | None = None
        #: True while a tick loop runs (it ends the trial itself at the next tick)
        self.in_loop = False

    def is_set(self) -> bool:
        return self._event.is_set()

    def clear(self) -> None:
        """Re-arm after the experimenter has decided what to do: commands flow again."""
        self.wait_safe()
        self._event.clear()
        self.source = None
        if self._block is not None:
            self._block(False)

    def wait_safe(self, timeout_s: float = 5.0) -> None:
        """Wait until the stop's safe-state thread has finished."""
        t = self._stopper
        if t is not None:
            t.join(timeout_s)

    def trigger(self, source: str) -> bool:
        """Stop now: commands latched, actuators made safe by a thread of their own, flag set.
        Returns False if it was already set."""
        if self._event.is_set():
            return False
        self.source = source
        if self._block is not None:
            self._block(True)
        self._event.set()
        self._stopper = threading.Thread(target=self._safe_state, name="emergency-stop",
                                         daemon=True)
        self._stopper.start()
        return True

    def request(self, source: str) -> None:
        """Ask for a stop from another thread (the console key): the main thread handles it
        as it would a Ctrl-C."""
        self._pending_source = source
        _thread.interrupt_main(signal.SIGINT)

    def _handler(self, signum: int, frame: object) -> None:
        source, self._pending_source = self._pending_source or "SIGINT", None
        if not self.trigger(source):
            raise KeyboardInterrupt          # a second stop: end the run now
        if not self.in_loop:
            raise EmergencyStopped(source)

    @contextmanager
    def armed(self) -> Iterator["EmergencyStop"]:
        """Install the SIGINT handler for the duration (main thread only; elsewhere Python's
        default Ctrl-C behaviour is kept)."""
        if threading.current_thread() is not threading.main_thread():
            yield self
            return
        previous = signal.signal(signal.SIGINT, self._handler)
        try:
            yield self
        finally:
            signal.signal(signal.SIGINT, previous)
