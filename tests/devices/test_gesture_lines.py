"""The smart glove's line protocol (devices.smart_glove): round trips and malformed lines."""

from __future__ import annotations

import pytest

from handlab.devices.base import DeviceError
from handlab.devices.smart_glove import (FLEX_RANGE, FSR_RANGE, GloveSample, LineBuffer, LineError,
                                 SampleAssembler, checksum, format_line, is_comment, parse_line)


def _with_checksum(body: bytes) -> bytes:
    return body + b"*%02X" % checksum(body)


@pytest.mark.parametrize("values", [
    (0, 0, 0, 0, 0),
    (7, 140, 812, 790, 4),
    (65535, 4_294_967_295, FLEX_RANGE[1], FLEX_RANGE[1], FSR_RANGE[1]),
    (123456, 99, 1, 2047, 1023),
])
def test_round_trip(values: tuple[int, ...]) -> None:
    line = format_line(*values)
    assert line.endswith(b"\r\n") and line.count(b"\n") == 1
    assert parse_line(line) == GloveSample(*values)
    assert parse_line(line.decode("ascii")) == GloveSample(*values)       # str works too
    assert parse_line(line[:-2]) == GloveSample(*values)                  # no line end
    assert parse_line(line[:-2] + b"\n") == GloveSample(*values)          # bare LF


def test_known_bytes() -> None:
    # XOR of b"S,7,140,812,790,4" is 0x4C (computed by hand, byte by byte)
    assert format_line(7, 140, 812, 790, 4) == b"S,7,140,812,790,4*4C\r\n"


@pytest.mark.parametrize("line, match", [
    (b"S,7,140,812,79", r"partial smart-glove line .*no '\*hh' checksum"),
    (b"S,7,140,812,790,4*4", r"partial smart-glove line"),
    (b"S,7,\xff140,812,790,4*00", r"garbage bytes .*byte 0xFF at position 4"),
    (b"\x00\x13S,7,140,812,790,4*4C", r"garbage bytes .*byte 0x00 at position 0"),
    (_with_checksum(b"S,7,140,812"), r"has 4 fields; expected 6 \(tag, seq, t_ms, index, "
                                     r"middle, fsr\)"),
    (_with_checksum(b"S,7,140,812,790,4,5"), r"has 7 fields; expected 6"),
    (_with_checksum(b"S,7,140,2048,790,4"), r"index flex sensor \(ADS1015 12-bit code\) value "
                                            r"2048 is out of range; expected 0 \.\. 2047"),
    (_with_checksum(b"S,7,140,812,-3,4"), r"middle flex sensor .* value -3 is out of range"),
    (_with_checksum(b"S,7,140,812,790,1024"), r"thumb FSR \(10-bit analogRead code\) value "
                                              r"1024 is out of range; expected 0 \.\. 1023"),
    (_with_checksum(b"S,7,1a0,1,1,1"), r"t_ms field '1a0' is not an integer"),
    (_with_checksum(b"X,7,140,1,1,1"), r"starts with tag 'X'; expected 'S'"),
    (b"S,7,140,812,790,4*4D", r"checksum mismatch \(line says 4D, its bytes give 4C\)"),
    (b"S,7,140,812,790,4*ZZ", r"checksum 'ZZ' is not two hexadecimal digits"),
    (b"", r"empty smart-glove line"),
    (b"# handlab smart-glove 1", r"is a comment, not a sample"),
])
def test_malformed_lines_say_what_is_wrong(line: bytes, match: str) -> None:
    with pytest.raises(LineError, match=match):
        parse_line(line)


def test_line_error_is_a_device_error_and_a_value_error() -> None:
    with pytest.raises(DeviceError):
        parse_line(b"S,1")
    with pytest.raises(ValueError):
        parse_line(b"S,1")


@pytest.mark.parametrize("args, match", [
    ((0, 0, 2048, 0, 0), r"index flex sensor .* value 2048 is out of range"),
    ((0, 0, 0, 0, -1), r"thumb FSR .* value -1 is out of range; expected 0 \.\. 1023"),
    ((-1, 0, 0, 0, 0), r"seq value -1 is out of range; expected >= 0"),
    ((0, 0.5, 0, 0, 0), r"t_ms must be an integer; got 0.5"),
    ((0, 0, True, 0, 0), r"index flex sensor .* must be an integer; got True"),
])
def test_format_line_refuses_bad_values(args: tuple, match: str) -> None:
    with pytest.raises(LineError, match=match):
        format_line(*args)


def test_comments() -> None:
    assert is_comment(b"# handlab smart-glove 1 rate_hz=50\r\n")
    assert is_comment("\r\n")
    assert not is_comment(format_line(1, 2, 3, 4, 5))


@pytest.mark.parametrize("cut", [1, 3, 7, 11, 50])
def test_line_buffer_reassembles_any_chunking(cut: int) -> None:
    lines = [format_line(i, 20 * i, 800 - i, 700 + i, i) for i in range(6)]
    data = b"".join(lines)
    buf = LineBuffer()
    got = []
    for start in range(0, len(data), cut):
        got += buf.feed(data[start:start + cut])
    assert got == [line[:-2] for line in lines]
    assert buf.pending == b""


def test_line_buffer_drops_an_endless_line() -> None:
    buf = LineBuffer(max_line_bytes=32)
    assert buf.feed(b"x" * 40) == []
    assert len(buf.errors) == 1 and "40 bytes without a line end" in str(buf.errors[0])
    assert buf.feed(format_line(1, 2, 3, 4, 5)) == [format_line(1, 2, 3, 4, 5)[:-2]]


def test_assembler_strict_raises_lenient_counts() -> None:
    good = [format_line(i, 20 * i, 800, 700, 3) for i in range(5)]
    stream = (b"# banner\r\n" + good[0] + good[1] + b"S,2,40,80\r\n" + good[3] + good[4])
    lenient = SampleAssembler(strict=False)
    codes, t_ms = lenient.feed(stream)
    assert codes.shape == (4, 3) and t_ms.tolist() == [0.0, 20.0, 60.0, 80.0]
    assert lenient.rejected == 1 and lenient.lost == 1      # seq 2 missing
    assert "partial smart-glove line" in str(lenient.last_error)
    with pytest.raises(LineError, match="partial smart-glove line"):
        SampleAssembler(strict=True).feed(stream)
