"""The reference firmware in devices/firmware/, built for the host with g++ against an Arduino
stand-in (tests/fakes/arduino) and run on a pty, speaks the same protocol as the Python
emulators: the same conformance checks run against both, and every driver's ``check()``
passes against the firmware."""

from __future__ import annotations

import os
import shutil
import subprocess
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest
import serial

from handlab.devices.serial import DRIVERS
from handlab.devices.serial.emulators import EMULATORS
from handlab.devices.serial.lineproto import LineAssembler, format_line, parse_line
from handlab.devices.smart_glove import parse_line as parse_glove_line

TESTS = Path(__file__).resolve().parents[1]
FIRMWARE = TESTS.parent / "devices" / "firmware"
SHIM = TESTS / "fakes" / "arduino"
SKETCHES = {"soft-glove": "soft_glove", "smart-glove": "smart_glove", "stimulator": "stimulator",
            "vibro-motor": "vibro_motor", "hand": "hand"}
DRIVER_OF = {"soft-glove": "soft-glove", "smart-glove": "smart-glove",
             "stimulator": "stimulator", "vibro-motor": "vibro-motor", "hand": "serial-hand"}

needs_gxx = pytest.mark.skipif(shutil.which("g++") is None,
                               reason="g++ is needed to build the firmware for the host")


@pytest.fixture(scope="module")
def builds(tmp_path_factory: pytest.TempPathFactory) -> Callable[[str], Path]:
    out = tmp_path_factory.mktemp("firmware")
    built: dict[str, Path] = {}

    def build(kind: str) -> Path:
        if kind not in built:
            name = SKETCHES[kind]
            exe = out / name
            cmd = ["g++", "-std=c++11", "-Wall", "-Wextra", "-Werror", f"-I{SHIM}",
                   f"-I{FIRMWARE / 'libraries' / 'HandlabLine' / 'src'}",
                   "-x", "c++", str(FIRMWARE / name / f"{name}.ino"), "-x", "none",
                   str(FIRMWARE / "libraries" / "HandlabLine" / "src" / "HandlabLine.cpp"),
                   str(SHIM / "arduino_host.cpp"), "-o", str(exe)]
            res = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
            assert res.returncode == 0, res.stderr
            built[kind] = exe
        return built[kind]
    return build


class _Board:
    """A firmware process whose Serial is the master end of a pty."""

    def __init__(self, exe: Path, env: dict[str, str]) -> None:
        master, slave = os.openpty()
        self.port = os.ttyname(slave)
        os.close(slave)
        self.proc = subprocess.Popen([str(exe)], pass_fds=[master],
                                     env={**os.environ, "HANDLAB_SERIAL_FD": str(master), **env})
        os.close(master)

    def stop(self) -> None:
        self.proc.kill()
        self.proc.wait(5)


@pytest.fixture
def board(builds: Callable[[str], Path]) -> Iterator[Callable[..., str]]:
    started: list[_Board] = []

    def start(kind: str, **env: str) -> str:
        b = _Board(builds(kind), env)
        started.append(b)
        return b.port
    yield start
    for b in started:
        b.stop()


@pytest.fixture
def emulator() -> Iterator[Callable[..., str]]:
    started = []

    def start(kind: str, **env: str) -> str:
        e = EMULATORS[kind](boot_s=int(env.get("HANDLAB_BOOT_MS", "0")) / 1000).start_pty()
        started.append(e)
        return e.port
    yield start
    for e in started:
        e.stop()


class _Talk:
    """Raw protocol exchanges over pyserial."""

    def __init__(self, port: str) -> None:
        self.ser = serial.serial_for_url(port, baudrate=115200, timeout=0.05)
        self.asm = LineAssembler()
        self.seq = 0

    def lines(self, timeout_s: float = 0.5) -> list[bytes]:
        out, deadline = [], time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            out += self.asm.feed(self.ser.read(4096))
            if out:
                return out
        return out

    def ask(self, tag: str, *args: object) -> list[str]:
        self.seq += 1
        self.ser.write(format_line(tag, self.seq, *args))
        deadline = time.monotonic() + 1.0
        while time.monotonic() < deadline:
            for line in self.lines(0.1):
                try:
                    f = parse_line(line)
                except ValueError:
                    continue
                if f[0] in ("OK", "ERR") and f[1] == str(self.seq):
                    return f
        raise AssertionError(f"no reply to {tag}")

    def boot(self) -> None:
        deadline = time.monotonic() + 3.0
        while time.monotonic() < deadline:
            try:
                self.ask("PING")
                return
            except AssertionError:
                continue
        raise AssertionError("the device did not boot")


# (kind, command, arguments, expected reply fields after "OK SEQ" / the ERR code)
CONFORMANCE = [
    ("soft-glove", "ID", (), ["soft-glove", "1.0", "1", "3", "30.0"]),
    ("soft-glove", "F", (1.5, 0, 10), []),
    ("soft-glove", "F", (31, 0, 0), "RANGE"),
    ("soft-glove", "F", (1, 2), "ARGS"),
    ("soft-glove", "START", (), ["2.0"]),
    ("smart-glove", "ID", (), ["smart-glove", "1.0", "1", "3"]),
    ("stimulator", "ID", (), ["stimulator", "1.0", "1", "3", "8.0", "20.0", "120", "0.30"]),
    ("stimulator", "STIM", (1, 120, 0.276, 8, 20), []),
    ("stimulator", "STIM", (1, 121, 0.2, 1, 1), "RANGE"),
    ("stimulator", "STIM", (3, 10, 0.2, 1, 1), "ARGS"),
    ("stimulator", "OFF", (), []),
    ("stimulator", "START", (), "STATE"),
    ("vibro-motor", "ID", (), ["vibro-motor", "1.0", "1", "1", "5000"]),
    ("vibro-motor", "VIB", (250,), []),
    ("vibro-motor", "VIB", (5001,), "RANGE"),
    ("hand", "ID", (), ["hand", "1.0", "1", "3", "3", "Nm", "3.00", "1.50"]),
    ("hand", "V", (1.0, -1.0, 0), []),
    ("hand", "V", (3.5, 0, 0), "RANGE"),
    ("hand", "CLOSE", (0.5, 0.5, 0), []),
    ("hand", "CLOSE", (2.0, 0, 0), "RANGE"),
    ("hand", "PRESHAPE", ("hook",), []),
    ("hand", "PRESHAPE", ("fist",), "ARGS"),
    ("hand", "FRAME", ("F700AA11AA11",), []),
    ("hand", "FRAME", ("F700AD41AD41",), []),
    ("hand", "FRAME", ("F700AC31AC31",), []),
    ("hand", "FRAME", ("F700AA11AA12",), "ARGS"),
    ("hand", "FRAME", ("F700BB11BB11",), "ARGS"),
    ("hand", "JUMP", (), "UNKNOWN"),
]


@needs_gxx
@pytest.mark.parametrize("backend", ["firmware", "emulator"])
@pytest.mark.parametrize("kind, tag, args, expected", CONFORMANCE,
                         ids=[f"{k}-{t}-{i}" for i, (k, t, _, _) in enumerate(CONFORMANCE)])
def test_firmware_and_emulator_answer_alike(backend: str, kind: str, tag: str, args: tuple,
                                            expected: object,
                                            request: pytest.FixtureRequest) -> None:
    port = request.getfixturevalue("board" if backend == "firmware" else "emulator")(kind)
    talk = _Talk(port)
    try:
        talk.boot()
        reply = talk.ask(tag, *args)
        if isinstance(expected, str):
            assert reply[0] == "ERR" and reply[2] == expected, reply
        else:
            assert reply[0] == "OK" and reply[2:] == expected, reply
    finally:
        talk.ser.close()


@needs_gxx
@pytest.mark.parametrize("backend", ["firmware", "emulator"])
def test_bad_checksum_and_banner_alike(backend: str, request: pytest.FixtureRequest) -> None:
    port = request.getfixturevalue("board" if backend == "firmware" else "emulator")(
        "hand", HANDLAB_BOOT_MS="300")           # HELLO after pyserial's open() flushed input
    talk = _Talk(port)
    try:
        talk.boot()
        talk.ser.write(b"PING 9*00\n")
        got = [parse_line(x) for x in talk.lines(0.5)]
        assert ["ERR", "0", "CHECKSUM"] in got
    finally:
        talk.ser.close()
    time.sleep(0.1)                               # (a pty shows no DTR: the board sees
    talk = _Talk(port)                            # the hang-up) reopening resets it: HELLO
    try:
        deadline, hello = time.monotonic() + 3.0, None
        while hello is None and time.monotonic() < deadline:
            for line in talk.lines(0.2):
                f = parse_line(line)
                if f[0] == "HELLO":
                    hello = f
        assert hello == ["HELLO", "hand", "1.0", "1"]
    finally:
        talk.ser.close()


@needs_gxx
def test_smart_glove_firmware_prints_the_smart_glove_line_format(board: Callable) -> None:
    # the banner comes after pyserial's open() flushed input, as behind a real bootloader
    port = board("smart-glove", HANDLAB_BOOT_MS="300", HANDLAB_SIM_ADS="812,790",
                 HANDLAB_SIM_ANALOG="17")
    talk = _Talk(port)
    try:
        samples, comments, deadline = [], [], time.monotonic() + 3.0
        while len(samples) < 5 and time.monotonic() < deadline:
            for line in talk.lines(0.2):
                if line.startswith(b"#"):
                    comments.append(line)
                elif line.startswith(b"S,"):
                    samples.append(parse_glove_line(line))
        assert comments == [b"# handlab smart-glove 1 rate_hz=50\r"]
        assert [(s.index, s.middle, s.fsr) for s in samples] == [(812, 790, 17)] * len(samples)
        # one read may bring more than the five samples waited for: all of them consecutive
        assert len(samples) >= 5
        assert [s.seq for s in samples] == list(range(samples[0].seq,
                                                      samples[0].seq + len(samples)))
    finally:
        talk.ser.close()


@needs_gxx
@pytest.mark.parametrize("kind", sorted(SKETCHES))
def test_every_driver_checks_out_against_its_firmware(board: Callable, kind: str) -> None:
    port = board(kind, HANDLAB_BOOT_MS="600", HANDLAB_SIM_ANALOG="512,512,512,300,300,300")
    driver = DRIVERS[DRIVER_OF[kind]](port, boot_timeout_s=3.0)
    res = driver.check(duration_s=2.0 if kind == "soft-glove" else 1.0, n_pings=5)
    assert res["ok"], res["errors"]
    assert res["device_kind"] == kind and res["firmware"] == "1.0"
    if "rate_hz" in res:
        assert res["rate_hz"] == pytest.approx(res["expected_rate_hz"], rel=0.1)


def _pins(log: Path) -> list[tuple[int, str, int, int]]:
    """(millis, 'A'/'D', pin, value) of every output change the firmware made."""
    if not log.exists():
        return []
    return [(int(t), k, int(p), int(v)) for t, k, p, v in
            (line.split() for line in log.read_text().splitlines())]


@needs_gxx
def test_glove_firmware_drives_the_motors_and_its_watchdog_stops_them(
        board: Callable, tmp_path: Path) -> None:
    log = tmp_path / "pins.log"
    talk = _Talk(board("soft-glove", HANDLAB_PIN_LOG=str(log)))
    try:
        talk.boot()
        assert talk.ask("F", 15, 30, 0)[0] == "OK"
        time.sleep(0.1)
        pwm = {p: v for _, k, p, v in _pins(log) if k == "A"}
        assert pwm == {3: 128, 5: 255, 6: 0}             # 30 N / 255 steps per finger
        time.sleep(1.3)                                  # the host is silent for > 1 s
        pwm = {p: v for _, k, p, v in _pins(log) if k == "A"}
        assert pwm == {3: 0, 5: 0, 6: 0}
        assert talk.ask("F", 31, 0, 0)[2] == "RANGE"
    finally:
        talk.ser.close()


@needs_gxx
def test_vibration_firmware_runs_the_motor_for_the_on_time(board: Callable,
                                                          tmp_path: Path) -> None:
    log = tmp_path / "pins.log"
    talk = _Talk(board("vibro-motor", HANDLAB_PIN_LOG=str(log)))
    try:
        talk.boot()
        assert talk.ask("VIB", 300)[0] == "OK"
        time.sleep(0.5)
        on = [(t, v) for t, k, p, v in _pins(log) if k == "A" and p == 9]
        assert [v for _, v in on][-2:] == [255, 0]
        assert on[-1][0] - on[-2][0] == pytest.approx(300, abs=15)
    finally:
        talk.ser.close()


@needs_gxx
def test_stimulator_firmware_makes_the_biphasic_bursts(board: Callable, tmp_path: Path) -> None:
    log = tmp_path / "pins.log"
    talk = _Talk(board("stimulator", HANDLAB_PIN_LOG=str(log)))
    try:
        talk.boot()
        t0 = len(_pins(log))
        assert talk.ask("STIM", 0, 10, 0.02, 4, 10)[0] == "OK"   # 10 Hz, 2 ms of carrier
        time.sleep(0.35)
        assert talk.ask("OFF")[0] == "OK"
        time.sleep(0.05)
        events = _pins(log)[t0:]
        pos = [t for t, k, p, v in events if k == "D" and p == 2 and v == 1]   # A, + phase
        neg = [t for t, k, p, v in events if k == "D" and p == 3 and v == 1]   # A, - phase
        bursts: list[list[int]] = []
        # positive phases 1 ms apart form a burst; bursts are 100 ms apart, so a gap of up to
        # 20 ms (a loop run late on a loaded machine) still belongs to the same burst
        for t in pos:
            if bursts and t - bursts[-1][-1] <= 20:
                bursts[-1].append(t)
            else:
                bursts.append([t])
        assert len(bursts) >= 3
        assert all(len(b) == 2 for b in bursts[:-1])             # 2 ms = 2 carrier cycles
        starts = [b[0] for b in bursts]
        assert all(90 <= b - a <= 110 for a, b in zip(starts, starts[1:]))   # 10 Hz
        assert starts[-1] - starts[0] == pytest.approx(100 * (len(starts) - 1), abs=5)
        assert abs(len(neg) - len(pos)) <= 1                     # each + phase has its -
        assert not any(k == "D" and p in (4, 5, 6, 7) and v == 1 for _, k, p, v in events)
        last = {p: v for _, k, p, v in events if k == "D"}
        assert last[2] == 0 and last[3] == 0                    # off at the end
    finally:
        talk.ser.close()


def test_sketches_use_the_documented_constants() -> None:
    glove = (FIRMWARE / "soft_glove" / "soft_glove.ino").read_text()
    assert "MAX_FORCE_N = 30.0" in glove and '"soft-glove", "1.0", N_FINGERS, 2.0, 1000' in glove
    hand = (FIRMWARE / "hand" / "hand.ino").read_text()
    for code in ("0xAA && b[3] == 0x11", "0xAD && b[3] == 0x41", "0xAC && b[3] == 0x31"):
        assert code in hand
    stim = (FIRMWARE / "stimulator" / "stimulator.ino").read_text()
    assert "MAX_MA = 8.0, MAX_V = 20.0, MAX_HZ = 120.0, MAX_DUTY = 0.3" in stim
