"""``driver = "browser"``: the subject's screen as a page in a web browser.

:class:`BrowserDisplay` is a :class:`~handlab.devices.base.Display`: ``show(**fields)`` merges
the fields into the screen's state and hands the change to a sender thread, which sends it to
the page over the WebSocket of a :class:`~handlab.devices.browser.server.DisplayServer`
(``show`` never waits for the network). The page draws the widgets the protocol's display
role names (``shows = [...]``, :mod:`handlab.devices.browser.widgets`) and acknowledges every
frame it paints.

Timing. Every update carries the session time it was made (``show`` called). The page pings
the server every 250 ms; from the round trips it estimates the offset between its own clock
(``performance.now()``) and the server's monotonic clock (the sample with the shortest round
trip of the last 20). An update drawn in one ``requestAnimationFrame`` callback is on the
screen when the next frame starts: the page acknowledges it with that next frame's
``requestAnimationFrame`` time, converted to the server's clock. The display latency of an
update is the time from ``show`` to that moment, on the monotonic clock; ``painted_s`` is that
moment on the session clock, mapped by the clock readings of the last update the frame shows
(so every update of a frame has the same ``painted_s``, and on a simulated clock it is never
before the updates it shows). Each trial stores these as the stream ``<role>_latency`` (see
:meth:`BrowserDisplay.trial_streams`).

Watchdog. :meth:`BrowserDisplay.silent_for` is the time since the page was last heard from, or
since the oldest update it has not acknowledged, or since it went away: the session's input
watchdog fails the trial when that exceeds ``ack_timeout_s`` and the runner waits for the page
to come back before the next trial, as for a silent armband.
"""

from __future__ import annotations

import collections
import json
import logging
import math
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np

from handlab.devices.base import Display
from handlab.devices.errors import DeviceTypeError, DeviceValueError, shown

from .server import DisplayServer
from .widgets import WIDGETS, cue_duration_s, widget_problems

__all__ = ["BrowserDisplay", "DEFAULT_SHOWS", "LATENCY_CHANNELS", "PAGE_SERVED_HOOKS"]

logger = logging.getLogger(__name__)

#: the widgets of a display role that names none
DEFAULT_SHOWS = ("instruction", "countdown")
#: columns of a trial's ``<role>_latency`` stream (its time stamps: the update's sent_s)
LATENCY_CHANNELS = ["seq", "painted_s", "latency_s"]
#: trial parameters the target widget draws with, if the trial has them
_TARGET_PARAMS = ("target_radius", "dwell_s")
#: ``devices check`` waits at least this long for someone to open the page (s)
CHECK_CONNECT_WAIT_S = 10.0
#: called with ``(role, url)`` each time a browser display starts serving its page (e.g. by
#: :class:`handlab.devices.browser.kiosk.KioskWindows`, which opens a window on it)
PAGE_SERVED_HOOKS: list[Callable[[str, str], None]] = []


def _jsonable(field: str, value: Any) -> Any:
    """``value`` as JSON the page reads: tuples and arrays as lists, numpy scalars as
    numbers, NaN and infinities as null."""
    if value is None or isinstance(value, (bool, str)):
        return value
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        v = float(value)
        return v if math.isfinite(v) else None
    if isinstance(value, np.ndarray):
        value = value.tolist()
    if isinstance(value, (list, tuple)):
        return [_jsonable(field, v) for v in value]
    if isinstance(value, Mapping):
        return {str(k): _jsonable(field, v) for k, v in value.items()}
    raise DeviceTypeError(f"show({field}=...): the browser display sends numbers, strings, "
                          f"booleans, None and lists of them; got {shown(value)}")


class BrowserDisplay(Display):
    """The subject's screen in a browser page served by handlab.

    Parameters
    ----------
    role : str
        The protocol's display role.
    clock : callable
        Session time (s).
    shows : sequence of str
        The widgets to draw (names of :data:`~handlab.devices.browser.widgets.WIDGETS`);
        empty means :data:`DEFAULT_SHOWS`.
    host : str
        Address to serve on; 127.0.0.1 by default. Any other address puts a random token in
        the URL.
    port : int
        TCP port, 0 (the default) for a free one.
    ack_timeout_s : float
        How long the page may be gone or leave an update unacknowledged before the watchdog
        fails the trial (s).

    Attributes
    ----------
    mirror : callable or None
        Called with every ``show`` (in a dry run, the simulated world sees what the page
        shows).
    frame_rate_hz : float or None
        The page's measured frame rate (its last report).
    connections : int
        Pages that connected since :meth:`open`.
    """

    driver = "browser"

    def __init__(self, role: str, clock: Callable[[], float], *, shows: Sequence[str] = (),
                 host: str = "127.0.0.1", port: int = 0, ack_timeout_s: float = 1.0) -> None:
        super().__init__(role)
        problems = widget_problems(list(shows), key=f"{role}.shows")
        if problems:
            raise DeviceValueError("; ".join(problems))
        if not isinstance(host, str) or not host:
            raise DeviceValueError(f"{role}: host must be an address such as '127.0.0.1'; got "
                                   f"{shown(host)}")
        if isinstance(port, bool) or not isinstance(port, int) or not 0 <= port <= 65535:
            raise DeviceValueError(f"{role}: port must be an integer from 0 (a free port) to "
                                   f"65535; got {shown(port)}")
        if (isinstance(ack_timeout_s, bool) or not isinstance(ack_timeout_s, (int, float))
                or not math.isfinite(ack_timeout_s) or ack_timeout_s <= 0):
            raise DeviceValueError(f"{role}: ack_timeout_s must be a number of seconds > 0; "
                                   f"got {shown(ack_timeout_s)}")
        self.clock = clock
        self.shows = tuple(shows) or DEFAULT_SHOWS
        self.ack_timeout_s = float(ack_timeout_s)
        self.mirror: Callable[..., None] | None = None
        self.frame_rate_hz: float | None = None
        self.connections = 0
        self._server = DisplayServer(host, port, on_message=self._on_message,
                                     on_connect=self._on_connect,
                                     on_disconnect=self._on_disconnect)
        self._lock = threading.Lock()
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._sender: threading.Thread | None = None
        self._state: dict[str, Any] = {}
        self._pending: dict[str, Any] = {}
        self._outbox: list[dict[str, Any]] = []
        self._snapshot = False
        self._seq = 0
        self._last_t = 0.0
        self._params: dict[str, Any] = {}
        # updates since the last trial_streams(): seq, sent_s, sent (monotonic), painted
        self._rec_seq: list[int] = []
        self._rec_sent_s: list[float] = []
        self._rec_wall: list[float] = []
        self._rec_painted: list[float] = []     # monotonic time of the frame
        self._rec_painted_s: list[float] = []   # the same on the session clock
        self._unpainted = 0                     # first record not yet painted
        self._unacked: collections.deque[tuple[int, float]] = collections.deque()
        self._acked_seq = 0
        self._heard: float | None = None        # monotonic time the page last spoke
        self._gone_since = time.monotonic()     # no page since then

    # -- life cycle ---------------------------------------------------------------------------

    def open(self) -> None:
        """Start serving the page (see :attr:`url`)."""
        self._server.start()
        self._stop.clear()
        self._gone_since = time.monotonic()
        self._sender = threading.Thread(target=self._send_loop, daemon=True,
                                        name=f"display-sender-{self.role}")
        self._sender.start()
        super().open()
        logger.info("%s: the subject's screen is at %s", self.role, self.url)
        for hook in list(PAGE_SERVED_HOOKS):
            hook(self.role, self.url)

    def close(self) -> None:
        super().close()
        self._stop.set()
        self._wake.set()
        if self._sender is not None:
            self._sender.join(timeout=5.0)
            self._sender = None
        self._server.stop()

    @property
    def url(self) -> str:
        """The page to open on the subject's monitor (with its token, if any)."""
        return self._server.url

    @property
    def connected(self) -> bool:
        """A page is connected."""
        return self._server.connected

    def info(self) -> dict[str, Any]:
        return {**super().info(), "host": self._server.host, "port": self._server.port,
                "shows": list(self.shows), "ack_timeout_s": self.ack_timeout_s}

    # -- what the subject sees ----------------------------------------------------------------

    def trial_started(self, entry: Mapping[str, Any]) -> None:
        """A trial begins: its parameters (``entry["spec"]``, the plan entry's trial
        parameters) give the countdowns of its cues and the target's radius and dwell."""
        self._params = dict(entry.get("spec") or {})

    def show(self, **state: Any) -> None:
        """Update the named fields of the screen (never waits for the page)."""
        now_s = float(self.clock())
        wall = time.monotonic()
        fields = {k: _jsonable(k, v) for k, v in state.items()}
        if "cue" in fields:
            total = cue_duration_s(str(fields["cue"]), self._params)
            fields["countdown"] = (None if total is None
                                   else {"total_s": total, "start_s": now_s})
        if fields.get("target") is not None:
            for name in _TARGET_PARAMS:
                if name not in fields and name in self._params:
                    fields[name] = _jsonable(name, self._params[name])
        with self._lock:
            self._seq += 1
            self._last_t = now_s
            self._state.update(fields)
            self._pending.update(fields)
            self._rec_seq.append(self._seq)
            self._rec_sent_s.append(now_s)
            self._rec_wall.append(wall)
            self._rec_painted.append(math.nan)
            self._rec_painted_s.append(math.nan)
            self._unacked.append((self._seq, wall))
        self._wake.set()
        if self.mirror is not None:
            self.mirror(**state)

    @property
    def state(self) -> dict[str, Any]:
        """What the page shows (as sent)."""
        with self._lock:
            return dict(self._state)

    # -- the watchdog -------------------------------------------------------------------------

    def silent_for(self) -> float | None:
        """Seconds since the page was last heard from, since the oldest update it has not
        acknowledged, or since it went away; infinite before the first page connects (the
        runner waits for it before the first trial)."""
        now = time.monotonic()
        if self.connections == 0:
            return math.inf                     # no page yet: no trial can begin
        if not self._server.connected or self._heard is None:
            return now - self._gone_since
        quiet = now - self._heard
        with self._lock:
            if self._unacked:
                quiet = max(quiet, now - self._unacked[0][1])
        return quiet

    # -- per-trial streams --------------------------------------------------------------------

    def trial_streams(self) -> list[tuple[str, list[str], str, np.ndarray, np.ndarray]]:
        """The updates since the last call as one stream, and start a new one.

        Waits (wall time, at most ``ack_timeout_s``) for a connected page to acknowledge the
        updates it has not yet: one it has not painted within its limit counts as unpainted.

        Returns
        -------
        list of (name, channels, units, t_s, data)
            One stream, ``<role>_latency``: ``t_s`` the session time of each update (s),
            ``data`` of shape (n_updates, 3), columns ``seq`` (the update's number),
            ``painted_s`` (session time of the frame that painted it, the same for every
            update of one frame) and ``latency_s`` (from ``show`` to that frame, measured on
            the monotonic clock; equal to ``painted_s - t_s`` on the wall clock), NaN for an
            update no frame painted (the page was gone).
        """
        deadline = time.monotonic() + self.ack_timeout_s
        while self._server.connected and time.monotonic() < deadline:
            with self._lock:
                if not self._unacked:
                    break
            time.sleep(0.002)
        with self._lock:
            seq = np.asarray(self._rec_seq, dtype=np.float64)
            sent = np.asarray(self._rec_sent_s, dtype=np.float64)
            painted_s = np.asarray(self._rec_painted_s, dtype=np.float64)
            # the latency is measured on the monotonic clock (in a rehearsal on the simulated
            # clock, session time runs faster than the page's)
            latency = np.asarray(self._rec_painted, dtype=np.float64) - np.asarray(
                self._rec_wall, dtype=np.float64)
            self._rec_seq, self._rec_sent_s, self._rec_wall = [], [], []
            self._rec_painted, self._rec_painted_s = [], []
            self._unpainted = 0
        data = np.column_stack([seq, painted_s, latency]) if len(seq) else np.empty((0, 3))
        return [(f"{self.role}_latency", list(LATENCY_CHANNELS), "s", sent, data)]

    # -- devices check ------------------------------------------------------------------------

    def check(self, seconds: float) -> dict[str, Any]:
        """``handlab devices check``: wait up to ``max(seconds, CHECK_CONNECT_WAIT_S)`` s (10 s)
        for the page, then send updates at 30 Hz for ``seconds`` and measure their latency
        and the page's frame rate.

        Returns
        -------
        dict
            ``ok``, ``errors`` (list of str), ``connected``, ``url``, ``frame_rate_hz``,
            ``updates``, ``painted``, ``latency_p50_ms``, ``latency_p99_ms`` and
            ``answered`` (one line for the report).
        """
        logger.warning("%s: open %s on the subject's screen", self.role, self.url)
        out: dict[str, Any] = {"url": self.url, "connected": False, "errors": []}
        patience = max(float(seconds), CHECK_CONNECT_WAIT_S)
        wait = time.monotonic() + patience
        while not (self.connected and self._heard is not None) and time.monotonic() < wait:
            time.sleep(0.05)
        if not self.connected:
            out.update(ok=False, errors=[f"no page connected within {patience:g} s; open "
                                         f"{self.url} on the subject's screen"])
            return out
        out["connected"] = True
        self.trial_streams()                   # start counting here
        n = max(int(seconds * 30), 10)
        for i in range(n):
            self.show(cue="check", text=f"Display check {i + 1}/{n}")
            time.sleep(1 / 30)
        (_, _, _, _, data), = self.trial_streams()
        lat = data[:, 2][np.isfinite(data[:, 2])] if len(data) else np.empty(0)
        self.show(cue="rest", text="")
        out.update(updates=int(len(data)), painted=int(lat.size),
                   frame_rate_hz=self.frame_rate_hz)
        if lat.size:
            out["latency_p50_ms"] = float(np.percentile(lat, 50) * 1e3)
            out["latency_p99_ms"] = float(np.percentile(lat, 99) * 1e3)
        if lat.size < len(data):
            out["errors"].append(f"the page painted {lat.size} of {len(data)} updates")
        fps = "frame rate not reported" if self.frame_rate_hz is None else \
            f"{self.frame_rate_hz:.1f} frames/s"
        if lat.size:
            out["answered"] = (f"page connected, {fps}, latency p50 "
                               f"{out['latency_p50_ms']:.1f} ms / p99 "
                               f"{out['latency_p99_ms']:.1f} ms ({lat.size} updates)")
        out["ok"] = not out["errors"]
        return out

    # -- the page's side ----------------------------------------------------------------------

    def _on_connect(self) -> None:
        with self._lock:
            self.connections += 1
            self._snapshot = True
            self._heard = time.monotonic()      # the handshake is the page's first word
        self._wake.set()
        logger.info("%s: a page connected", self.role)

    def _on_disconnect(self) -> None:
        self._gone_since = time.monotonic()
        self._heard = None
        logger.warning("%s: the subject's page went away", self.role)

    def _on_message(self, text: str) -> None:
        try:
            msg = json.loads(text)
            kind = msg["type"]
        except (ValueError, KeyError, TypeError):
            logger.warning("%s: the page sent a message that is not handlab's: %r", self.role,
                           text[:80])
            return
        self._heard = time.monotonic()
        if kind == "ping":
            fps = msg.get("fps")
            if isinstance(fps, (int, float)) and fps > 0:
                self.frame_rate_hz = float(fps)
            with self._lock:
                self._outbox.append({"type": "pong", "id": msg.get("id"), "t0": msg.get("t0")})
            self._wake.set()
        elif kind == "ack":
            self._acknowledged(msg)

    def _acknowledged(self, msg: Mapping[str, Any]) -> None:
        """Frame painted: every update up to ``seq`` is on the screen since ``painted_ms``
        (the page's rAF time on the server's monotonic clock, ms; null before the page has
        an offset)."""
        seq = msg.get("seq")
        painted_ms = msg.get("painted_ms")
        if not isinstance(seq, int) or isinstance(seq, bool):
            return
        painted = (float(painted_ms) / 1e3 if isinstance(painted_ms, (int, float))
                   and not isinstance(painted_ms, bool) else math.nan)
        with self._lock:
            self._acked_seq = max(self._acked_seq, seq)
            while self._unacked and self._unacked[0][0] <= seq:
                self._unacked.popleft()
            first = i = self._unpainted
            n = len(self._rec_seq)
            while i < n and self._rec_seq[i] <= seq:
                i += 1
            if i > first:
                # one frame shows every update up to seq: it cannot be painted before the
                # last of them was made (a clock estimate closer than that is the estimate's
                # error, not a negative latency), nor before an earlier frame. Its time goes
                # onto the session clock once, by the last update's pair of clock readings,
                # so that every update of the frame has the same paint time.
                last = i - 1
                painted = max(painted, self._rec_wall[last])
                painted_s = painted + self._rec_sent_s[last] - self._rec_wall[last]
                if first > 0 and math.isfinite(self._rec_painted_s[first - 1]):
                    painted = max(painted, self._rec_painted[first - 1])
                    painted_s = max(painted_s, self._rec_painted_s[first - 1])
                for k in range(first, i):
                    self._rec_painted[k] = painted
                    self._rec_painted_s[k] = painted_s
            self._unpainted = i

    def _config(self) -> dict[str, Any]:
        return {"type": "config", "role": self.role, "shows": list(self.shows),
                "widgets": {n: list(WIDGETS[n].fields) for n in self.shows}}

    def _send_loop(self) -> None:
        while not self._stop.is_set():
            self._wake.wait(0.25)
            self._wake.clear()
            with self._lock:
                out: list[dict[str, Any]] = []
                if self._snapshot:
                    self._snapshot = False
                    out += [self._config(), {"type": "update", "seq": self._seq, "t":
                                             self._last_t, "full": True,
                                             "fields": dict(self._state)}]
                    self._pending.clear()
                elif self._pending:
                    out.append({"type": "update", "seq": self._seq, "t": self._last_t,
                                "fields": self._pending})
                    self._pending = {}
                out += self._outbox
                self._outbox = []
            for msg in out:
                if msg["type"] == "pong":
                    msg["server_ms"] = time.monotonic() * 1e3
                    msg["session_s"] = float(self.clock())
                self._server.send(json.dumps(msg, allow_nan=False))

