"""The device end of the handlab line protocol, for emulators on a pty or a TCP socket.

:class:`LineDeviceEmulator` does what every handlab device does (``PROTOCOLS.md`` sections 1-3):
framing and checksum (its own code, written from the document, not the host's), reset when the
host opens the port, boot delay, ``HELLO``, the common commands, streaming, the host watchdog,
and fault injection. The device emulators are in :mod:`handlab.devices.serial.emulators`.
"""

from __future__ import annotations

import math
import os
import select
import socket
import threading
import time

__all__ = ["LineDeviceEmulator", "Refuse", "frame"]

_MAX_LINE = 192


def frame(text: str) -> bytes:
    """One device line: ``text*CS\\r\\n`` (as the firmware's ``endLine``)."""
    cs = 0
    for ch in text.encode("ascii"):
        cs ^= ch
    return f"{text}*{cs:02X}\r\n".encode("ascii")


def _unframe(line: bytes) -> list[str] | None:
    """Fields of a valid line, None for a bad checksum (the firmware's rules)."""
    i = 0
    while i < len(line) and not 0x20 <= line[i] <= 0x7E:
        i += 1
    body = line[i:].rstrip(b"\r")
    if len(body) < 4 or body[-3:-2] != b"*":
        return None
    cs = 0
    for ch in body[:-3]:
        cs ^= ch
    if body[-2:] != b"%02X" % cs:              # upper-case hex only, as the firmware
        return None
    try:
        return body[:-3].decode("ascii").split(" ")
    except (ValueError, UnicodeDecodeError):
        return None


class Refuse(Exception):
    """Raised by a command handler: the device answers ``ERR SEQ CODE TEXT``."""

    def __init__(self, code: str, text: str = "") -> None:
        super().__init__(code)
        self.code, self.text = code, text


class LineDeviceEmulator:
    """The device end of the handlab line protocol.

    Parameters
    ----------
    boot_s : float
        Time from a reset to ``HELLO``; input is discarded meanwhile (an Arduino bootloader
        takes 0.5-2 s).
    reset_on_open : bool
        Reset whenever the host opens the port (Arduino DTR auto-reset). A pty carries no DTR
        line: the emulator sees the host close the pty (a hang-up) and open it again, so a
        reopen within a few milliseconds of the close goes unnoticed.
    boot_noise : bytes
        Bytes sent right before ``HELLO`` (a bootloader's stray output).
    watchdog_s : float
        Actuators go safe when no valid line came from the host for this long.
    split_writes : bool
        Write every line in two pieces, 3 ms apart.
    rate_hz : float or None
        Rate of the data stream (None: no stream).
    """

    kind = "device"
    firmware = "1.0"
    n_channels = 0
    actuator = False
    default_rate_hz: float | None = None

    def __init__(self, *, boot_s: float = 0.0, reset_on_open: bool = True,
                 boot_noise: bytes = b"", watchdog_s: float = 1.0, split_writes: bool = False,
                 rate_hz: float | None = None) -> None:
        self.boot_s = boot_s
        self.reset_on_open = reset_on_open
        self.boot_noise = boot_noise
        self.watchdog_s = watchdog_s
        self.split_writes = split_writes
        self.rate_hz = rate_hz if rate_hz is not None else self.default_rate_hz
        self.port = ""
        self.received: list[list[str]] = []     # every valid command line
        self.bad_lines = 0
        self.resets = 0
        self.watchdog_trips = 0
        self.safe_calls = 0
        self.samples_sent = 0
        self._lock = threading.Lock()
        self._running = False
        self._stalled = False
        self._thread: threading.Thread | None = None
        self._master: int | None = None
        self._listener: socket.socket | None = None
        self._conn: socket.socket | None = None
        self._host_open = False
        self._buf = bytearray()
        self._pending_reset = False
        self._drop = 0
        self._reset_state()

    # -- life cycle ----------------------------------------------------------------------------

    def start_pty(self) -> "LineDeviceEmulator":
        """Serve on a new pty; :attr:`port` is its path."""
        master, slave = os.openpty()
        self.port = os.ttyname(slave)
        os.close(slave)      # the host opens it by name; until then the master sees a hang-up
        self._master = master
        self._start()
        return self

    def start_tcp(self, host: str = "127.0.0.1") -> "LineDeviceEmulator":
        """Serve on a TCP port of ``host``; :attr:`port` is ``socket://host:port``."""
        lst = socket.create_server((host, 0))
        lst.setblocking(False)
        self._listener = lst
        self.port = f"socket://{host}:{lst.getsockname()[1]}"
        self._start()
        return self

    def _start(self) -> None:
        self._running = True
        self._thread = threading.Thread(target=self._run, daemon=True,
                                        name=f"emulator[{self.kind}]")
        self._thread.start()

    def stop(self) -> None:
        """Stop serving and release the pty or socket."""
        self._running = False
        if self._thread is not None:
            self._thread.join(timeout=5.0)
            self._thread = None
        self._release()

    def __enter__(self) -> "LineDeviceEmulator":
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def _release(self) -> None:
        for attr in ("_conn", "_listener"):
            s = getattr(self, attr)
            if s is not None:
                s.close()
                setattr(self, attr, None)
        if self._master is not None:
            os.close(self._master)
            self._master = None
        self._host_open = False

    # -- faults --------------------------------------------------------------------------------

    def inject(self, data: bytes) -> None:
        """Send raw bytes to the host now (garbage, a partial line...)."""
        self._write(data)

    def drop_samples(self, n: int) -> None:
        """Lose the next ``n`` samples on the wire (their counter values are skipped)."""
        self._drop = n

    def stall(self) -> None:
        """Hang: read nothing, send nothing, until :meth:`resume` or a reset."""
        self._stalled = True

    def resume(self) -> None:
        self._stalled = False

    def reset(self) -> None:
        """Reset now, as after a brown-out: outputs safe, boot, ``HELLO``."""
        self._pending_reset = True

    def drop_connection(self) -> None:
        """TCP only: close the current connection; the device keeps listening."""
        with self._lock:
            if self._conn is not None:
                self._conn.close()
                self._conn = None
            self._host_open = False

    def unplug(self) -> None:
        """The port disappears (USB cable pulled): stop and close the pty or socket."""
        self.stop()

    # -- the loop ------------------------------------------------------------------------------

    def _reset_state(self) -> None:
        self.streaming = False
        self._booted_at = time.monotonic() + self.boot_s
        self._said_hello = False
        self._last_host = time.monotonic()
        self._tripped = False
        self._next_sample = 0.0
        self._counter = 0
        self._buf = bytearray()
        self._held = b""
        self._stalled = False
        self.on_reset()

    def _do_reset(self) -> None:
        self.resets += 1
        self._reset_state()

    def _run(self) -> None:
        while self._running:
            self._poll_host()
            if not self._host_open:             # the board runs on with nobody listening
                if not self._stalled:
                    self._tick(time.monotonic(), offline=True)
                time.sleep(0.002)
                continue
            if self._pending_reset:
                self._pending_reset = False
                self._do_reset()
            now = time.monotonic()
            if self._stalled:
                time.sleep(0.002)
                continue
            data = self._read()
            if self._stalled:                   # stalled while reading: the bytes wait
                self._held += data
                continue
            if self._held:
                data, self._held = self._held + data, b""
            if now < self._booted_at:
                continue                        # the bootloader swallows everything
            if not self._said_hello:
                self._said_hello = True
                self._write(self.boot_noise + frame(f"HELLO {self.kind} {self.firmware} 1"))
                self._last_host = now
            if data:
                self._feed(data)
            self._tick(time.monotonic())

    def _poll_host(self) -> None:
        if self._master is not None:
            p = select.poll()
            p.register(self._master, select.POLLIN)
            hup = any(ev & select.POLLHUP for _, ev in p.poll(0))
            if hup and self._host_open:
                self._host_open = False
                self.on_host_closed()
            elif not hup and not self._host_open:
                self._host_open = True
                if self.reset_on_open:
                    self._do_reset()
        elif self._listener is not None and self._conn is None:
            try:
                conn, _ = self._listener.accept()
            except (BlockingIOError, OSError):
                return
            conn.setblocking(False)
            with self._lock:
                self._conn = conn
                self._host_open = True
            if self.reset_on_open:
                self._do_reset()

    def _read(self) -> bytes:
        try:
            if self._master is not None:
                r, _, _ = select.select([self._master], [], [], 0.002)
                return os.read(self._master, 4096) if r else b""
            conn = self._conn
            if conn is None:
                return b""
            r, _, _ = select.select([conn], [], [], 0.002)
            if not r:
                return b""
            data = conn.recv(4096)
            if not data:
                self.drop_connection()
                self.on_host_closed()
            return data
        except OSError:
            if self._conn is not None:
                self.drop_connection()
            self._host_open = False
            return b""

    def _write(self, data: bytes) -> None:
        pieces = [data[:len(data) // 2], data[len(data) // 2:]] if self.split_writes else [data]
        for i, piece in enumerate(pieces):
            if i:
                time.sleep(0.003)
            try:
                if self._master is not None:
                    os.write(self._master, piece)
                elif self._conn is not None:
                    self._conn.sendall(piece)
            except OSError:
                return

    def _feed(self, data: bytes) -> None:
        self._buf += data
        while True:
            nl = self._buf.find(b"\n")
            if nl < 0:
                if len(self._buf) > _MAX_LINE:
                    self._buf.clear()
                return
            line = bytes(self._buf[:nl])
            del self._buf[:nl + 1]
            if len(line) > _MAX_LINE:
                continue
            fields = _unframe(line)
            if fields is None:
                self.bad_lines += 1
                self._write(frame("ERR 0 CHECKSUM"))
                continue
            self._last_host = time.monotonic()
            self._tripped = False
            self.received.append(fields)
            self._command(fields)

    def _command(self, fields: list[str]) -> None:
        if len(fields) < 2 or not fields[1].isdigit():
            self._write(frame("ERR 0 ARGS missing sequence number"))
            return
        tag, seq, args = fields[0], fields[1], fields[2:]
        handler = getattr(self, f"cmd_{tag.lower()}", None) if tag.isalpha() else None
        try:
            if handler is None:
                raise Refuse("UNKNOWN", tag)
            reply = handler(args)
        except Refuse as r:
            self._write(frame(f"ERR {seq} {r.code}" + (f" {r.text}" if r.text else "")))
            return
        self._write(frame(" ".join(["OK", seq, *reply])))

    def _tick(self, now: float, offline: bool = False) -> None:
        if self.actuator and not self._tripped and now - self._last_host > self.watchdog_s:
            self._tripped = True                # once per silence, as the firmware
            self.watchdog_trips += 1
            self.go_safe()
        self.update(now)
        if self.streaming and self.rate_hz and not offline:
            if now >= self._next_sample:
                period = 1.0 / self.rate_hz
                self._next_sample = max(self._next_sample + period, now)
                if self._drop > 0:
                    self._drop -= 1
                else:
                    self._write(self.sample_line(self._counter, now))
                self._counter = (self._counter + 1) % 65536
                self.samples_sent += 1

    # -- common commands -------------------------------------------------------------------

    def cmd_ping(self, args: list[str]) -> list[str]:
        return []

    def cmd_id(self, args: list[str]) -> list[str]:
        return [self.kind, self.firmware, "1", str(self.n_channels), *self.id_extra()]

    def cmd_start(self, args: list[str]) -> list[str]:
        if not self.rate_hz:
            raise Refuse("STATE", "no data stream")
        self.streaming = True
        self._next_sample = time.monotonic()
        return [f"{self.rate_hz:.1f}"]

    def cmd_stop(self, args: list[str]) -> list[str]:
        self.streaming = False
        return []

    def cmd_safe(self, args: list[str]) -> list[str]:
        self.go_safe()
        return []

    @staticmethod
    def _numbers(args: list[str], n: int) -> list[float]:
        if len(args) != n:
            raise Refuse("ARGS", f"expected {n} values")
        try:
            values = [float(a) for a in args]
        except ValueError:
            raise Refuse("ARGS", "not a number") from None
        if not all(math.isfinite(v) for v in values):
            raise Refuse("ARGS", "not a number")
        return values

    # -- device hooks ------------------------------------------------------------------------

    def on_reset(self) -> None:
        """Outputs to their power-on (safe) values."""

    def on_host_closed(self) -> None:
        """The host closed the port (the device itself keeps running)."""

    def go_safe(self) -> None:
        self.safe_calls += 1

    def id_extra(self) -> list[str]:
        return []

    def update(self, now: float) -> None:
        """Advance the device's physics to ``now``."""

    def sample_line(self, counter: int, now: float) -> bytes:
        raise NotImplementedError
