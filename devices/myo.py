"""The Myo armband's Bluetooth protocol: UUIDs, payload decoders, command builders, sample timing.

Pure Python and numpy: nothing here talks to Bluetooth, so it imports (and is tested) on a
machine without a Bluetooth stack. The BLE driver is :mod:`handlab.devices.myo_ble`.

Every layout follows Thalmic Labs' ``myohw.h`` (github.com/thalmiclabs/myo-bluetooth); the
struct each function reads or writes is named in its docstring. The header says "all values
are big-endian", but the armband's firmware sends and expects **little-endian** integers (the
packed structs of a little-endian ARM core): IMU data only decode to a unit quaternion read as
little-endian, and working open-source drivers pack ``vibrate2`` durations low byte first.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from handlab.models.checks import INVALID_VALUE, check_int, check_option, check_positive

from .errors import DeviceValueError
from .stream_facts import MYO_EMG_RATE_HZ, MYO_IMU_RATE_HZ, MYO_N_EMG_CHANNELS

__all__ = [
    "MyoProtocolError",
    "myo_uuid",
    "CONTROL_SERVICE", "MYO_INFO_CHAR", "FIRMWARE_VERSION_CHAR", "COMMAND_CHAR",
    "IMU_SERVICE", "IMU_DATA_CHAR", "MOTION_EVENT_CHAR",
    "CLASSIFIER_SERVICE", "CLASSIFIER_EVENT_CHAR",
    "EMG_SERVICE", "EMG_DATA_CHARS",
    "BATTERY_SERVICE", "BATTERY_LEVEL_CHAR", "DEVICE_NAME_CHAR",
    "EMG_RATE_HZ", "EMG_SAMPLES_PER_PACKET", "N_EMG_CHANNELS", "IMU_RATE_HZ",
    "EMG_MODES", "IMU_MODES", "CLASSIFIER_MODES", "VIBRATION_TYPES", "SLEEP_MODES",
    "ImuSample", "FirmwareVersion", "MyoInfo",
    "decode_emg", "decode_imu", "decode_firmware_version", "decode_myo_info", "decode_battery",
    "set_mode_command", "vibrate_command", "vibrate2_command", "vibration_command",
    "MAX_VIBRATION_MS", "sleep_mode_command", "user_action_command", "deep_sleep_command",
    "SampleClock",
]


class MyoProtocolError(DeviceValueError):
    """A Myo payload or command argument does not fit the ``myohw.h`` layout.

    Raised by the payload decoders for a notification of the wrong length, and by the command
    builders, :class:`SampleClock` and the BLE driver for an argument out of range or not
    among the allowed values. A :class:`~handlab.devices.errors.DeviceValueError`, hence a
    :class:`ValueError` (and not an :class:`OSError`: a link fault of the armband is a
    :class:`~handlab.devices.errors.DeviceIOError`).
    """


# -- UUIDs (myohw_services, myohw_standard_services) ---------------------------------------------

def myo_uuid(short: int) -> str:
    """Full 128-bit UUID of a Myo service or characteristic from its 16-bit short id.

    ``myo_uuid(0x0001) == "d5060001-a904-deb9-4748-2c7f4a124842"`` (``MYO_SERVICE_BASE_UUID``).
    """
    return f"d506{short:04x}-a904-deb9-4748-2c7f4a124842"


def _sig_uuid(short: int) -> str:
    return f"0000{short:04x}-0000-1000-8000-00805f9b34fb"


CONTROL_SERVICE = myo_uuid(0x0001)
MYO_INFO_CHAR = myo_uuid(0x0101)           #: read, myohw_fw_info_t
FIRMWARE_VERSION_CHAR = myo_uuid(0x0201)   #: read, myohw_fw_version_t
COMMAND_CHAR = myo_uuid(0x0401)            #: write, myohw_command_*_t
IMU_SERVICE = myo_uuid(0x0002)
IMU_DATA_CHAR = myo_uuid(0x0402)           #: notify, myohw_imu_data_t
MOTION_EVENT_CHAR = myo_uuid(0x0502)       #: indicate, myohw_motion_event_t
CLASSIFIER_SERVICE = myo_uuid(0x0003)
CLASSIFIER_EVENT_CHAR = myo_uuid(0x0103)   #: indicate, myohw_classifier_event_t
EMG_SERVICE = myo_uuid(0x0005)
#: notify, myohw_emg_data_t; the armband spreads successive packets over these four
EMG_DATA_CHARS = tuple(myo_uuid(s) for s in (0x0105, 0x0205, 0x0305, 0x0405))
BATTERY_SERVICE = _sig_uuid(0x180F)
BATTERY_LEVEL_CHAR = _sig_uuid(0x2A19)     #: read/notify, one byte, percent
DEVICE_NAME_CHAR = _sig_uuid(0x2A00)

EMG_RATE_HZ = MYO_EMG_RATE_HZ          # MYOHW_EMG_DEFAULT_STREAMING_RATE
EMG_SAMPLES_PER_PACKET = 2             # myohw_emg_data_t: sample1, sample2
N_EMG_CHANNELS = MYO_N_EMG_CHANNELS    # myohw_num_emg_sensors
IMU_RATE_HZ = MYO_IMU_RATE_HZ          # MYOHW_DEFAULT_IMU_SAMPLE_RATE

_ORIENTATION_SCALE = 16384.0   # MYOHW_ORIENTATION_SCALE
_ACCELEROMETER_SCALE = 2048.0  # MYOHW_ACCELEROMETER_SCALE
_GYROSCOPE_SCALE = 16.0        # MYOHW_GYROSCOPE_SCALE

# myohw_command_t
_CMD_SET_MODE, _CMD_VIBRATE, _CMD_DEEP_SLEEP = 0x01, 0x03, 0x04
_CMD_VIBRATE2, _CMD_SET_SLEEP_MODE, _CMD_USER_ACTION = 0x07, 0x09, 0x0B
_VIBRATE2_STEPS = 6  # MYOHW_COMMAND_VIBRATE2_STEPS

EMG_MODES = {"none": 0x00, "send_emg": 0x02, "send_emg_raw": 0x03}            # myohw_emg_mode_t
IMU_MODES = {"none": 0, "send_data": 1, "send_events": 2, "send_all": 3,       # myohw_imu_mode_t
             "send_raw": 4}
CLASSIFIER_MODES = {"disabled": 0, "enabled": 1}                # myohw_classifier_mode_t
VIBRATION_TYPES = {"none": 0, "short": 1, "medium": 2, "long": 3}  # myohw_vibration_type_t
SLEEP_MODES = {"normal": 0, "never_sleep": 1}                    # myohw_sleep_mode_t
_USER_ACTIONS = {"single": 0}                                    # myohw_user_action_type_t
_HARDWARE_REVS = {0: "unknown", 1: "REV-C", 2: "REV-D"}          # myohw_hardware_rev_t


# -- validation helpers ---------------------------------------------------------------------------

def _check_option(param: str, value: object, allowed: Mapping[str, int]) -> int:
    """Return the protocol code of ``value``, given by name or by code."""
    if isinstance(value, (int, np.integer)) and not isinstance(value, bool) \
            and value in allowed.values():
        return int(value)
    return check_option(param, value, allowed, error=MyoProtocolError)


def _check_length(what: str, payload: bytes, expected: int) -> bytes:
    data = bytes(payload)
    if len(data) != expected:
        raise MyoProtocolError(f"{what} must be {expected} bytes long, but the payload is "
                               f"{len(data)} bytes: {data.hex(' ') or '(empty)'}")
    return data


# -- decoders --------------------------------------------------------------------------------------

def decode_emg(payload: bytes) -> np.ndarray:
    """Decode one EMG notification (``myohw_emg_data_t``: ``int8 sample1[8], sample2[8]``).

    Returns
    -------
    ndarray of int8, shape (2, 8)
        Two successive samples of the 8 channels, older first, raw ADC counts.
    """
    data = _check_length("An EMG notification (myohw_emg_data_t)", payload, 16)
    return np.frombuffer(data, dtype=np.int8).reshape(EMG_SAMPLES_PER_PACKET, N_EMG_CHANNELS).copy()


@dataclass(frozen=True)
class ImuSample:
    """One IMU sample (``myohw_imu_data_t``), scaled to physical units.

    Attributes
    ----------
    quaternion : tuple of 4 float
        Orientation (w, x, y, z), unit quaternion.
    accel_g : tuple of 3 float
        Acceleration (g), range +-16 g.
    gyro_dps : tuple of 3 float
        Angular rate (deg/s), range +-2000 deg/s.
    """

    quaternion: tuple[float, float, float, float]
    accel_g: tuple[float, float, float]
    gyro_dps: tuple[float, float, float]

    def as_row(self) -> np.ndarray:
        """The sample as ``[qw, qx, qy, qz, ax, ay, az, gx, gy, gz]``, shape (10,)."""
        return np.array(self.quaternion + self.accel_g + self.gyro_dps, dtype=float)


def decode_imu(payload: bytes) -> ImuSample:
    """Decode one IMU notification (``myohw_imu_data_t``: 10 little-endian int16: orientation
    w, x, y, z, accelerometer[3], gyroscope[3]) and apply the ``MYOHW_*_SCALE`` factors."""
    w, x, y, z, ax, ay, az, gx, gy, gz = struct.unpack(
        "<10h", _check_length("An IMU notification (myohw_imu_data_t)", payload, 20))
    q, a, g = _ORIENTATION_SCALE, _ACCELEROMETER_SCALE, _GYROSCOPE_SCALE
    return ImuSample((w / q, x / q, y / q, z / q), (ax / a, ay / a, az / a),
                     (gx / g, gy / g, gz / g))


@dataclass(frozen=True)
class FirmwareVersion:
    """``myohw_fw_version_t``."""

    major: int
    minor: int
    patch: int
    hardware_rev: int

    @property
    def hardware(self) -> str:
        """``"REV-C"`` (Myo Alpha), ``"REV-D"`` (Myo) or ``"unknown"``."""
        return _HARDWARE_REVS.get(self.hardware_rev, f"unknown ({self.hardware_rev})")

    def __str__(self) -> str:
        return f"{self.major}.{self.minor}.{self.patch}"


def decode_firmware_version(payload: bytes) -> FirmwareVersion:
    """Decode the firmware version characteristic (``myohw_fw_version_t``: 4 x uint16)."""
    return FirmwareVersion(*struct.unpack(
        "<4H", _check_length("The firmware version (myohw_fw_version_t)", payload, 8)))


@dataclass(frozen=True)
class MyoInfo:
    """``myohw_fw_info_t``: the armband's serial number and classifier settings."""

    serial_number: str
    unlock_pose: int
    active_classifier_type: int
    active_classifier_index: int
    has_custom_classifier: bool
    stream_indicating: bool
    sku: int


def decode_myo_info(payload: bytes) -> MyoInfo:
    """Decode the Myo info characteristic (``myohw_fw_info_t``, 20 bytes)."""
    data = _check_length("The Myo info (myohw_fw_info_t)", payload, 20)
    serial, pose, ctype, cindex, custom, indicating, sku = struct.unpack("<6sHBBBBB7x", data)
    return MyoInfo(serial.hex(":"), pose, ctype, cindex, bool(custom), bool(indicating), sku)


def decode_battery(payload: bytes) -> int:
    """Decode the standard Battery Level characteristic (0x2A19): one byte, percent."""
    return _check_length("The battery level (0x2A19)", payload, 1)[0]


# -- commands (written to COMMAND_CHAR) ------------------------------------------------------------

def _command(command: int, payload: bytes = b"") -> bytes:
    return bytes((command, len(payload))) + payload   # myohw_command_header_t


def set_mode_command(emg: str | int = "send_emg_raw", imu: str | int = "send_data",
                     classifier: str | int = "disabled") -> bytes:
    """``myohw_command_set_mode_t``: choose what the armband streams.

    Modes may be given by name (``EMG_MODES``, ``IMU_MODES``, ``CLASSIFIER_MODES``) or code.
    Raw EMG with IMU data and the classifier off is ``01 03 03 01 00``.
    """
    return _command(_CMD_SET_MODE, bytes((_check_option("emg", emg, EMG_MODES),
                                          _check_option("imu", imu, IMU_MODES),
                                          _check_option("classifier", classifier,
                                                        CLASSIFIER_MODES))))


def vibrate_command(kind: str | int = "short") -> bytes:
    """``myohw_command_vibrate_t``: one of the armband's fixed vibrations (``"none"`` stops)."""
    return _command(_CMD_VIBRATE, bytes((_check_option("kind", kind, VIBRATION_TYPES),)))


def vibrate2_command(steps: Sequence[tuple[int, int]]) -> bytes:
    """``myohw_command_vibrate2_t``: up to 6 steps of (duration_ms, strength).

    Parameters
    ----------
    steps : sequence of (int, int)
        ``duration_ms`` 0-65535 (uint16), ``strength`` 0 (motor off) to 255 (full speed).
        Missing steps are sent as (0, 0).
    """
    steps = list(steps)
    if not 1 <= len(steps) <= _VIBRATE2_STEPS:
        raise MyoProtocolError(f"Invalid value for the 'steps' parameter: expected 1 to "
                               f"{_VIBRATE2_STEPS} (duration_ms, strength) steps, but got "
                               f"{len(steps)}.")
    body = b""
    for i, step in enumerate(steps):
        try:
            duration_ms, strength = step
        except (TypeError, ValueError):
            raise MyoProtocolError(f"Invalid value for the 'steps[{i}]' parameter: expected a "
                                   f"(duration_ms, strength) pair, but got {step!r}.") from None
        body += struct.pack(
            "<HB", check_int(f"steps[{i}].duration_ms", duration_ms, 0, 65535,
                             error=MyoProtocolError, message=INVALID_VALUE),
            check_int(f"steps[{i}].strength", strength, 0, 255, error=MyoProtocolError,
                      message=INVALID_VALUE))
    body += b"\x00" * 3 * (_VIBRATE2_STEPS - len(steps))
    return _command(_CMD_VIBRATE2, body)


#: The longest vibration one ``vibrate2`` command carries: six steps of 65535 ms.
MAX_VIBRATION_MS = _VIBRATE2_STEPS * 65535


def vibration_command(duration_ms: int, strength: int) -> bytes:
    """The command for one vibration of ``duration_ms`` whole milliseconds at ``strength``.

    0 ms is ``vibrate_command("none")`` (the motor stops); otherwise one ``vibrate2`` command
    whose steps (up to 65535 ms each, all at ``strength``) add up to exactly ``duration_ms``.
    The caller rounds an on-time in seconds to whole milliseconds toward zero
    (:meth:`handlab.devices.base.Device._wire_count`): a cap of 0.1 ms is 0 ms, never 1 ms.

    Raises
    ------
    MyoProtocolError
        ``duration_ms`` is not an integer from 0 to :data:`MAX_VIBRATION_MS`, or ``strength``
        not one from 1 to 255.

    Examples
    --------
    >>> vibration_command(300, 255).hex(" ")[:14]
    '07 12 2c 01 ff'
    >>> vibration_command(0, 255).hex(" ")
    '03 01 00'
    """
    ms = check_int("duration_ms", duration_ms, 0, MAX_VIBRATION_MS, error=MyoProtocolError,
                   message=INVALID_VALUE)
    strength = check_int("strength", strength, 1, 255, error=MyoProtocolError,
                         message=INVALID_VALUE)
    if ms == 0:
        return vibrate_command("none")
    steps = []
    while ms > 0:
        steps.append((min(ms, 65535), strength))
        ms -= steps[-1][0]
    return vibrate2_command(steps)


def sleep_mode_command(never_sleep: bool = True) -> bytes:
    """``myohw_command_set_sleep_mode_t``: ``never_sleep`` keeps the armband awake while it
    is still on the arm (it otherwise sleeps after a period without movement)."""
    return _command(_CMD_SET_SLEEP_MODE, bytes((SLEEP_MODES["never_sleep" if never_sleep
                                                            else "normal"],)))


def user_action_command(kind: str | int = "single") -> bytes:
    """``myohw_command_user_action_t``: the armband's short "action recognised" buzz."""
    return _command(_CMD_USER_ACTION, bytes((_check_option("kind", kind, _USER_ACTIONS),)))


def deep_sleep_command() -> bytes:
    """``myohw_command_deep_sleep_t``: power the armband off until it is plugged in to USB."""
    return _command(_CMD_DEEP_SLEEP)


# -- timing ----------------------------------------------------------------------------------------

#: fastest drift the anchor follows upwards (1000 ppm; crystals are within +-50 ppm), so that
#: the noise of a block's least delayed arrival does not push the schedule above the envelope
_MAX_DRIFT = 1e-3


class SampleClock:
    """Per-sample timestamps on the nominal rate, from packet arrival times.

    Myo packets carry neither timestamps nor sequence numbers. Samples are placed on the grid
    ``t0 + j / rate_hz``, where ``j`` counts samples *including those inferred lost*, and the
    anchor ``t0`` follows the lower envelope of the arrivals: a packet cannot arrive before its
    last sample was taken, so the least delayed arrivals carry the timing, while the BLE
    stack's jitter and batching (several notifications delivered in one connection event) only
    ever delay packets.

    For each packet, ``lateness = arrival - (t0 + (j_last_sample) / rate_hz)``:

    * **Early** (lateness < 0): the anchor is too late (it was set on a delayed packet, or the
      armband's crystal runs fast); ``t0`` moves earlier at once, by at most half a sample
      period per packet, so timestamps stay strictly increasing.
    * **Late**: arrivals are judged in blocks of ``window_s`` by their least delayed packet.
      If even that one was late by up to half a packet period, the armband's crystal runs slow
      and ``t0`` follows, at most 1000 ppm (so that block-to-block noise of the envelope does
      not push the schedule up). Late by more in two blocks in a row means packets were lost
      (the first such block may straddle the loss, or be a delay that the next block shows
      caught up): ``t0`` is re-anchored by ``k = round(lateness / packet_period)`` whole
      packets, the lateness of the second block, and a gap of ``k * samples_per_packet``
      samples is counted. A stall followed by a burst (packets delayed, not lost) is not a
      gap: the last packets of the burst are back on schedule.
    * :meth:`resync` (call it when the link was lost) makes the next packet re-anchor
      immediately and count the packets missing since the last one as one gap.

    Timestamps always increase, by at least half a sample period. Samples stamped between a
    loss and its detection (up to three windows) are early by the lost duration; a loss of
    less than half a packet period cannot be seen. On simulated BLE arrivals (connection
    intervals 7.5-30 ms, exponential jitter of 2-5 ms, +-100 ppm drift) every loss of 1 to 10
    packets is counted exactly and the timestamps elsewhere stay within 3 ms of the sampling
    instants plus a constant latency (``tests/test_myo.py``). With heavier jitter (a mean of
    10 ms at 200 Hz) noise starts to pass for single lost packets: widen ``window_s``. A lasting
    rise of the latency itself by more than half a packet period (a renegotiated connection
    interval) is counted as a gap.

    Parameters
    ----------
    rate_hz : float
        Nominal sample rate (200 for Myo EMG, 50 for its IMU).
    samples_per_packet : int
        Samples per notification (2 for EMG, 1 for IMU).
    window_s : float
        Length of the blocks in which lateness is judged (s).
    """

    def __init__(self, rate_hz: float, samples_per_packet: int, window_s: float = 0.5) -> None:
        self.rate_hz = check_positive("rate_hz", rate_hz, error=MyoProtocolError,
                                      message=INVALID_VALUE, expected="a positive number")
        self.samples_per_packet = check_int("samples_per_packet", samples_per_packet, 1, 1024,
                                            error=MyoProtocolError, message=INVALID_VALUE)
        self.window_s = check_positive("window_s", window_s, error=MyoProtocolError,
                                       message=INVALID_VALUE, expected="a positive number")
        self.reset()

    def reset(self) -> None:
        """Forget the anchor and the counters."""
        self._anchored = False
        self._t0 = 0.0
        self._n = 0
        self._block_start = 0.0
        self._block_min = math.inf
        self._suspect = False
        self._resync = False
        self.packets = 0
        self.gaps = 0
        self.missing_samples = 0
        self.reanchors = 0

    def resync(self) -> None:
        """The stream was interrupted (link lost): re-anchor on the next packet."""
        self._resync = True

    def push(self, arrival_s: float) -> np.ndarray:
        """Timestamps of the samples of a packet that arrived at ``arrival_s``.

        Returns
        -------
        ndarray, shape (samples_per_packet,)
            Same time base as ``arrival_s`` (s), oldest sample first.
        """
        a = float(arrival_s)
        period = 1.0 / self.rate_hz
        spp = self.samples_per_packet
        packet_s = spp * period
        self.packets += 1
        if not self._anchored:
            self._anchored = True
            self._t0 = a - (spp - 1) * period
            self._start_block(a, 0.0)
        else:
            if self._resync:
                self._resync = False
                k = round(self._lateness(a) / packet_s)
                if k >= 1:
                    self._count_gap(k * spp)
                    self._t0 = a - (self._n + spp - 1) * period
                    self.reanchors += 1
                    self._suspect = False
                    self._start_block(a, 0.0)
            if a - self._block_start >= self.window_s:
                self._judge_block(packet_s, a - self._block_start)
                self._start_block(a, math.inf)
            late = self._lateness(a)
            if late < 0:
                step = max(late, -0.5 * period)
                self._t0 += step
                late -= step
            self._block_min = min(self._block_min, late)
        ts = self._t0 + (self._n + np.arange(spp)) * period
        self._n += spp
        return ts

    # internals
    def _lateness(self, a: float) -> float:
        return a - (self._t0 + (self._n + self.samples_per_packet - 1) / self.rate_hz)

    def _start_block(self, a: float, first_min: float) -> None:
        self._block_start = a
        self._block_min = first_min

    def _judge_block(self, packet_s: float, elapsed_s: float) -> None:
        late = self._block_min
        suspect, self._suspect = self._suspect, False
        if not math.isfinite(late) or late <= 0:
            return
        if late <= 0.5 * packet_s:       # drift: the armband's crystal runs slow
            self._t0 += min(late, _MAX_DRIFT * elapsed_s)
        elif not suspect:                # may straddle the loss, or be a delay: look again
            self._suspect = True
        else:                            # a second late block, wholly after the loss
            k = round(late / packet_s)
            self._count_gap(k * self.samples_per_packet)
            self._t0 += late - k * packet_s
            self.reanchors += 1

    def _count_gap(self, n_samples: int) -> None:
        self._n += n_samples
        self.gaps += 1
        self.missing_samples += n_samples

    def stats(self) -> dict[str, int]:
        """``packets``, ``gaps``, ``missing_samples`` and ``reanchors`` so far."""
        return {"packets": self.packets, "gaps": self.gaps,
                "missing_samples": self.missing_samples, "reanchors": self.reanchors}
