"""Framing of the handlab serial line protocol (``PROTOCOLS.md`` in this package, section 1).

Pure Python, no I/O: :func:`format_line` builds the bytes of one message, :func:`parse_line`
checks and splits one received line, and :class:`LineAssembler` cuts a byte stream (partial
reads, garbage, over-long lines) into lines.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from decimal import Decimal

from ..errors import DeviceValueError, shown

__all__ = ["PROTOCOL_VERSION", "MAX_LINE_BYTES", "LineProtocolError", "checksum",
           "format_field", "format_line", "parse_line", "LineAssembler"]

PROTOCOL_VERSION = 1
MAX_LINE_BYTES = 192


class LineProtocolError(DeviceValueError):
    """A line does not follow the handlab line protocol.

    Raised by :func:`parse_line` for a line without a valid checksum, with empty fields or
    not ASCII, by :func:`format_line` for a field or message that cannot be sent, and by the
    drivers for a data line with the wrong number of values. The link counts such lines as
    bad lines and goes on. A :class:`~handlab.devices.errors.DeviceValueError`, hence a
    :class:`ValueError`.
    """


def checksum(payload: bytes) -> int:
    """XOR of every byte of ``payload`` (the NMEA 0183 checksum)."""
    cs = 0
    for b in payload:
        cs ^= b
    return cs


def _plain(text: str) -> str:
    """A fixed-point number without trailing zeros, ``-0`` as ``0``."""
    if "." in text:
        text = text.rstrip("0").rstrip(".")
    return "0" if text in ("-0", "") else text


def format_field(value: object) -> str:
    """One field: ints as decimal, :class:`~decimal.Decimal` exactly (fixed point, trailing
    zeros dropped: this is how drivers write a value quantised with
    :func:`handlab.devices.safety.quantise`), floats with up to 6 decimals (no exponent), str
    as is.

    Raises
    ------
    LineProtocolError
        A bool, a non-finite number, or text that is not printable ASCII without spaces.
    """
    if isinstance(value, bool):
        raise LineProtocolError(f"a protocol field cannot be a bool; got {value!r}")
    if isinstance(value, int):
        if value.bit_length() > 64:
            raise LineProtocolError(f"a protocol field is at most a 64-bit integer; got "
                                    f"{shown(value)}")
        return str(value)
    if isinstance(value, Decimal):
        if not value.is_finite():
            raise LineProtocolError(f"a protocol field must be a finite number; got {value!r}")
        return _plain(format(value, "f"))
    if isinstance(value, float):
        if not math.isfinite(value):
            raise LineProtocolError(f"a protocol field must be a finite number; got {value!r}")
        return _plain(f"{value:.6f}")
    text = str(value)
    if not text or any(c == " " or c == "*" or not 0x20 < ord(c) < 0x7F for c in text):
        raise LineProtocolError(f"a protocol field must be printable ASCII without spaces or "
                                f"'*'; got {value!r}")
    return text


def format_line(tag: str, *fields: object) -> bytes:
    """The bytes of one message: ``TAG FIELD...*CS\\n``.

    Examples
    --------
    >>> format_line("PING", 1)
    b'PING 1*01\\n'
    """
    payload = " ".join([format_field(tag), *(format_field(f) for f in fields)]).encode("ascii")
    line = payload + b"*%02X\n" % checksum(payload)
    if len(line) > MAX_LINE_BYTES:
        raise LineProtocolError(f"message {payload[:40]!r}... is {len(line)} bytes long; the "
                                f"protocol allows at most {MAX_LINE_BYTES}")
    return line


def parse_line(line: bytes) -> list[str]:
    """Check the checksum of one line (without its line end) and split it into fields.

    Leading bytes outside printable ASCII are skipped first (noise after a reset).

    Raises
    ------
    LineProtocolError
        The checksum is missing or wrong, or the line is not ASCII.
    """
    start = 0
    while start < len(line) and not 0x20 <= line[start] <= 0x7E:
        start += 1
    body = line[start:].rstrip(b"\r")
    star = body.rfind(b"*")
    if star < 1 or len(body) - star != 3:
        raise LineProtocolError(f"line {bytes(line)!r} has no '*CS' checksum at its end")
    payload, cs_text = body[:star], body[star + 1:]
    try:
        cs = int(cs_text, 16)
        text = payload.decode("ascii")
    except (ValueError, UnicodeDecodeError):
        raise LineProtocolError(f"line {bytes(line)!r} is not ASCII with a hexadecimal "
                                "checksum") from None
    if cs != checksum(payload):
        raise LineProtocolError(f"line {bytes(line)!r}: checksum {cs_text.decode('ascii')} "
                                f"does not match the payload ({checksum(payload):02X})")
    fields = text.split(" ")
    if not fields[0] or any(not f for f in fields):
        raise LineProtocolError(f"line {bytes(line)!r} has empty fields")
    return fields


class LineAssembler:
    """Cut a byte stream into lines.

    Bytes are kept until a ``\\n`` arrives, so a line split over several reads comes out whole.
    A line longer than ``max_bytes`` is discarded up to the next ``\\n`` and counted in
    ``overlong``.
    """

    def __init__(self, max_bytes: int = MAX_LINE_BYTES) -> None:
        self.max_bytes = max_bytes
        self._buf = bytearray()
        self._discarding = False
        self.overlong = 0

    def reset(self) -> None:
        """Forget a partial line (after a reconnection)."""
        self._buf.clear()
        self._discarding = False

    def feed(self, data: bytes) -> Iterable[bytes]:
        """Lines (without ``\\n``) completed by ``data``."""
        out: list[bytes] = []
        start = 0
        while True:
            nl = data.find(b"\n", start)
            chunk = data[start:] if nl < 0 else data[start:nl]
            if not self._discarding:
                self._buf += chunk
                if len(self._buf) > self.max_bytes:
                    self._buf.clear()
                    self._discarding = True
                    self.overlong += 1
            if nl < 0:
                return out
            if not self._discarding and self._buf:
                out.append(bytes(self._buf))
            self._buf.clear()
            self._discarding = False
            start = nl + 1
