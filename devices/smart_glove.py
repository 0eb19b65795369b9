"""handlab's smart-glove line protocol (paper 003): one text line per sample from the Arduino.

The glove of paper 003 has two flex sensors (index and middle finger) read through the
ADS1015 12-bit ADC of a SparkFun Qwiic flex-sensor board, and a force-sensitive resistor on the
thumb read by an analog input of the Arduino Mega 2560. The paper says only that the Arduino
prints "one line of data" per sample; the line layout below is handlab's own (version 1), so
that the firmware, the simulated glove and the serial driver all speak the same thing::

    S,<seq>,<t_ms>,<index>,<middle>,<fsr>*<hh>\\r\\n

``S``
    Tag of a sample line.
``seq``
    Sample counter, an unsigned integer incremented by one per sample (gaps mean lost lines;
    the firmware's ``uint32_t`` wraps to 0 after 4294967295).
``t_ms``
    The board's ``millis()`` when the sample was taken (unsigned integer, ms; wraps like
    ``seq``, after 49.7 days).
``index``, ``middle``
    ADS1015 conversion codes of the two flex sensors, read single ended: 0 .. 2047 (the
    positive half of the 12-bit two's-complement code; bending raises the flex resistance
    and lowers the code, paper eq. 1).
``fsr``
    ``analogRead`` of the thumb FSR divider on the Mega's 10-bit ADC, 0 .. 1023 (pressing
    lowers the FSR resistance and raises the code, paper eq. 2).
``hh``
    Two hexadecimal digits: the XOR of every byte before ``*`` (NMEA style), so that a line
    cut short or garbled on the wire is recognised instead of being read as a posture.

The line ends with ``\\r\\n`` (Arduino ``Serial.println``); a bare ``\\n`` is accepted too.
Lines starting with ``#`` are comments (the firmware's banner at reset, e.g.
``# handlab smart-glove 1 rate_hz=50``) and carry no sample.

:func:`format_line` writes a line, :func:`parse_line` reads one (strictly: every problem is a
:class:`LineError` naming what was wrong), :class:`LineBuffer` cuts a byte stream into lines,
and :class:`SampleAssembler` turns received bytes into sample blocks for a driver.
"""

from __future__ import annotations

import logging
import re
from typing import NamedTuple

import numpy as np

from handlab.models.checks import check_int

from .errors import DeviceValueError

__all__ = ["LineError", "GloveSample", "LINE_VERSION", "FLEX_RANGE", "FSR_RANGE", "CHANNELS",
           "MAX_LINE_BYTES", "checksum", "format_line", "parse_line", "is_comment",
           "LineBuffer", "SampleAssembler"]

logger = logging.getLogger(__name__)

LINE_VERSION = 1
#: ADS1015 single-ended output codes (the positive half of its 12-bit code).
FLEX_RANGE = (0, 2047)
#: Arduino Mega 2560 ``analogRead`` codes (10-bit).
FSR_RANGE = (0, 1023)
#: Channel order of the sample blocks.
CHANNELS = ("index", "middle", "fsr")
#: Longest line accepted (a valid line is at most 45 bytes); longer means no line end came.
MAX_LINE_BYTES = 96
_FIELDS = ("tag", "seq", "t_ms", "index", "middle", "fsr")
_RANGES = {"index": FLEX_RANGE, "middle": FLEX_RANGE, "fsr": FSR_RANGE}
_WHAT = {"index": "index flex sensor (ADS1015 12-bit code)",
         "middle": "middle flex sensor (ADS1015 12-bit code)",
         "fsr": "thumb FSR (10-bit analogRead code)"}


_SAMPLE = re.compile(rb"^(S,(\d{1,10}),(\d{1,10}),(-?\d{1,4}),(-?\d{1,4}),(\d{1,4}))\*([0-9A-Fa-f]{2})\Z")


class LineError(DeviceValueError):
    """A smart-glove line does not follow the line protocol.

    Raised by :func:`parse_line` for a garbled, partial or out-of-range line, and by
    :func:`format_line` for a value that is not an integer or out of its range. A
    :class:`~handlab.devices.errors.DeviceValueError`, hence a :class:`ValueError`.
    """


class GloveSample(NamedTuple):
    """One parsed sample line (raw ADC codes)."""

    seq: int
    t_ms: int
    index: int
    middle: int
    fsr: int


def checksum(body: bytes) -> int:
    """XOR of the bytes of ``body`` (everything before ``*``)."""
    c = 0
    for b in body:
        c ^= b
    return c


def _range_text(lo: int, hi: int | None) -> str:
    return f"{lo} .. {hi}" if hi is not None else f">= {lo}"


def _check_value(name: str, value: object, lo: int, hi: int | None) -> int:
    """``value`` as an int in ``lo .. hi``, or a LineError in the words of the line protocol."""
    v = check_int(name, value, error=LineError, message="{name} must be {expected}; got {value!r}")
    return check_int(name, v, lo, hi, error=LineError, expected=_range_text(lo, hi),
                     message="{name} value {value} is out of range; expected {expected}")


def format_line(seq: int, t_ms: int, index: int, middle: int, fsr: int) -> bytes:
    """One sample line, ``\\r\\n`` included.

    Parameters
    ----------
    seq : int
        Sample counter (>= 0).
    t_ms : int
        Board time (ms, >= 0).
    index, middle : int
        Flex-sensor ADC codes, 0 .. 2047.
    fsr : int
        FSR ADC code, 0 .. 1023.

    Returns
    -------
    bytes
        e.g. ``b"S,7,140,812,790,4*4B\\r\\n"``.

    Raises
    ------
    LineError
        A value is not an integer or is out of its range.
    """
    if (type(seq) is int and type(t_ms) is int and type(index) is int and type(middle) is int
            and type(fsr) is int and seq >= 0 and t_ms >= 0 and 0 <= index <= 2047
            and 0 <= middle <= 2047 and 0 <= fsr <= 1023):
        body = b"S,%d,%d,%d,%d,%d" % (seq, t_ms, index, middle, fsr)
        return body + b"*%02X\r\n" % checksum(body)
    vals = [_check_value("seq", seq, 0, None), _check_value("t_ms", t_ms, 0, None)]
    for name, v in (("index", index), ("middle", middle), ("fsr", fsr)):
        lo, hi = _RANGES[name]
        vals.append(_check_value(_WHAT[name], v, lo, hi))
    body = ("S," + ",".join(str(v) for v in vals)).encode("ascii")
    return body + b"*%02X\r\n" % checksum(body)


def is_comment(line: bytes | str) -> bool:
    """Whether ``line`` is a comment (starts with ``#``) or empty after its line end."""
    raw = line.encode("latin-1") if isinstance(line, str) else bytes(line)
    raw = raw.rstrip(b"\r\n")
    return raw.startswith(b"#") or raw == b""


def parse_line(line: bytes | str) -> GloveSample:
    """Read one sample line.

    Parameters
    ----------
    line : bytes or str
        One line, with or without its ``\\r\\n`` / ``\\n`` end.

    Returns
    -------
    GloveSample

    Raises
    ------
    LineError
        Naming what was wrong: garbage bytes (not printable ASCII), a partial line (no
        ``*hh`` checksum at its end, as when a line is cut off), a bad or mismatching
        checksum, the wrong tag or field count, a field that is not an integer, or an ADC
        value outside its range.
    """
    raw = line.encode("latin-1", "replace") if isinstance(line, str) else bytes(line)
    if raw.endswith(b"\n"):
        raw = raw[:-1]
    if raw.endswith(b"\r"):
        raw = raw[:-1]
    m = _SAMPLE.match(raw)
    if m is not None:       # the common case; anything else gets the diagnosis below
        seq, t_ms, index, middle, fsr = (int(v) for v in m.group(2, 3, 4, 5, 6))
        if (int(m.group(7), 16) == checksum(m.group(1)) and 0 <= index <= 2047
                and 0 <= middle <= 2047 and 0 <= fsr <= 1023):
            return GloveSample(seq, t_ms, index, middle, fsr)
    shown = raw[:60]
    for pos, b in enumerate(raw):
        if b < 0x20 or b > 0x7E:
            raise LineError(f"garbage bytes in smart-glove line {shown!r}: byte 0x{b:02X} at "
                            f"position {pos} is not printable ASCII; expected "
                            "'S,<seq>,<t_ms>,<index>,<middle>,<fsr>*<hh>'")
    if not raw:
        raise LineError("empty smart-glove line; expected 'S,<seq>,<t_ms>,<index>,<middle>,"
                        "<fsr>*<hh>'")
    if raw.startswith(b"#"):
        raise LineError(f"smart-glove line {shown!r} is a comment, not a sample (check "
                        "is_comment first)")
    star = raw.rfind(b"*")
    if star < 0 or len(raw) - star != 3:
        raise LineError(f"partial smart-glove line {shown!r}: no '*hh' checksum at its end "
                        "(the line was cut off or two lines ran together); expected "
                        "'S,<seq>,<t_ms>,<index>,<middle>,<fsr>*<hh>'")
    body, hh = raw[:star], raw[star + 1:]
    try:
        stated = int(hh, 16)
    except ValueError:
        raise LineError(f"smart-glove line {shown!r}: checksum {hh.decode()!r} is not two "
                        "hexadecimal digits") from None
    actual = checksum(body)
    if stated != actual:
        raise LineError(f"smart-glove line {shown!r}: checksum mismatch (line says "
                        f"{stated:02X}, its bytes give {actual:02X}); the line was garbled")
    fields = body.decode("ascii").split(",")
    if len(fields) != len(_FIELDS):
        raise LineError(f"smart-glove line {shown!r} has {len(fields)} fields; expected "
                        f"{len(_FIELDS)} ({', '.join(_FIELDS)})")
    if fields[0] != "S":
        raise LineError(f"smart-glove line {shown!r} starts with tag {fields[0]!r}; expected "
                        "'S' (a sample line)")
    vals = []
    for name, text in zip(_FIELDS[1:], fields[1:]):
        what = _WHAT.get(name, name)
        t = text.strip()
        if not t or not (t.isdigit() or (t[0] == "-" and t[1:].isdigit())):
            raise LineError(f"smart-glove line {shown!r}: {what} field {text!r} is not an "
                            "integer")
        v = int(t)
        lo, hi = _RANGES.get(name, (0, None))
        if v < lo or (hi is not None and v > hi):
            raise LineError(f"smart-glove line {shown!r}: {what} value {v} is out of range; "
                            f"expected {_range_text(lo, hi)}")
        vals.append(v)
    return GloveSample(*vals)


class LineBuffer:
    """Cut a byte stream into lines (as they arrive from a serial port, in any chunks).

    :meth:`feed` returns the complete lines (without their end); the unfinished tail waits
    for the next chunk. A tail longer than ``MAX_LINE_BYTES`` without a line end is garbage:
    it is dropped and reported by :meth:`feed` as a :class:`LineError` after the good lines
    are kept (see ``errors``).
    """

    def __init__(self, max_line_bytes: int = MAX_LINE_BYTES) -> None:
        self._tail = b""
        self.max_line_bytes = max_line_bytes
        self.errors: list[LineError] = []

    def feed(self, chunk: bytes) -> list[bytes]:
        data = self._tail + bytes(chunk)
        parts = data.split(b"\n")
        self._tail = parts.pop()
        if len(self._tail) > self.max_line_bytes:
            self.errors.append(LineError(
                f"garbage bytes: {len(self._tail)} bytes without a line end "
                f"(starting {self._tail[:24]!r}); dropped"))
            self._tail = b""
        return [p[:-1] if p.endswith(b"\r") else p for p in parts]

    @property
    def pending(self) -> bytes:
        """Bytes of the unfinished line."""
        return self._tail


class SampleAssembler:
    """Bytes from the glove -> sample blocks: lines cut, comments skipped, samples parsed.

    Parameters
    ----------
    strict : bool
        Raise the first :class:`LineError` (the simulated glove, where a bad line is a bug).
        Otherwise a bad line is counted in ``rejected``, logged, and skipped (a real serial
        port, where a line is garbled now and then, e.g. right after the port opens).

    Attributes
    ----------
    rejected : int
        Lines that could not be parsed.
    lost : int
        Samples missing according to the sequence counter.
    last_error : LineError or None
    """

    def __init__(self, *, strict: bool) -> None:
        self.strict = strict
        self._lines = LineBuffer()
        self.rejected = 0
        self.lost = 0
        self.last_error: LineError | None = None
        self._last_seq: int | None = None

    def _reject(self, err: LineError) -> None:
        if self.strict:
            raise err
        self.rejected += 1
        self.last_error = err
        logger.warning("%s", err)

    def feed(self, chunk: bytes) -> tuple[np.ndarray, np.ndarray]:
        """Parse the complete lines in ``chunk`` (plus what was pending).

        Returns
        -------
        codes : ndarray, shape (n, 3)
            ``index, middle, fsr`` ADC codes (float64).
        t_ms : ndarray, shape (n,)
            Board time of each sample (ms, float64).
        """
        lines = self._lines.feed(chunk)
        while self._lines.errors:
            self._reject(self._lines.errors.pop(0))
        rows, times = [], []
        for line in lines:
            if is_comment(line):
                continue
            try:
                s = parse_line(line)
            except LineError as err:
                self._reject(err)
                continue
            if self._last_seq is not None and s.seq > self._last_seq + 1:
                self.lost += s.seq - self._last_seq - 1
            self._last_seq = s.seq
            rows.append((s.index, s.middle, s.fsr))
            times.append(s.t_ms)
        if not rows:
            return np.empty((0, 3)), np.empty(0)
        return np.asarray(rows, dtype=np.float64), np.asarray(times, dtype=np.float64)
