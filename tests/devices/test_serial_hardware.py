"""Serial drivers against real devices flashed with the reference firmware (opt in).

Run on a rig with ``pytest --run-hardware tests/test_serial_hardware.py`` and, for each device
attached, its port in ``HANDLAB_HW_PORT_<DRIVER>`` (driver name upper-cased, ``-`` as ``_``),
e.g. ``HANDLAB_HW_PORT_SOFT_GLOVE=/dev/ttyACM0``. A device without a port is skipped with the
variable to set. The commands sent are harmless: zero force, stimulation off, a 0.2 s
vibration, a hold.
"""

from __future__ import annotations

import os
import time

import pytest

from handlab.devices.serial import DRIVERS


def _port(name: str) -> str:
    var = "HANDLAB_HW_PORT_" + name.upper().replace("-", "_")
    port = os.environ.get(var)
    if not port:
        pytest.skip(f"no {name} attached: set {var} to its serial port (e.g. /dev/ttyACM0)")
    return port


@pytest.mark.hardware
@pytest.mark.parametrize("name", sorted(DRIVERS))
def test_real_device_checks_out(name: str) -> None:
    """Open (the board resets), ping, a harmless command, 5 s of stream where there is one."""
    res = DRIVERS[name](_port(name)).check(duration_s=5.0)
    assert res["ok"], res["errors"]
    assert res["pings_answered"] == res["pings_sent"]


@pytest.mark.hardware
def test_real_vibration_motor_runs_briefly() -> None:
    with DRIVERS["vibro-motor"](_port("vibro-motor")) as vib:
        assert vib.vibrate(0.2) == 0.2
        time.sleep(0.4)
        st = vib.stats()
    assert st["error_replies"] == 0 and st["missed_replies"] == 0 and st["replies"] >= 1
