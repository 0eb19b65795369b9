"""Framing of the handlab serial line protocol (devices/serial/lineproto.py)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from handlab.devices.base import DeviceError
from handlab.devices.serial.lineproto import (MAX_LINE_BYTES, LineAssembler, LineProtocolError, checksum,
                                      format_field, format_line, parse_line)


def test_checksum_is_the_nmea_0183_xor() -> None:
    # The NMEA 0183 GLL example sentence "$GPGLL,4916.45,N,12311.12,W,225444,A,*1D"
    # (D. DePriest, "NMEA data", gpsinformation.org): the checksum covers the bytes between
    # '$' and '*'.
    assert checksum(b"GPGLL,4916.45,N,12311.12,W,225444,A,") == 0x1D


def test_ping_example_of_the_protocol_document(repo_root: Path) -> None:
    assert format_line("PING", 1) == b"PING 1*01\n"          # P^I^N^G^' '^'1' = 0x01
    assert "`PING 1*01`" in (repo_root / "devices" / "serial" / "PROTOCOLS.md").read_text()


@pytest.mark.parametrize("value, text", [
    (3, "3"), (-12, "-12"), (1.5, "1.5"), (0.0, "0"), (-0.0000001, "0"), (10.0, "10"),
    (0.0046, "0.0046"), (2.123456789, "2.123457"), ("grasp", "grasp"),
])
def test_fields(value: object, text: str) -> None:
    assert format_field(value) == text


@pytest.mark.parametrize("value, message", [
    (True, "cannot be a bool"), ("a b", "without spaces"), ("x*", "without spaces or '\\*'"),
    ("", "printable ASCII"),
])
def test_bad_fields(value: object, message: str) -> None:
    with pytest.raises(LineProtocolError, match=message):
        format_field(value)


_field = st.one_of(st.integers(-10**6, 10**6),
                   st.text(st.characters(min_codepoint=0x21, max_codepoint=0x7E,
                                         blacklist_characters="*"), min_size=1, max_size=8))


@settings(max_examples=200, deadline=None)
@given(tag=st.sampled_from(["F", "S", "STIM", "OK", "H"]), fields=st.lists(_field, max_size=8))
def test_format_then_parse_round_trips(tag: str, fields: list[object]) -> None:
    line = format_line(tag, *fields)
    assert line.endswith(b"\n") and len(line) <= MAX_LINE_BYTES
    assert parse_line(line[:-1]) == [tag, *(str(f) for f in fields)]
    assert parse_line(line[:-1] + b"\r") == [tag, *(str(f) for f in fields)]   # CRLF


def test_parse_skips_leading_noise_and_checks_the_sum() -> None:
    assert parse_line(b"\x00\xfe\x11HELLO hand 1.0 1*" + b"%02X" % checksum(b"HELLO hand 1.0 1")) \
        == ["HELLO", "hand", "1.0", "1"]
    with pytest.raises(LineProtocolError, match=r"checksum 02 does not match the payload \(01\)"):
        parse_line(b"PING 1*02")
    with pytest.raises(LineProtocolError, match="has no '\\*CS' checksum"):
        parse_line(b"PING 1")
    with pytest.raises(LineProtocolError, match="not ASCII with a hexadecimal checksum"):
        parse_line(b"PING 1*ZZ")
    with pytest.raises(LineProtocolError, match="empty fields"):
        parse_line(b"PING  1*" + b"%02X" % checksum(b"PING  1"))
    assert issubclass(LineProtocolError, DeviceError)


def test_too_long_a_message_is_refused() -> None:
    with pytest.raises(LineProtocolError, match=f"the protocol allows at most {MAX_LINE_BYTES}"):
        format_line("V", *([1.234567] * 40))


@settings(max_examples=200, deadline=None)
@given(cuts=st.lists(st.integers(0, 200), max_size=12))
def test_assembler_gives_the_same_lines_however_the_bytes_are_cut(cuts: list[int]) -> None:
    stream = b"".join(format_line("S", i, 1.25, 2.5) for i in range(6))
    points = sorted({min(c, len(stream)) for c in cuts})
    chunks = [stream[a:b] for a, b in zip([0, *points], [*points, len(stream)])]
    asm = LineAssembler()
    lines = [line for chunk in chunks for line in asm.feed(chunk)]
    assert [parse_line(x)[1] for x in lines] == [str(i) for i in range(6)]


def test_assembler_drops_an_overlong_line_and_keeps_the_next() -> None:
    asm = LineAssembler(max_bytes=20)
    out = list(asm.feed(b"x" * 15)) + list(asm.feed(b"y" * 15 + b"\nOK 1*" + b"\n"))
    assert out == [b"OK 1*"] and asm.overlong == 1
    asm.feed(b"partial")
    asm.reset()
    assert list(asm.feed(b"\n")) == []


def test_devices_serial_imports_without_pyserial(repo_root: Path) -> None:
    code = ("import sys; sys.modules['serial'] = None\n"
            "import handlab.devices.serial as s\n"
            "from handlab.devices.base import DeviceError\n"
            "g = s.SerialSoftGlove('/dev/ttyNONE0')\n"
            "try:\n    g.open()\nexcept DeviceError as e:\n    print(e)\n")
    out = subprocess.run([sys.executable, "-c", code], cwd=repo_root, capture_output=True,
                         text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.startswith("glove: opening '/dev/ttyNONE0' needs the 'pyserial' package")
