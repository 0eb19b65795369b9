"""``handlab devices scan``: Myo armbands in Bluetooth range and the serial ports present.

Both halves report plainly when there is nothing to find: no Bluetooth adapter, or no serial
port, is a line of the report, not an error.
"""

from __future__ import annotations

import asyncio
from typing import Any

__all__ = ["scan_devices"]


def _serial_ports() -> list[dict[str, Any]]:
    from serial.tools import list_ports

    return [{"port": p.device, "description": p.description, "hwid": p.hwid}
            for p in sorted(list_ports.comports(), key=lambda p: p.device)]


def scan_devices(timeout_s: float = 5.0, *, ble_backend: type | None = None) -> dict[str, Any]:
    """Scan for armbands and list serial ports.

    Returns
    -------
    dict
        ``armbands``: list of ``{address, name, rssi}``; ``bluetooth``: ``"ok"`` or the reason
        there was no scan; ``serial_ports``: list of ``{port, description, hwid}``.
    """
    from handlab.devices.errors import DeviceError
    from handlab.devices.myo_ble import scan

    out: dict[str, Any] = {"armbands": [], "bluetooth": "ok", "serial_ports": []}
    try:
        found = asyncio.run(scan(timeout_s, backend=ble_backend))
        out["armbands"] = [{"address": f.address, "name": f.name, "rssi": f.rssi} for f in found]
    except DeviceError as exc:
        out["bluetooth"] = str(exc)
    out["serial_ports"] = _serial_ports()
    return out
