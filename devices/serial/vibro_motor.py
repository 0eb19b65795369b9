"""A vibration motor on a serial port, commanded by on-duration (paper 002; ``PROTOCOLS.md``
section 4.4).

A :class:`~handlab.devices.base.VibrotactileActuator`: ``vibrate(on_s)`` (capped by
:class:`~handlab.devices.safety.VibrationLimits` in the base class) sends ``VIB ON_MS``; the firmware
switches the motor off by itself after ``ON_MS``. ``safe_state`` sends ``VIB 0`` first.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from ..base import VibrotactileActuator
from ..safety import VibrationLimits, WireStep
from .device import SerialDevice

__all__ = ["SerialVibrationMotor"]


class SerialVibrationMotor(SerialDevice, VibrotactileActuator):
    """One vibration motor at constant intensity.

    Parameters
    ----------
    port : str
        Serial port or pyserial URL.
    role : str
    limits : VibrationLimits or None
        Longest on-duration per command (default 1 s, one period of the duty-cycle law).
    clock : callable or None
        Not used for timing (the motor has no stream); accepted for a uniform signature.
    baudrate : int
    **link
        Options of :class:`~handlab.devices.serial.transport.LineTransport`.
    """

    driver = "vibro-motor"
    kind = "vibro-motor"
    #: ``VIB`` carries whole milliseconds (PROTOCOLS.md 4.4)
    wire_steps = {"max_on_s": WireStep("0.001", "s")}

    def __init__(self, port: str, *, role: str = "vibration",
                 limits: VibrationLimits | None = None,
                 clock: Callable[[], float] | None = None, baudrate: int = 115200,
                 **link: Any) -> None:
        VibrotactileActuator.__init__(self, role, limits or VibrationLimits())
        self._init_link(port, clock=clock, baudrate=baudrate, buffer_s=1.0, link=link)

    @property
    def firmware_max_on_s(self) -> float | None:
        """The firmware's own cap on one vibration (s), from its ``ID`` reply."""
        ident = self._link.identity
        return float(ident.extra[0]) / 1000 if ident is not None and ident.extra else None

    def _write_vibrate(self, on_s: float) -> None:
        self._send("VIB", self._wire_count("max_on_s", on_s))        # steps of 1 ms

    def safe_state(self) -> None:
        """Motor off now, before anything still queued."""
        self._send_safe("VIB", 0)

    def _caps(self) -> list[tuple[str, float, float | None]]:
        return [("max_on_s", self.limits.max_on_s, self.firmware_max_on_s)]

    def _harmless_command(self) -> tuple[str, tuple[Any, ...]]:
        return "VIB", (0,)
