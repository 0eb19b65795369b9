"""``handlab devices scan``: Myo armbands in Bluetooth range, the serial ports present and the
Lab Streaming Layer streams in reach.

Each part reports plainly when there is nothing to find: no Bluetooth adapter, no serial
port, or no liblsl, is a line of the report, not an error.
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
        there was no scan; ``serial_ports``: list of ``{port, description, hwid}``;
        ``lsl_streams``: list of ``{name, type, source_id, channels, rate_hz, format,
        hostname}`` (:func:`handlab.devices.lsl.list_streams`, listening for at most 1 s);
        ``lsl``: ``"ok"`` or why there was no LSL scan.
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
    out.update(lsl_streams=[], lsl="ok")
    try:
        from handlab.devices.lsl import list_streams

        out["lsl_streams"] = list_streams(min(timeout_s, 1.0))
    except DeviceError as exc:
        out["lsl"] = str(exc)
    return out
