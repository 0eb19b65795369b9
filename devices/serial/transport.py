"""The line transport shared by every handlab serial driver.

:class:`LineTransport` owns one port opened with ``serial.serial_for_url`` (a device path, a pty,
``socket://HOST:PORT``, ...). After :meth:`LineTransport.open` has waited for the device to boot
and checked its identity, an I/O thread of its own reads, assembles and checks lines, hands data
samples to the driver's callback stamped with the session clock, matches ``OK`` / ``ERR``
replies to commands, sends queued commands, keeps the device watchdog fed with ``PING`` and
notices a stalled or vanished device, which it reconnects with exponential backoff. The control
loop only ever queues commands (:meth:`LineTransport.send` never waits); blocking requests
(:meth:`LineTransport.request`) are for set-up and checks. The protocol is ``PROTOCOLS.md`` in
this package.

pyserial is imported when a port is opened, so ``import devices.serial`` works without it.
"""

from __future__ import annotations

import concurrent.futures
import errno
import functools
import logging
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from handlab.models.checks import INVALID_VALUE, check_positive

from ..base import SampleBlock
from ..errors import DeviceError, DeviceIOError, DeviceTypeError, DeviceValueError
from .lineproto import (MAX_LINE_BYTES, PROTOCOL_VERSION, LineAssembler, LineProtocolError,
                        format_field, format_line, parse_line)

__all__ = ["LineTransport", "SampleBuffer", "DeviceIdentity"]

logger = logging.getLogger(__name__)

_READ_TIMEOUT_S = 0.01
_BOOT_PING_S = 0.2
_MAX_QUEUE = 32
_CLOSE_FLUSH_S = 1.0


def _check_fields(tag: str, args: tuple[Any, ...]) -> None:
    """Raise :class:`LineProtocolError` now for a command the I/O thread could not format
    (a non-finite number, a bool, a field with a space, a line too long)."""
    n = sum(len(format_field(a)) + 1 for a in (tag, *args)) + 6 + 4   # " SEQ" and "*CS\n"
    if n > MAX_LINE_BYTES:
        raise LineProtocolError(f"{tag}: a command of about {n} bytes; the protocol allows at "
                                f"most {MAX_LINE_BYTES}")


#: ``_positive(param, value)``: ``value`` as a float > 0, or a DeviceValueError naming ``param``
_positive = functools.partial(check_positive, error=DeviceValueError, message=INVALID_VALUE,
                              expected="a positive number")


@dataclass(frozen=True)
class DeviceIdentity:
    """What a device answered to ``ID``: kind, firmware version, protocol version, number of
    channels, and the kind-specific fields after them (as strings)."""

    kind: str
    firmware: str
    protocol: int
    n_channels: int
    extra: tuple[str, ...] = ()


class SampleBuffer:
    """Samples handed from the I/O thread to the control loop (locked, bounded)."""

    def __init__(self, n_channels: int, capacity: int) -> None:
        self._lock = threading.Lock()
        self._t: deque[float] = deque()
        self._rows: deque[list[float]] = deque()
        self.n_channels = n_channels
        self.capacity = max(1, capacity)
        self.overflow_samples = 0

    def push(self, t_s: float, row: list[float]) -> None:
        with self._lock:
            self._t.append(t_s)
            self._rows.append(row)
            if len(self._t) > self.capacity:
                self._t.popleft()
                self._rows.popleft()
                self.overflow_samples += 1

    def drain(self) -> SampleBlock:
        """Every sample since the last drain: data (n, n_channels), timestamps (n,)."""
        with self._lock:
            t, rows = self._t, self._rows
            self._t, self._rows = deque(), deque()
        if not t:
            return SampleBlock(np.empty((0, self.n_channels)), np.empty(0))
        return SampleBlock(np.asarray(rows, dtype=np.float64), np.asarray(t, dtype=np.float64))


@dataclass
class _Outgoing:
    tag: str
    args: tuple[Any, ...]
    future: concurrent.futures.Future | None = None
    coalesce: str | None = None


@dataclass
class _Pending:
    text: str
    sent_at: float
    future: concurrent.futures.Future | None = field(default=None)


class _LinkLost(Exception):
    pass


class LineTransport:
    """One serial device that speaks the handlab line protocol.

    Parameters
    ----------
    port : str
        Anything ``serial.serial_for_url`` opens: ``/dev/ttyACM0``, ``COM3``, a pty path,
        ``socket://127.0.0.1:5000``.
    kind : str
        The ``KIND`` the device must report to ``ID`` (``"soft-glove"``, ``"hand"``, ...).
    role : str
        Role name used in messages.
    clock : callable returning float or None
        Session time (s) used to stamp samples; ``time.monotonic`` if None.
    baudrate : int
        Line speed (115200 for the reference firmware).
    on_data : callable(fields, t_s) or None
        Called in the I/O thread with the fields of every data line (tag, counter, values...)
        and its arrival time. Data lines during the handshake are passed on as well.
    stream : bool
        Send ``START`` after every (re)connection and ``STOP`` on close.
    boot_timeout_s : float
        How long to wait for a booting device (``HELLO`` or an answer to ``PING``) (s).
    reply_timeout_s : float
        A reply later than this counts as missed; a request fails after it (s).
    stall_timeout_s : float
        No valid line for this long: the device is stalled and is reconnected (s).
    keepalive_s : float
        Send ``PING`` when nothing was sent for this long (feeds the device watchdog) (s).
    reconnect_delay_s, reconnect_max_delay_s : float
        First and longest wait between reconnection attempts; the wait doubles (s).
    serial_options : dict or None
        Further keyword arguments for ``serial.serial_for_url`` (e.g. ``{"rtscts": True}``).
    raw_line : callable(line, t_s) -> bool, or None
        Offered every received line (bytes, without its end) before it is parsed as a
        protocol line; returning True means it was consumed (a device whose data lines have
        a format of their own, e.g. the smart glove's ``S,...`` lines). The hook calls
        :meth:`note_sample` for each sample it takes.
    handshake : bool
        False for a device that only streams and understands no commands (a plain sketch
        that prints sample lines): :meth:`open` then waits for the first sample instead of
        ``PING``/``ID``/``START``, no keep-alive is sent, and ``identity`` is unknown.
    """

    def __init__(self, port: str, kind: str, *, role: str, clock: Callable[[], float] | None = None,
                 baudrate: int = 115200,
                 on_data: Callable[[list[str], float], None] | None = None,
                 stream: bool = False, boot_timeout_s: float = 3.0,
                 reply_timeout_s: float = 0.5, stall_timeout_s: float = 1.0,
                 keepalive_s: float = 0.25, reconnect_delay_s: float = 0.5,
                 reconnect_max_delay_s: float = 8.0,
                 serial_options: dict[str, Any] | None = None,
                 raw_line: Callable[[bytes, float], bool] | None = None,
                 handshake: bool = True) -> None:
        if not isinstance(port, str) or not port:
            raise DeviceValueError(f"{role}: Invalid value for the 'port' parameter: expected a "
                                   f"port name or URL such as '/dev/ttyACM0', but got {port!r} "
                                   "instead.")
        if isinstance(baudrate, bool) or not isinstance(baudrate, int) or baudrate <= 0:
            raise DeviceValueError(f"{role}: Invalid value for the 'baudrate' parameter: "
                                   f"expected a positive integer, but got {baudrate!r} instead.")
        if clock is not None and not callable(clock):
            raise DeviceTypeError(f"{role}: clock must be a callable returning session seconds; "
                                  f"got {clock!r}")
        self.port = port
        self.kind = kind
        self.role = role
        self.clock = clock or time.monotonic
        self.baudrate = baudrate
        self.on_data = on_data
        self.stream = stream
        self.boot_timeout_s = _positive("boot_timeout_s", boot_timeout_s)
        self.reply_timeout_s = _positive("reply_timeout_s", reply_timeout_s)
        self.stall_timeout_s = _positive("stall_timeout_s", stall_timeout_s)
        self.keepalive_s = _positive("keepalive_s", keepalive_s)
        self.reconnect_delay_s = _positive("reconnect_delay_s", reconnect_delay_s)
        self.reconnect_max_delay_s = max(_positive("reconnect_max_delay_s", reconnect_max_delay_s),
                                         self.reconnect_delay_s)
        self.serial_options = dict(serial_options or {})
        self.raw_line = raw_line
        self.handshake = handshake
        self.identity: DeviceIdentity | None = None
        self.stream_rate_hz: float | None = None
        self._lock = threading.Lock()
        self._queue: deque[_Outgoing] = deque()
        self._pending: dict[int, _Pending] = {}
        self._seq = 0
        self._ser: Any = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._connected = False
        self._assembler = LineAssembler()
        self._last_counter: int | None = None
        self._last_rx = self._last_tx = 0.0
        self._last_data = time.monotonic()
        self.last_error: str | None = None
        self._counts = dict.fromkeys((
            "lines", "samples", "bad_lines", "gaps", "missing_samples", "commands",
            "replies", "error_replies", "missed_replies", "dropped_commands", "disconnects",
            "reconnects", "failed_reconnects", "stalls", "device_resets"), 0)
        self._latency: deque[float] = deque(maxlen=256)

    # -- public ----------------------------------------------------------------------------------

    @property
    def is_connected(self) -> bool:
        """True while the port is open and the device answered its handshake."""
        return self._connected

    @property
    def is_open(self) -> bool:
        return self._thread is not None

    def open(self) -> None:
        """Open the port, wait for the device to boot, check its identity, start the I/O
        thread. Raises :class:`DeviceIOError` naming the port when any of it fails."""
        if self._thread is not None:
            return
        self._stop.clear()
        self._connect()
        self._thread = threading.Thread(target=self._run, daemon=True,
                                        name=f"serial[{self.role}:{self.port}]")
        self._thread.start()

    def close(self) -> None:
        """Send what is queued (``STOP`` too if streaming), stop the thread, close the port."""
        thread = self._thread
        if thread is None:
            return
        if self.stream and self._connected:
            self.send("STOP")
        deadline = time.monotonic() + _CLOSE_FLUSH_S
        while time.monotonic() < deadline and self._connected:
            with self._lock:
                if not self._queue and not self._pending:
                    break
            time.sleep(0.005)
        self._stop.set()
        thread.join(timeout=5.0)
        if thread.is_alive():
            logger.warning("%s: the serial I/O thread did not stop within 5 s", self.role)
        self._thread = None
        self._close_port()

    def send(self, tag: str, *args: Any, urgent: bool = False,
             coalesce: str | None = None) -> bool:
        """Queue a command; never waits. Returns False when it was dropped (link down).

        ``urgent`` empties the queue and sends this command first (safe states);
        ``coalesce`` is a key: a queued, not yet sent command with the same key is dropped and
        this one queued last (set-points, where only the latest matters, e.g. ``"F"`` or
        ``"STIM1"``).

        Raises
        ------
        LineProtocolError
            A field cannot be written on the line (checked here, on the caller's thread, so
            that a bad field never reaches the I/O thread).
        """
        _check_fields(tag, args)
        return self._enqueue(_Outgoing(tag, args, None, coalesce), urgent)

    def request(self, tag: str, *args: Any) -> list[str]:
        """Send a command and wait for its reply; return the fields after ``OK SEQ``.

        Blocks (up to ``reply_timeout_s``): for set-up and checks, not for the control loop.
        Raises :class:`DeviceIOError` when the device refuses (``ERR``), does not answer in time,
        or the link is down.
        """
        if threading.current_thread() is self._thread:
            raise DeviceIOError(f"{self.role}: request() cannot run on the serial I/O thread")
        _check_fields(tag, args)
        fut: concurrent.futures.Future = concurrent.futures.Future()
        if not self._enqueue(_Outgoing(tag, args, fut), False):
            raise DeviceIOError(f"{self.role}: cannot send {tag} to {self.port}: the device is "
                                "not connected")
        wait = self.reply_timeout_s + 0.5      # the I/O thread fails it after reply_timeout_s
        try:
            return fut.result(wait)
        except concurrent.futures.TimeoutError:
            raise DeviceIOError(f"{self.role}: no reply to {tag} from {self.port} within "
                                f"{wait:g} s") from None

    def stats(self) -> dict[str, Any]:
        """Counters since construction: lines, samples, bad_lines, overlong_lines, gaps,
        missing_samples, commands, replies, error_replies, missed_replies, dropped_commands,
        disconnects, reconnects, failed_reconnects, stalls, device_resets; and the median and
        largest reply latency of the last 256 replies (ms, None before any)."""
        out: dict[str, Any] = dict(self._counts)
        out["overlong_lines"] = self._assembler.overlong
        lat = list(self._latency)
        out["reply_ms_median"] = float(np.median(lat)) * 1000 if lat else None
        out["reply_ms_max"] = max(lat) * 1000 if lat else None
        return out

    # -- connecting ------------------------------------------------------------------------------

    def _open_port(self) -> Any:
        try:
            import serial
        except ImportError as exc:
            raise DeviceIOError(f"{self.role}: opening {self.port!r} needs the 'pyserial' "
                                "package, which is not installed (pip install pyserial)") from exc
        options = dict(self.serial_options)
        if "://" not in self.port:
            # a device path: lock it, so that a second program cannot talk to the device too
            options.setdefault("exclusive", True)
        try:
            return serial.serial_for_url(self.port, baudrate=self.baudrate,
                                         timeout=_READ_TIMEOUT_S, write_timeout=1.0, **options)
        except (serial.SerialException, OSError, ValueError) as exc:
            hint = ("is the device plugged in and the port name right? 'handlab devices scan' "
                    "lists the serial ports")
            if getattr(exc, "errno", None) == errno.EACCES or "ermission denied" in str(exc):
                hint = "the user may lack permission (on Linux, join the 'dialout' group)"
            elif (getattr(exc, "errno", None) in (errno.EBUSY, errno.EAGAIN)
                  or "exclusively lock" in str(exc) or "busy" in str(exc).lower()):
                hint = ("the port is busy: another program (a serial monitor, another handlab) "
                        "has it open; close that program and try again")
            raise DeviceIOError(f"{self.role}: cannot open serial port {self.port!r}: {exc}; "
                                f"{hint}") from exc

    def _connect(self) -> None:
        ser = self._open_port()
        self._ser = ser
        self._assembler.reset()
        try:
            if not self.handshake:
                self._await_first_sample()
                self.identity = DeviceIdentity(self.kind, "unknown", PROTOCOL_VERSION, 0)
                self._last_counter = None
                self._last_rx = self._last_tx = time.monotonic()
                self._connected = True
                return
            self._await_boot()
            fields = self._exchange("ID")
            self.identity = self._parse_identity(fields)
            if self.stream:
                rate = self._exchange("START")
                self.stream_rate_hz = float(rate[0]) if rate else None
        except (DeviceError, _LinkLost) as exc:
            self._close_port()
            if isinstance(exc, _LinkLost):
                raise DeviceIOError(f"{self.role}: serial port {self.port!r} failed during the "
                                    f"handshake: {exc}") from exc
            raise
        self._last_counter = None
        self._last_rx = self._last_tx = time.monotonic()
        if self._counts["samples"] == 0:
            self._last_data = self._last_rx
        self._connected = True

    def _parse_identity(self, fields: list[str]) -> DeviceIdentity:
        if len(fields) < 4:
            raise DeviceIOError(f"{self.role}: the device on {self.port} answered ID with "
                                f"{' '.join(fields)!r}; expected KIND FW PROTO NCH")
        kind, fw, proto, nch, *extra = fields
        if kind != self.kind:
            raise DeviceIOError(f"{self.role}: the device on {self.port} is a {kind!r}, not a "
                                f"{self.kind!r}; check which port each device is on")
        if proto != str(PROTOCOL_VERSION) or not nch.isdigit():
            raise DeviceIOError(f"{self.role}: the {kind} on {self.port} speaks protocol "
                                f"{proto} (firmware {fw}); this handlab speaks protocol "
                                f"{PROTOCOL_VERSION}: flash the firmware from devices/firmware/")
        return DeviceIdentity(kind, fw, int(proto), int(nch), tuple(extra))

    def _await_boot(self) -> None:
        """PING until the device answers or says HELLO (it may be resetting)."""
        start = time.monotonic()
        deadline = start + self.boot_timeout_s
        next_ping = start
        pings: set[int] = set()
        seen: list[bytes] = []
        while True:
            now = time.monotonic()
            if now >= deadline:
                got = (f"; it sent {len(seen)} unreadable lines such as {seen[0]!r} (wrong baud "
                       "rate?)" if seen else "; it sent nothing")
                raise DeviceIOError(f"{self.role}: no answer from {self.port} within "
                                    f"{self.boot_timeout_s:g} s: expected handlab {self.kind} "
                                    f"firmware (protocol {PROTOCOL_VERSION}) at {self.baudrate} "
                                    f"baud{got}")
            if now >= next_ping:
                pings.add(self._write_now("PING"))
                next_ping = now + _BOOT_PING_S
            for fields in self._read_lines(seen):
                if fields[0] == "HELLO" or (fields[0] == "OK" and len(fields) > 1
                                            and fields[1].isdigit() and int(fields[1]) in pings):
                    return

    def _await_first_sample(self) -> None:
        deadline = time.monotonic() + self.boot_timeout_s
        first = self._counts["samples"]
        seen: list[bytes] = []
        while self._counts["samples"] == first:
            if time.monotonic() >= deadline:
                got = (f"; it sent {len(seen)} unreadable lines such as {seen[0]!r} (wrong baud "
                       "rate?)" if seen else "; it sent nothing")
                raise DeviceIOError(f"{self.role}: no {self.kind} sample from {self.port} within "
                                    f"{self.boot_timeout_s:g} s at {self.baudrate} baud{got}")
            self._read_lines(seen)

    def _exchange(self, tag: str, *args: Any) -> list[str]:
        """Send and wait for the reply on the calling thread (handshake only)."""
        seq = self._write_now(tag, *args)
        deadline = time.monotonic() + self.reply_timeout_s
        while time.monotonic() < deadline:
            for fields in self._read_lines(None):
                if fields[0] in ("OK", "ERR") and len(fields) > 1 and fields[1] == str(seq):
                    if fields[0] == "ERR":
                        raise DeviceIOError(f"{self.role}: the device on {self.port} refused "
                                            f"{tag}: {' '.join(fields[2:])}")
                    return fields[2:]
        raise DeviceIOError(f"{self.role}: no reply to {tag} from {self.port} within "
                            f"{self.reply_timeout_s:g} s")

    def _read_lines(self, bad: list[bytes] | None) -> list[list[str]]:
        """Read what is there (up to the read timeout); data lines go to ``on_data``."""
        try:
            data = self._ser.read(max(1, self._ser.in_waiting))
        except Exception as exc:        # SerialException, OSError: the port went away
            raise _LinkLost(f"{type(exc).__name__}: {exc}") from exc
        if not data:
            return []
        t_s = self.clock()
        out = []
        for line in self._assembler.feed(data):
            if self.raw_line is not None and self.raw_line(line, t_s):
                self._counts["lines"] += 1
                self._last_rx = time.monotonic()
                continue
            try:
                fields = parse_line(line)
            except LineProtocolError as exc:
                self._counts["bad_lines"] += 1
                if bad is not None and len(bad) < 3:
                    bad.append(line[:40])
                if self._counts["bad_lines"] in (1, 10, 100) or self._counts["bad_lines"] \
                        % 1000 == 0:
                    logger.warning("%s: dropped a bad line from %s (%d so far): %s", self.role,
                                   self.port, self._counts["bad_lines"], exc)
                continue
            self._counts["lines"] += 1
            self._last_rx = time.monotonic()
            if fields[0] in ("OK", "ERR", "HELLO"):
                out.append(fields)
            else:
                self._on_data_line(fields, t_s)
        return out

    def _on_data_line(self, fields: list[str], t_s: float) -> None:
        if len(fields) < 2 or not fields[1].isdigit():
            self._counts["bad_lines"] += 1
            return
        self.note_sample(int(fields[1]))
        if self.on_data is not None:
            try:
                self.on_data(fields, t_s)
            except (ValueError, IndexError) as exc:
                self._counts["bad_lines"] += 1
                logger.warning("%s: undecodable data line %s: %s", self.role, fields, exc)

    def note_sample(self, counter: int, modulo: int = 65536) -> None:
        """Count one sample and the samples its counter says were lost before it."""
        n = counter % modulo
        if self._last_counter is not None:
            missing = (n - self._last_counter - 1) % modulo
            if missing:
                self._counts["gaps"] += 1
                self._counts["missing_samples"] += missing
        self._last_counter = n
        self._counts["samples"] += 1
        self._last_data = time.monotonic()

    def silent_for(self) -> float:
        """Seconds since the last data sample (or since the link came up, before one)."""
        return time.monotonic() - self._last_data

    def _next_seq(self) -> int:
        self._seq = self._seq % 65535 + 1
        return self._seq

    def _write_now(self, tag: str, *args: Any) -> int:
        seq = self._next_seq()
        line = format_line(tag, seq, *args)
        try:
            self._ser.write(line)
        except Exception as exc:
            raise _LinkLost(f"writing failed: {type(exc).__name__}: {exc}") from exc
        self._last_tx = time.monotonic()
        self._counts["commands"] += 1
        return seq

    def _close_port(self) -> None:
        ser, self._ser = self._ser, None
        self._connected = False
        if ser is not None:
            try:
                ser.close()
            except Exception as exc:   # already failing; closing is best effort
                logger.debug("%s: closing %s: %r", self.role, self.port, exc)

    # -- the I/O thread --------------------------------------------------------------------------

    def _enqueue(self, out: _Outgoing, urgent: bool) -> bool:
        with self._lock:
            if not self._connected:
                self._counts["dropped_commands"] += 1
                n = self._counts["dropped_commands"]
                if out.future is None and (n == 1 or n % 100 == 0):
                    logger.warning("%s: %s not sent: %s is not connected (%d commands dropped "
                                   "so far)", self.role, out.tag, self.port, n)
                return False
            if urgent:
                for old in self._queue:
                    self._counts["dropped_commands"] += 1
                    if old.future is not None:
                        old.future.set_exception(DeviceIOError(
                            f"{self.role}: {old.tag} was superseded by {out.tag}"))
                self._queue.clear()
                self._queue.append(out)
            else:
                if out.coalesce:      # the older set-point goes; the new one queues last
                    kept = deque(o for o in self._queue if o.coalesce != out.coalesce)
                    self._counts["dropped_commands"] += len(self._queue) - len(kept)
                    self._queue = kept
                if len(self._queue) >= _MAX_QUEUE:
                    old = self._queue.popleft()
                    self._counts["dropped_commands"] += 1
                    if old.future is not None:
                        old.future.set_exception(DeviceIOError(
                            f"{self.role}: {old.tag} dropped: the command queue is full"))
                self._queue.append(out)
        self._wake()
        return True

    def _wake(self) -> None:
        """End the I/O thread's wait for input early, so a command goes out at once."""
        cancel = getattr(self._ser, "cancel_read", None)
        if cancel is not None:
            try:
                cancel()
            except (OSError, AttributeError, NotImplementedError):
                pass            # the read times out within 10 ms anyway

    def _run(self) -> None:
        delay = self.reconnect_delay_s
        while not self._stop.is_set():
            if self._ser is None:
                if self._stop.wait(delay):
                    break
                try:
                    self._connect()
                except DeviceError as exc:
                    self._counts["failed_reconnects"] += 1
                    delay = min(2 * delay, self.reconnect_max_delay_s)
                    logger.warning("%s: reconnecting to %s failed (%s); next try in %.3g s",
                                   self.role, self.port, exc, delay)
                    continue
                delay = self.reconnect_delay_s
                self._counts["reconnects"] += 1
                logger.info("%s: reconnected to %s", self.role, self.port)
            try:
                self._pump()
            except _LinkLost as exc:
                self._lose_link(str(exc))
            except Exception as exc:  # a fault in a driver hook: never let the thread die quietly
                logger.exception("%s: the I/O thread of %s failed", self.role, self.port)
                self._lose_link(f"I/O thread fault: {type(exc).__name__}: {exc}")
        if self._ser is not None and self._connected:
            try:
                self._flush_queue()
            except _LinkLost:
                pass
        self._fail_all("the device was closed")

    def _pump(self) -> None:
        for fields in self._read_lines(None):
            self._on_reply(fields)
        self._flush_queue()
        now = time.monotonic()
        if self.handshake and now - self._last_tx >= self.keepalive_s:
            self._remember(self._write_now("PING"), "PING", None)
        with self._lock:
            late = [s for s, p in self._pending.items() if now - p.sent_at > self.reply_timeout_s]
            for s in late:
                p = self._pending.pop(s)
                self._counts["missed_replies"] += 1
                if p.future is not None:
                    p.future.set_exception(DeviceIOError(
                        f"{self.role}: no reply to {p.text!r} from {self.port} within "
                        f"{self.reply_timeout_s:g} s"))
        if now - self._last_rx > self.stall_timeout_s:
            self._counts["stalls"] += 1
            raise _LinkLost(f"the device sent nothing valid for {now - self._last_rx:.2f} s "
                            f"(stall timeout {self.stall_timeout_s:g} s)")

    def _flush_queue(self) -> None:
        while True:
            with self._lock:
                if not self._queue:
                    return
                out = self._queue.popleft()
            seq = self._write_now(out.tag, *out.args)
            self._remember(seq, " ".join([out.tag, *(str(a) for a in out.args)]), out.future)

    def _remember(self, seq: int, text: str, fut: concurrent.futures.Future | None) -> None:
        with self._lock:
            self._pending[seq] = _Pending(text, time.monotonic(), fut)

    def _on_reply(self, fields: list[str]) -> None:
        if fields[0] == "HELLO":
            self._counts["device_resets"] += 1
            logger.warning("%s: the device on %s reset itself (%s)", self.role, self.port,
                           " ".join(fields))
            self._last_counter = None
            if self.stream:
                self.send("START")
            return
        if len(fields) < 2 or not fields[1].isdigit():
            self._counts["bad_lines"] += 1
            return
        seq = int(fields[1])
        with self._lock:
            p = self._pending.pop(seq, None)
        if fields[0] == "ERR":
            self._counts["error_replies"] += 1
            what = p.text if p is not None else f"a line (seq {seq})"
            self.last_error = f"{what}: {' '.join(fields[2:])}"
            logger.warning("%s: the device on %s refused %s: %s", self.role, self.port, what,
                           " ".join(fields[2:]))
            if p is not None and p.future is not None:
                p.future.set_exception(DeviceIOError(f"{self.role}: the device on {self.port} "
                                                     f"refused {p.text!r}: "
                                                     f"{' '.join(fields[2:])}"))
            return
        if p is None:
            return                      # a late reply, already counted as missed
        self._counts["replies"] += 1
        self._latency.append(time.monotonic() - p.sent_at)
        if p.future is not None:
            p.future.set_result(fields[2:])

    def _lose_link(self, why: str) -> None:
        self._counts["disconnects"] += 1
        logger.warning("%s: lost %s (%s); reconnecting", self.role, self.port, why)
        self._close_port()
        self._fail_all(f"the link to {self.port} was lost ({why})")

    def _fail_all(self, why: str) -> None:
        with self._lock:
            items = [o.future for o in self._queue] + [p.future for p in self._pending.values()]
            self._counts["dropped_commands"] += len(self._queue)
            self._queue.clear()
            self._pending.clear()
        for fut in items:
            if fut is not None and not fut.done():
                fut.set_exception(DeviceIOError(f"{self.role}: {why}"))
