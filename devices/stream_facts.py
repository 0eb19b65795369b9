"""What the real input drivers stream, as plain constants (no numpy, no device library).

``handlab validate`` checks a session script's bindings against these before any device is
opened (:mod:`handlab.sessions.capabilities`), so they live here rather than in the driver
modules, which import numpy and their device libraries. The driver modules re-export the names
they own.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

__all__ = ["FROM_DEVICE", "MYO_EMG_RATE_HZ", "MYO_N_EMG_CHANNELS", "MYO_IMU_RATE_HZ",
           "MYO_IMU_CHANNELS", "MYO_IMU_CHANNEL_UNITS", "HAND_STATE_RATE_HZ",
           "PROSTHETIC_HAND_STATE_RATE_HZ", "SMART_GLOVE_RATE_HZ", "SOFT_GLOVE_FSR_RATE_HZ",
           "LSL_FLOAT_FORMATS", "LSL_INTEGER_FORMATS", "LSL_ROLE_FORMATS", "LSL_CAPABILITY",
           "BRAINFLOW_IMU_AXES", "BRAINFLOW_CAPABILITY"]

#: The value of a capability field the device itself reports (checked at open).
FROM_DEVICE = "from the device"

# -- Myo armband (myohw.h of the Myo Bluetooth protocol) ------------------------------------------
MYO_EMG_RATE_HZ = 200.0          # MYOHW_EMG_DEFAULT_STREAMING_RATE
MYO_N_EMG_CHANNELS = 8           # myohw_num_emg_sensors
MYO_IMU_RATE_HZ = 50.0           # MYOHW_DEFAULT_IMU_SAMPLE_RATE
MYO_IMU_CHANNELS = ["qw", "qx", "qy", "qz", "ax", "ay", "az", "gx", "gy", "gz"]
MYO_IMU_CHANNEL_UNITS = ["1"] * 4 + ["g"] * 3 + ["deg/s"] * 3

# -- serial devices (the reference firmware in handlab/devices/firmware) --------------------------
HAND_STATE_RATE_HZ = 50.0              # not stated in the papers
PROSTHETIC_HAND_STATE_RATE_HZ = 50.0   # not stated in the paper
SMART_GLOVE_RATE_HZ = 50.0             # not stated in the paper
SOFT_GLOVE_FSR_RATE_HZ = 2.0           # paper 000: "FSR data ... at the rate of 2 Hz"

# -- Lab Streaming Layer ---------------------------------------------------------------------------
LSL_FLOAT_FORMATS = ("float32", "double64")
LSL_INTEGER_FORMATS = ("int8", "int16", "int32", "int64")
#: per role kind: the channel formats a stream may have
LSL_ROLE_FORMATS: Mapping[str, tuple[str, ...]] = {
    "emg": LSL_FLOAT_FORMATS + LSL_INTEGER_FORMATS, "imu": LSL_FLOAT_FORMATS,
    "smart-glove": LSL_FLOAT_FORMATS + LSL_INTEGER_FORMATS}

#: What an LSL binding can serve: channels, rate and format come from the stream and are
#: checked when the device opens.
LSL_CAPABILITY: Mapping[str, Any] = {
    "kinds": ("emg", "imu", "smart-glove"),
    "channels": FROM_DEVICE,
    "rates_hz": FROM_DEVICE,
    "formats": dict(LSL_ROLE_FORMATS),
    "checked": "when the stream is resolved at open",
}

# -- BrainFlow boards -------------------------------------------------------------------------
#: IMU channel name -> (the board description's channel group, index in it)
BRAINFLOW_IMU_AXES: Mapping[str, tuple[str, int]] = {
    "ax": ("accel_channels", 0), "ay": ("accel_channels", 1), "az": ("accel_channels", 2),
    "gx": ("gyro_channels", 0), "gy": ("gyro_channels", 1), "gz": ("gyro_channels", 2)}

#: What a BrainFlow binding can serve: the board decides channels and rate (its description,
#: read without hardware, and at open); EMG in uV, scaled to V.
BRAINFLOW_CAPABILITY: Mapping[str, Any] = {
    "kinds": ("emg", "imu"),
    "channels": FROM_DEVICE,
    "rates_hz": FROM_DEVICE,
    "formats": {"emg": ("V",), "imu": ("mixed",)},
    "imu_channels": tuple(BRAINFLOW_IMU_AXES),
    "checked": "from the board's description (BoardShim.get_board_descr) and at open",
}
