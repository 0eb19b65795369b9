"""The Myo armband: protocol bytes (myohw.h), sample timing, and the BLE driver run through
bleak's own BleakClient / BleakScanner with a simulated armband as backend (tests/fakes)."""

from __future__ import annotations

import asyncio
import math
import os
import struct
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from handlab.devices.base import DeviceError
from handlab.devices.myo import (BATTERY_LEVEL_CHAR, CLASSIFIER_EVENT_CHAR, COMMAND_CHAR, CONTROL_SERVICE,
                         EMG_DATA_CHARS, FIRMWARE_VERSION_CHAR, IMU_DATA_CHAR, MYO_INFO_CHAR,
                         FirmwareVersion, MyoProtocolError, SampleClock, decode_battery,
                         decode_emg, decode_firmware_version, decode_imu, decode_myo_info,
                         deep_sleep_command, set_mode_command, sleep_mode_command,
                         user_action_command, vibrate2_command, vibrate_command)
from handlab.devices.myo_ble import MyoArmband, scan
from handlab.devices.safety import VibrationLimits

from ..fakes import FakeAir, FakeMyo
from ..fakes.fake_myo import emg_index, imu_index

ADDRESS = "D4:0A:1E:00:00:01"


# -- UUIDs --------------------------------------------------------------------------------------

# MYO_SERVICE_BASE_UUID from myohw.h, "in network order"; the short id replaces bytes 12-13.
_MYOHW_BASE = [0x42, 0x48, 0x12, 0x4a, 0x7f, 0x2c, 0x48, 0x47,
               0xb9, 0xde, 0x04, 0xa9, 0x00, 0x00, 0x06, 0xd5]


def _uuid_from_myohw(short: int) -> str:
    raw = list(_MYOHW_BASE)
    raw[12], raw[13] = short & 0xFF, short >> 8
    h = bytes(reversed(raw)).hex()
    return f"{h[:8]}-{h[8:12]}-{h[12:16]}-{h[16:20]}-{h[20:]}"


@pytest.mark.parametrize("constant, short", [
    (CONTROL_SERVICE, 0x0001), (MYO_INFO_CHAR, 0x0101), (FIRMWARE_VERSION_CHAR, 0x0201),
    (COMMAND_CHAR, 0x0401), (IMU_DATA_CHAR, 0x0402), (CLASSIFIER_EVENT_CHAR, 0x0103),
    (EMG_DATA_CHARS[0], 0x0105), (EMG_DATA_CHARS[1], 0x0205), (EMG_DATA_CHARS[2], 0x0305),
    (EMG_DATA_CHARS[3], 0x0405)])
def test_uuids_follow_myohw_h(constant: str, short: int) -> None:
    assert constant == _uuid_from_myohw(short)


def test_uuid_examples_quoted_in_myohw_h() -> None:
    from bleak.uuids import normalize_uuid_16
    assert CONTROL_SERVICE == "d5060001-a904-deb9-4748-2c7f4a124842"   # the header's example
    assert BATTERY_LEVEL_CHAR == normalize_uuid_16(0x2A19)


# -- decoders -----------------------------------------------------------------------------------

def test_decode_emg_two_samples_older_first() -> None:
    sample1 = [-128, -1, 0, 1, 127, 42, -42, 7]
    sample2 = [5, 6, 7, 8, -5, -6, -7, -8]
    rows = decode_emg(struct.pack("<8b8b", *sample1, *sample2))   # myohw_emg_data_t
    assert rows.dtype == np.int8 and rows.shape == (2, 8)
    assert rows.tolist() == [sample1, sample2]


def test_decode_imu_scales_and_byte_order() -> None:
    raw = (11585, 0, -11585, 0, 2048, -4096, 1024, 16, -32, 32000)   # myohw_imu_data_t
    imu = decode_imu(struct.pack("<10h", *raw))
    assert imu.quaternion == pytest.approx((11585 / 16384, 0.0, -11585 / 16384, 0.0))
    assert imu.accel_g == (1.0, -2.0, 0.5)                # MYOHW_ACCELEROMETER_SCALE 2048
    assert imu.gyro_dps == (1.0, -2.0, 2000.0)            # MYOHW_GYROSCOPE_SCALE 16
    assert math.isclose(sum(q * q for q in imu.quaternion), 1.0, abs_tol=1e-4)
    # little-endian on the wire: 00 40 is w = 0x4000 = 1.0 (MYOHW_ORIENTATION_SCALE 16384)
    assert decode_imu(bytes.fromhex("0040" + "00" * 18)).quaternion == (1.0, 0.0, 0.0, 0.0)
    assert decode_imu(struct.pack("<10h", *raw)).as_row().tolist() == pytest.approx(
        list(imu.quaternion + imu.accel_g + imu.gyro_dps))


def test_decode_firmware_info_and_battery() -> None:
    fw = decode_firmware_version(struct.pack("<4H", 1, 5, 1970, 2))   # myohw_fw_version_t
    assert fw == FirmwareVersion(1, 5, 1970, 2)
    assert (str(fw), fw.hardware) == ("1.5.1970", "REV-D")
    info = decode_myo_info(struct.pack("<6sHBBBBB7x", bytes.fromhex("0a0b0c0d0e0f"), 5, 0, 0,
                                       1, 0, 2))                      # myohw_fw_info_t
    assert (info.serial_number, info.unlock_pose, info.has_custom_classifier, info.sku) == \
        ("0a:0b:0c:0d:0e:0f", 5, True, 2)
    assert decode_battery(b"\x57") == 87


@pytest.mark.parametrize("decode, payload, message", [
    (decode_emg, bytes(15), r"An EMG notification \(myohw_emg_data_t\) must be 16 bytes long, "
                            r"but the payload is 15 bytes: 00 00"),
    (decode_emg, bytes(20), r"must be 16 bytes long, but the payload is 20 bytes"),
    (decode_imu, bytes(19), r"An IMU notification \(myohw_imu_data_t\) must be 20 bytes long, "
                            r"but the payload is 19 bytes"),
    (decode_firmware_version, bytes(7), r"firmware version \(myohw_fw_version_t\) must be 8 "
                                        r"bytes long, but the payload is 7 bytes"),
    (decode_myo_info, bytes(3), r"must be 20 bytes long, but the payload is 3 bytes"),
    (decode_battery, b"", r"battery level \(0x2A19\) must be 1 bytes long, but the payload is "
                          r"0 bytes: \(empty\)"),
])
def test_decoders_name_the_bad_length(decode: Callable[[bytes], object], payload: bytes,
                                      message: str) -> None:
    with pytest.raises(MyoProtocolError, match=message) as err:
        decode(payload)
    assert isinstance(err.value, DeviceError)


# -- commands -----------------------------------------------------------------------------------

@pytest.mark.parametrize("modes, expected", [
    # myohw_command_set_mode_t: header {command 0x01, payload_size 3}, emg, imu, classifier
    (("send_emg_raw", "send_data", "disabled"), "01 03 03 01 00"),
    ((3, 1, 0), "01 03 03 01 00"),
    (("none", "none", "disabled"), "01 03 00 00 00"),
    (("send_emg", "send_all", "enabled"), "01 03 02 03 01"),
    (("send_emg_raw", "send_raw", 0), "01 03 03 04 00"),
    (("none", "send_events", "enabled"), "01 03 00 02 01"),
])
def test_set_mode_bytes(modes: tuple, expected: str) -> None:
    assert set_mode_command(*modes).hex(" ") == expected


def test_default_set_mode_is_raw_emg_and_imu_data() -> None:
    assert set_mode_command() == bytes([0x01, 0x03, 0x03, 0x01, 0x00])


@pytest.mark.parametrize("command, expected", [
    # myohw_command_vibrate_t: {0x03, 1}, myohw_vibration_type_t
    (vibrate_command("none"), "03 01 00"), (vibrate_command("short"), "03 01 01"),
    (vibrate_command("medium"), "03 01 02"), (vibrate_command("long"), "03 01 03"),
    (vibrate_command(2), "03 01 02"),
    # myohw_command_set_sleep_mode_t: {0x09, 1}, myohw_sleep_mode_t
    (sleep_mode_command(never_sleep=True), "09 01 01"),
    (sleep_mode_command(never_sleep=False), "09 01 00"),
    # myohw_command_user_action_t: {0x0b, 1}, myohw_user_action_single
    (user_action_command(), "0b 01 00"),
    # myohw_command_deep_sleep_t: header only
    (deep_sleep_command(), "04 00"),
])
def test_command_bytes(command: bytes, expected: str) -> None:
    assert command.hex(" ") == expected


@pytest.mark.parametrize("steps, expected", [
    # myohw_command_vibrate2_t: {0x07, 18}, 6 x {uint16 duration_ms LE, uint8 strength}
    ([(300, 255)], "07 12 2c 01 ff" + " 00" * 15),
    ([(1000, 128), (500, 0), (65535, 1)], "07 12 e8 03 80 f4 01 00 ff ff 01" + " 00" * 9),
    ([(1, 2)] * 6, "07 12" + " 01 00 02" * 6),
])
def test_vibrate2_bytes(steps: list[tuple[int, int]], expected: str) -> None:
    command = vibrate2_command(steps)
    assert len(command) == 20                     # MYOHW_STATIC_ASSERT_SIZED(..., 20)
    assert command.hex(" ") == expected


@pytest.mark.parametrize("build, message", [
    (lambda: set_mode_command(emg="raw"),
     r"Invalid value for the 'emg' parameter\. Allowed values are 'none' \(0\), 'send_emg' "
     r"\(2\), 'send_emg_raw' \(3\), but got 'raw' instead\.$"),
    (lambda: set_mode_command(imu=7),
     r"Invalid value for the 'imu' parameter\. Allowed values are 'none' \(0\), 'send_data' "
     r"\(1\), 'send_events' \(2\), 'send_all' \(3\), 'send_raw' \(4\), but got 7 instead\."),
    (lambda: set_mode_command(classifier="enable"),
     r"'classifier' parameter\. .* but got 'enable' instead\. Did you mean 'enabled'\?"),
    (lambda: set_mode_command(emg=True), r"'emg' parameter\. .* but got True instead"),
    (lambda: set_mode_command(emg=1), r"'emg' parameter\. .* but got 1 instead"),
    (lambda: vibrate_command("shrt"),
     r"'kind' parameter\. Allowed values are 'none' \(0\), 'short' \(1\), 'medium' \(2\), "
     r"'long' \(3\), but got 'shrt' instead\. Did you mean 'short'\?"),
    (lambda: vibrate2_command([]), r"'steps' parameter: expected 1 to 6 \(duration_ms, "
                                   r"strength\) steps, but got 0\."),
    (lambda: vibrate2_command([(1, 1)] * 7), r"expected 1 to 6 .* but got 7\."),
    (lambda: vibrate2_command([(10, 10), (70000, 10)]),
     r"'steps\[1\]\.duration_ms' parameter: expected an integer from 0 to 65535, but got "
     r"70000 instead\."),
    (lambda: vibrate2_command([(10, 256)]),
     r"'steps\[0\]\.strength' parameter: expected an integer from 0 to 255, but got 256"),
    (lambda: vibrate2_command([(10.5, 100)]), r"'steps\[0\]\.duration_ms' .* got 10\.5"),
    (lambda: vibrate2_command([(10,)]), r"'steps\[0\]' parameter: expected a \(duration_ms, "
                                        r"strength\) pair, but got \(10,\)\."),
    (lambda: SampleClock(0.0, 2), r"'rate_hz' parameter: expected a positive number, but got "
                                  r"0\.0 instead"),
    (lambda: SampleClock(200.0, 0), r"'samples_per_packet' parameter: expected an integer "
                                    r"from 1 to 1024, but got 0"),
    (lambda: SampleClock(200.0, 2, window_s=-1), r"'window_s' parameter: .* got -1"),
])
def test_bad_arguments_name_parameter_value_and_allowed(build: Callable[[], object],
                                                        message: str) -> None:
    with pytest.raises(MyoProtocolError, match=message) as err:
        build()
    assert isinstance(err.value, ValueError) and isinstance(err.value, DeviceError)


# -- sample timing ------------------------------------------------------------------------------

def _arrivals(rng: np.random.Generator, rate_hz: float, spp: int, duration_s: float,
              drops: list[tuple[int, int]], *, latency_s: float = 0.012, jitter_s: float,
              interval_s: float, drift_ppm: float = 0.0,
              stalls: tuple[tuple[float, float], ...] = ()) -> tuple[np.ndarray, np.ndarray,
                                                                      np.ndarray]:
    """BLE-like arrivals: exponential jitter, delivery only at connection events (every
    ``interval_s``, so packets bunch), stalls (nothing delivered, then a burst), in order.

    Returns arrival of each kept packet, true time of each kept sample, and the drop mask."""
    period = (1 + drift_ppm * 1e-6) / rate_hz
    n = int(duration_s * rate_hz / spp)
    last = (np.arange(n) * spp + spp - 1) * period
    arrival = np.ceil((last + latency_s + rng.exponential(jitter_s, n)) / interval_s) * interval_s
    for start, length in stalls:
        held = (arrival >= start) & (arrival < start + length)
        arrival[held] = start + length
    arrival = np.maximum.accumulate(arrival)
    keep = np.ones(n, bool)
    for first, count in drops:
        keep[first:first + count] = False
    samples = (np.arange(n)[:, None] * spp + np.arange(spp)) * period
    return arrival[keep], samples[keep].ravel(), keep


def _run_clock(clock: SampleClock, arrivals: np.ndarray) -> np.ndarray:
    return np.concatenate([clock.push(a) for a in arrivals])


def test_sample_clock_on_regular_arrivals_is_the_nominal_grid() -> None:
    clock = SampleClock(200.0, 2)
    arrivals = 0.012 + 0.005 + np.arange(200) * 0.010       # 12 ms after each second sample
    ts = _run_clock(clock, arrivals)
    np.testing.assert_allclose(np.diff(ts), 0.005, atol=1e-12)
    np.testing.assert_allclose(ts, 0.012 + np.arange(400) * 0.005, atol=1e-12)
    assert clock.stats() == {"packets": 200, "gaps": 0, "missing_samples": 0, "reanchors": 0}


@pytest.mark.parametrize("interval_s", [0.0075, 0.015, 0.030])
@pytest.mark.parametrize("jitter_s, drift_ppm, seed", [(0.002, -100.0, 1), (0.005, 100.0, 2)])
@pytest.mark.parametrize("rate_hz, spp, drops", [
    (200.0, 2, [(300, 1), (900, 3), (1700, 10)]),      # EMG: 1, 3 and 10 packets lost
    (50.0, 1, [(100, 1), (300, 2), (600, 5)]),         # IMU
])
def test_sample_clock_counts_known_drops_under_jitter_and_batching(
        interval_s: float, jitter_s: float, drift_ppm: float, seed: int, rate_hz: float,
        spp: int, drops: list[tuple[int, int]]) -> None:
    rng = np.random.default_rng(seed)
    arrivals, truth, _ = _arrivals(rng, rate_hz, spp, 20.0, drops, jitter_s=jitter_s,
                                   interval_s=interval_s, drift_ppm=drift_ppm,
                                   stalls=((7.3, 0.2),))
    clock = SampleClock(rate_hz, spp)
    ts = _run_clock(clock, arrivals)
    assert clock.gaps == len(drops)
    assert clock.missing_samples == spp * sum(count for _, count in drops)
    assert np.all(np.diff(ts) >= 0.5 / rate_hz - 1e-9)       # strictly increasing
    # Away from the start and from the (at most 3 windows long) detection of each loss, every
    # timestamp is the true sampling time plus one constant latency, within 3 ms.
    settled = truth > 1.0
    for first, _ in drops:
        onset = first * spp / rate_hz
        settled &= ~((truth >= onset) & (truth < onset + 3 * clock.window_s + 0.1))
    error = (ts - truth)[settled]
    assert np.ptp(error) < 0.003
    assert np.median(np.diff(ts)) == pytest.approx(1 / rate_hz, abs=1e-9)


def test_a_stall_followed_by_a_burst_is_not_a_gap() -> None:
    rng = np.random.default_rng(3)
    arrivals, truth, _ = _arrivals(rng, 200.0, 2, 6.0, [], jitter_s=0.003, interval_s=0.0075,
                                   stalls=((2.0, 0.35), (4.0, 0.15)))
    clock = SampleClock(200.0, 2)
    ts = _run_clock(clock, arrivals)
    assert (clock.gaps, clock.missing_samples) == (0, 0)
    error = ts - truth
    assert np.ptp(error[truth > 0.5]) < 0.0025


def test_resync_counts_the_outage_of_a_lost_link() -> None:
    clock = SampleClock(200.0, 2)
    before = _run_clock(clock, 0.017 + np.arange(100) * 0.010)   # 1 s, 200 samples
    clock.resync()
    # 0.4 s (40 packets) later the stream resumes, 3 ms more delayed than before
    after = _run_clock(clock, 0.017 + 0.003 + (140 + np.arange(10)) * 0.010)
    assert (clock.gaps, clock.missing_samples, clock.reanchors) == (1, 80, 1)
    assert after[0] - before[-1] == pytest.approx(81 * 0.005 + 0.003, abs=1e-9)
    np.testing.assert_allclose(np.diff(after), 0.005, atol=1e-12)


def test_resync_without_a_real_gap_changes_nothing() -> None:
    clock = SampleClock(50.0, 1)
    _run_clock(clock, np.arange(10) * 0.02)
    clock.resync()
    ts = clock.push(10 * 0.02 + 0.004)
    assert ts[0] == pytest.approx(0.2) and clock.gaps == 0


@settings(max_examples=150, deadline=None)
@given(st.lists(st.tuples(st.floats(-5.0, 5.0), st.booleans()), min_size=1, max_size=120),
       st.sampled_from([(200.0, 2), (50.0, 1)]))
def test_timestamps_always_increase_by_at_least_half_a_period(
        steps: list[tuple[float, bool]], stream: tuple[float, int]) -> None:
    rate_hz, spp = stream
    clock = SampleClock(rate_hz, spp, window_s=0.05)
    t, stamps = 0.0, []
    for dt, link_lost in steps:        # any arrival sequence, even one that goes backwards
        t += dt
        if link_lost:
            clock.resync()
        stamps.append(clock.push(t))
    assert np.all(np.diff(np.concatenate(stamps)) >= 0.5 / rate_hz - 1e-9)


# -- the driver, through bleak with a simulated armband ------------------------------------------

def wait_until(condition: Callable[[], bool], timeout_s: float = 5.0) -> None:
    deadline = time.perf_counter() + timeout_s
    while not condition():
        if time.perf_counter() > deadline:
            raise AssertionError(f"condition not met within {timeout_s} s")
        time.sleep(0.002)


def make_armband(air: FakeAir, myo: FakeMyo, **kwargs: object) -> MyoArmband:
    options: dict[str, object] = dict(address=myo.address, scan_timeout_s=0.5,
                                      connect_timeout_s=2.0, reconnect_delay_s=0.02,
                                      reconnect_max_delay_s=0.2,
                                      client_backend=air.client_backend,
                                      scanner_backend=air.scanner_backend)
    options.update(kwargs)
    return MyoArmband(myo.now, **options)   # type: ignore[arg-type]


@pytest.fixture
def myo() -> FakeMyo:
    return FakeMyo(ADDRESS, seed=7)


@pytest.fixture
def air(myo: FakeMyo) -> FakeAir:
    return FakeAir(myo)


@pytest.fixture
def armband(air: FakeAir, myo: FakeMyo) -> Iterator[MyoArmband]:
    arm = make_armband(air, myo)
    yield arm
    arm.close()


def _ble_threads() -> list[threading.Thread]:
    return [t for t in threading.enumerate() if t.name.startswith("myo-ble")]


def test_connect_keeps_awake_subscribes_then_sets_modes(armband: MyoArmband,
                                                        myo: FakeMyo) -> None:
    armband.open()
    assert armband.is_connected and myo.connections == 1
    kinds = [(k, d) for k, d, _ in myo.events]
    never_sleep = kinds.index(("write", bytes.fromhex("090101")))
    set_mode = kinds.index(("write", bytes.fromhex("0103030100")))
    subscribed = [i for i, (k, _) in enumerate(kinds) if k == "subscribe"]
    assert {kinds[i][1] for i in subscribed} == set(EMG_DATA_CHARS) | {IMU_DATA_CHAR}
    assert never_sleep < min(subscribed) and max(subscribed) < set_mode
    assert myo.sleep_mode == 1 and (myo.emg_mode, myo.imu_mode, myo.classifier_mode) == (3, 1, 0)
    info = armband.info()
    assert (info["address"], info["firmware"], info["hardware_rev"], info["battery_percent"],
            info["serial_number"]) == (ADDRESS, "1.5.1970", "REV-D", 87, "c0:ff:ee:12:34:56")


def test_samples_arrive_in_order_on_a_5_ms_grid(armband: MyoArmband, myo: FakeMyo) -> None:
    armband.open()
    wait_until(lambda: myo.sim_now > 1.0)
    emg, imu = armband.emg.read(), armband.imu.read()
    assert emg.data.shape[1] == 8 and imu.data.shape[1] == 10
    idx = emg_index(emg.data)
    np.testing.assert_array_equal(idx, np.arange(len(idx)))           # nothing lost, in order
    assert len(idx) >= 190
    step = np.diff(emg.t_s)
    assert np.all(step > 0) and np.median(step) == pytest.approx(0.005, abs=1e-9)
    assert np.mean(np.isclose(step, 0.005, atol=1e-9)) > 0.9
    assert emg.t_s[0] == pytest.approx(0.0, abs=0.02)                  # session clock
    np.testing.assert_array_equal(imu_index(imu.data), np.arange(len(imu)))
    assert np.median(np.diff(imu.t_s)) == pytest.approx(0.020, abs=1e-9)
    np.testing.assert_allclose(np.linalg.norm(imu.data[:, :4], axis=1), 1.0, atol=1e-3)
    np.testing.assert_allclose(imu.data[:, 6], 1.0)                    # az = 1 g
    wait_until(lambda: myo.sim_now > 1.2)
    more = emg_index(armband.emg.read().data)                          # drained, not re-read
    assert len(more) > 0 and more[0] == idx[-1] + 1
    assert armband.emg.channels == [f"emg{i}" for i in range(8)] and armband.emg.units == "int8"
    assert armband.imu.channels == ["qw", "qx", "qy", "qz", "ax", "ay", "az", "gx", "gy", "gz"]


def test_link_drop_mid_stream_reconnects_resends_modes_and_counts_the_gap(
        armband: MyoArmband, myo: FakeMyo, air: FakeAir) -> None:
    myo.drop_link_at_s, myo.outage_s = 0.6, 0.4
    armband.open()
    blocks, imu_blocks, read_s = [], [], []
    while myo.sim_now < 0.5:          # read during the stream, then let it buffer
        t0 = time.perf_counter()
        blocks.append(armband.emg.read())
        read_s.append(time.perf_counter() - t0)
        imu_blocks.append(armband.imu.read())
        time.sleep(0.003)
    wait_until(lambda: myo.connections == 2 and myo.sim_now > 1.6)
    while myo.sim_now < 2.0:          # and read across the reconnection
        t0 = time.perf_counter()
        blocks.append(armband.emg.read())
        read_s.append(time.perf_counter() - t0)
        time.sleep(0.003)
    armband.close()
    blocks.append(armband.emg.read())
    imu_blocks.append(armband.imu.read())

    # reconnected to the device found before, without scanning; modes and never-sleep re-sent
    assert air.scans == 1
    second = myo.event_index("connect", 2)
    assert myo.writes(second)[:2] == [bytes.fromhex("090101"), bytes.fromhex("0103030100")]
    assert sum(1 for k, _, _ in myo.events[second:] if k == "subscribe") == 5
    # every delivered sample was read once, in order: nothing buffered was lost
    data = np.concatenate([b.data for b in blocks])
    t_s = np.concatenate([b.t_s for b in blocks])
    idx = emg_index(data)
    np.testing.assert_array_equal(idx, myo.emg_delivered)
    jumps = np.flatnonzero(np.diff(idx) != 1)
    assert len(jumps) == 1
    missing = int(idx[jumps[0] + 1] - idx[jumps[0]] - 1)
    assert missing >= 80                                    # the 0.4 s outage at least
    stats = armband.stats()
    assert (stats["disconnects"], stats["reconnects"], stats["emg_gaps"]) == (1, 1, 1)
    assert stats["emg_missing_samples"] == missing          # estimated from timing alone
    assert t_s[jumps[0] + 1] - t_s[jumps[0]] == pytest.approx((missing + 1) * 0.005, abs=0.005)
    assert np.all(np.diff(t_s) > 0)
    imu_idx = imu_index(np.concatenate([b.data for b in imu_blocks]))
    np.testing.assert_array_equal(imu_idx, myo.imu_delivered)
    imu_jump = np.diff(imu_idx)[np.diff(imu_idx) != 1]
    assert stats["imu_gaps"] == 1 and stats["imu_missing_samples"] == int(imu_jump[0]) - 1
    assert max(read_s) < 0.05                               # read() never waits for the radio


def test_read_and_vibrate_do_not_wait_for_a_stuck_radio(armband: MyoArmband,
                                                        myo: FakeMyo) -> None:
    armband.open()
    wait_until(lambda: myo.sim_now > 0.2)
    myo.write_block_s = 0.4                 # the BLE thread hangs inside the next write
    t0 = time.perf_counter()
    armband.vibration.vibrate(0.25)
    wait_until(lambda: len(myo.vibrations()) == 1)       # the BLE thread is now stuck
    worst = 0.0
    for _ in range(20):
        t1 = time.perf_counter()
        armband.emg.read()
        armband.vibration.vibrate(0.1)
        worst = max(worst, time.perf_counter() - t1)
        time.sleep(0.005)
    assert time.perf_counter() - t0 < 0.4 + 0.3
    assert worst < 0.05
    myo.write_block_s = 0.0
    wait_until(lambda: len(myo.vibrations()) >= 2)


@pytest.mark.parametrize("on_s, strength, expected", [
    (0.3, 255, "07 12 2c 01 ff" + " 00" * 15),          # 300 ms = 0x012c
    (5.0, 255, "07 12 e8 03 ff" + " 00" * 15),          # capped to max_on_s = 1 s
    (0.02, 100, "07 12 14 00 64" + " 00" * 15),
])
def test_vibrate_sends_vibrate2_capped_by_the_limits(air: FakeAir, myo: FakeMyo, on_s: float,
                                                     strength: int, expected: str) -> None:
    arm = make_armband(air, myo, vibration_limits=VibrationLimits(max_on_s=1.0),
                       vibration_strength=strength)
    with arm:
        sent = arm.vibration.vibrate(on_s)
        assert sent == min(on_s, 1.0)
        wait_until(lambda: len(myo.vibrations()) == 1)
        assert myo.vibrations()[0].hex(" ") == expected
        arm.vibration.safe_state()
        wait_until(lambda: len(myo.vibrations()) == 2)
        assert myo.vibrations()[1] == bytes.fromhex("030100")   # myohw_vibration_none
        arm.safe_state()                                          # the armband as a whole
        wait_until(lambda: len(myo.vibrations()) == 3)
        assert myo.vibrations()[2] == bytes.fromhex("030100")


def test_battery_is_read_at_connect_and_on_demand(armband: MyoArmband, myo: FakeMyo) -> None:
    armband.open()
    assert armband.info()["battery_percent"] == 87
    myo.battery_percent = 42
    assert armband.read_battery() == 42
    assert armband.info()["battery_percent"] == 42


def test_close_stops_streaming_lets_it_sleep_and_disconnects(armband: MyoArmband,
                                                             myo: FakeMyo) -> None:
    armband.open()
    wait_until(lambda: myo.sim_now > 0.1)
    armband.close()
    assert myo.writes()[-3:] == [bytes.fromhex("030100"), bytes.fromhex("0103000000"),
                                 bytes.fromhex("090100")]
    assert myo.events[-1][0] == "disconnect" and not myo.is_connected
    assert not armband.is_connected and not armband.is_open
    assert _ble_threads() == []
    with pytest.raises(DeviceError, match=r"myo: cannot read the battery: the Myo is not "
                                          r"connected"):
        armband.read_battery()


def test_the_three_roles_share_one_link(armband: MyoArmband, myo: FakeMyo) -> None:
    emg, imu, vibration = armband.emg, armband.imu, armband.vibration
    for role in (emg, imu, vibration):
        role.open()
    assert myo.connections == 1 and all(r.is_open for r in (emg, imu, vibration))
    emg.close()
    imu.close()
    assert myo.is_connected                       # the vibration motor still needs it
    vibration.close()
    assert not myo.is_connected and not armband.is_connected
    assert myo.writes()[-4] == bytes.fromhex("030100")        # vibration.safe_state()
    assert myo.writes()[-3:] == [bytes.fromhex("030100"), bytes.fromhex("0103000000"),
                                 bytes.fromhex("090100")]
    assert vibration.info()["role"] == "vibration" and vibration.info()["driver"] == "myo-ble"


def test_reconnect_backs_off_after_refused_attempts(armband: MyoArmband, myo: FakeMyo,
                                                    air: FakeAir) -> None:
    armband.open()
    myo.refuse_connections = 3
    myo.drop_link_at_s = myo.sim_now + 0.05
    wait_until(lambda: myo.connections == 2)
    refused = [t for k, _, t in myo.events if k == "refused"]
    assert len(refused) == 3
    waits = np.diff(refused)
    assert waits[0] >= 0.04 * 0.9 and waits[1] >= 0.08 * 0.9     # 0.02 s doubling
    wait_until(lambda: armband.is_connected)
    stats = armband.stats()
    assert (stats["disconnects"], stats["failed_reconnects"], stats["reconnects"]) == (1, 3, 1)
    assert myo.writes()[-1] == bytes.fromhex("0103030100")
    assert air.scans == 1 + 3       # the first retry reuses the device; after a failure, rescan


def test_vibrate_while_disconnected_is_dropped_not_raised(armband: MyoArmband,
                                                          myo: FakeMyo) -> None:
    armband.open()
    myo.refuse_connections = 1000
    myo.drop_link_at_s = myo.sim_now + 0.05
    wait_until(lambda: not armband.is_connected)
    assert armband.vibration.vibrate(0.5) == 0.5
    armband.vibration.safe_state()
    assert armband.stats()["dropped_commands"] == 2
    myo.refuse_connections = 0


def test_undecodable_notifications_are_counted_and_skipped(armband: MyoArmband,
                                                           myo: FakeMyo) -> None:
    myo.corrupt_emg = 2
    armband.open()
    wait_until(lambda: myo.sim_now > 0.3)
    assert armband.stats()["bad_packets"] == 2
    np.testing.assert_array_equal(emg_index(armband.emg.read().data), myo.emg_delivered)


# -- error paths ----------------------------------------------------------------------------------

def _no_adapter() -> BaseException:
    from bleak.exc import BleakBluetoothNotAvailableError, BleakBluetoothNotAvailableReason
    return BleakBluetoothNotAvailableError("No Bluetooth adapters found.",
                                           BleakBluetoothNotAvailableReason.NO_BLUETOOTH)


def _powered_off() -> BaseException:
    from bleak.exc import BleakBluetoothNotAvailableError, BleakBluetoothNotAvailableReason
    return BleakBluetoothNotAvailableError("No powered Bluetooth adapters found.",
                                           BleakBluetoothNotAvailableReason.POWERED_OFF)


@pytest.mark.parametrize("error, message", [
    (_no_adapter, r"^no Bluetooth adapter found while scanning for Myo armbands: No Bluetooth "
                  r"adapters found\. A Bluetooth 4\.0\+ adapter .* the BLED112 USB dongle"),
    (_powered_off, r"^the Bluetooth adapter is powered off \(scanning for Myo armbands\): .* "
                   r"Turn Bluetooth on"),
    pytest.param(lambda: FileNotFoundError(2, "No such file or directory"),
                 r"^no Bluetooth adapter found while scanning for Myo armbands: the BlueZ "
                 r"Bluetooth service cannot be reached on the D-Bus system bus "
                 r"\(FileNotFoundError: \[Errno 2\] No such file or directory\)",
                 marks=pytest.mark.skipif(not sys.platform.startswith("linux"),
                                          reason="BlueZ/D-Bus is the Linux stack"),
                 id="no-dbus"),
])
def test_no_adapter_is_a_device_error(myo: FakeMyo, error: Callable[[], BaseException],
                                      message: str) -> None:
    air = FakeAir(myo, adapter_error=error())
    with pytest.raises(DeviceError, match=message):
        asyncio.run(scan(0.2, backend=air.scanner_backend))
    arm = make_armband(air, myo)
    with pytest.raises(DeviceError, match=message):
        arm.open()
    assert not arm.is_open and _ble_threads() == []


@pytest.mark.skipif(not sys.platform.startswith("linux")
                    or Path("/run/dbus/system_bus_socket").exists()
                    or "DBUS_SYSTEM_BUS_ADDRESS" in os.environ,
                    reason="only meaningful on a Linux machine without a D-Bus system bus")
def test_real_bleak_without_bluetooth_stack_gives_a_device_error() -> None:
    with pytest.raises(DeviceError, match=r"^no Bluetooth adapter found while scanning"):
        asyncio.run(scan(0.5))


def test_no_myo_in_range(myo: FakeMyo) -> None:
    myo.advertising = False
    arm = make_armband(FakeAir(myo), myo, scan_timeout_s=0.1)
    with pytest.raises(DeviceError, match=r"^myo: no Myo armband with address "
                                          r"D4:0A:1E:00:00:01 found within 0\.1 s of scanning; "
                                          r"is it charged, awake"):
        arm.open()
    assert _ble_threads() == []


def test_two_myos_in_range_need_an_address() -> None:
    first, second = FakeMyo("D4:0A:1E:00:00:01", rssi=-70), FakeMyo("D4:0A:1E:00:00:02")
    air = FakeAir(first, second)
    found = asyncio.run(scan(0.1, backend=air.scanner_backend))
    assert [f.address for f in found] == ["D4:0A:1E:00:00:02", "D4:0A:1E:00:00:01"]  # by RSSI
    arm = make_armband(air, first, address=None, scan_timeout_s=0.1)
    with pytest.raises(DeviceError, match=r"^myo: found 2 Myo armbands: D4:0A:1E:00:00:02 "
                                          r"\(Myo, -55 dBm\), D4:0A:1E:00:00:01 \(Myo, -70 dBm\); "
                                          r"pass address= to choose one"):
        arm.open()
    with make_armband(air, second, address="d4:0a:1e:00:00:02"):
        assert second.connections == 1 and first.connections == 0


def test_scan_by_name_returns_at_first_match(myo: FakeMyo) -> None:
    air = FakeAir(myo, FakeMyo("D4:0A:1E:00:00:09", name="Lab Myo 2"))
    t0 = time.perf_counter()
    found = asyncio.run(scan(5.0, name="Lab Myo 2", backend=air.scanner_backend))
    assert time.perf_counter() - t0 < 1.0
    assert [(f.address, f.name) for f in found] == [("D4:0A:1E:00:00:09", "Lab Myo 2")]


def test_refused_first_connection_is_a_device_error(air: FakeAir, myo: FakeMyo) -> None:
    myo.refuse_connections = 1
    arm = make_armband(air, myo)
    with pytest.raises(DeviceError, match=r"^Bluetooth error while connecting to the Myo "
                                          r"D4:0A:1E:00:00:01: BleakError: simulated: "
                                          r"le-connection-abort-by-local"):
        arm.open()
    assert _ble_threads() == []


@pytest.mark.parametrize("kwargs, message", [
    ({"clock": 5}, r"myo: clock must be a callable returning session seconds; got 5"),
    ({"emg_mode": "send_emgraw"}, r"'emg_mode' parameter\. .* but got 'send_emgraw' instead\. "
                                  r"Did you mean 'send_emg_raw'\?"),
    ({"vibration_strength": 0}, r"'vibration_strength' parameter: expected an integer from 1 "
                                r"to 255, but got 0"),
    ({"reconnect_delay_s": float("nan")}, r"'reconnect_delay_s' parameter: expected a positive "
                                          r"number of seconds, but got nan"),
])
def test_bad_driver_parameters(kwargs: dict[str, object], message: str) -> None:
    options: dict[str, object] = {"clock": time.perf_counter, **kwargs}
    with pytest.raises(DeviceError, match=message):
        MyoArmband(**options)   # type: ignore[arg-type]


def test_without_bleak_the_driver_says_what_to_install(monkeypatch: pytest.MonkeyPatch) -> None:
    arm = MyoArmband(time.perf_counter)
    monkeypatch.setitem(sys.modules, "bleak", None)
    with pytest.raises(DeviceError, match=r"the Myo driver needs the 'bleak' package, which is "
                                          r"not installed \(pip install bleak\)"):
        arm.open()
    with pytest.raises(DeviceError, match=r"needs the 'bleak' package"):
        asyncio.run(scan(0.1))


def test_devices_import_without_bleak(repo_root: Path) -> None:
    code = ("import sys; sys.modules['bleak'] = None\n"
            "import handlab.devices, handlab.devices.myo, handlab.devices.myo_ble\n"
            "print(handlab.devices.myo.set_mode_command().hex())")
    out = subprocess.run([sys.executable, "-c", code], cwd=repo_root, capture_output=True,
                         text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "0103030100"


# -- real hardware ----------------------------------------------------------------------------------

@pytest.mark.hardware
def test_real_myo_streams_and_vibrates() -> None:
    """Needs a Myo in range (set MYO_ADDRESS to pick one); run with --run-hardware."""
    from handlab.devices.clock import WallClock
    clock = WallClock(record=False)
    address = os.environ.get("MYO_ADDRESS")
    found = asyncio.run(scan(10.0, address=address))
    assert found, "no Myo armband is advertising; wake it up by moving it"
    with MyoArmband(clock.now, address=found[0].address) as arm:
        time.sleep(2.0)
        emg, imu = arm.emg.read(), arm.imu.read()
        assert 300 <= len(emg) <= 500 and 70 <= len(imu) <= 130
        assert np.median(np.diff(emg.t_s)) == pytest.approx(0.005, abs=1e-6)
        np.testing.assert_allclose(np.linalg.norm(imu.data[:, :4], axis=1), 1.0, atol=0.01)
        assert 0 <= arm.read_battery() <= 100
        assert arm.vibration.vibrate(0.2) == 0.2
        time.sleep(0.3)
        assert arm.stats()["write_errors"] == 0
