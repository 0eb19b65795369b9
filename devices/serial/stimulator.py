"""The electrotactile stimulator on a serial port (paper 001; ``PROTOCOLS.md`` section 4.3).

An :class:`~handlab.devices.base.ElectrotactileStimulator`: ``stimulate(channel, grade)``,
``set_grades`` and ``request`` pass through :class:`~handlab.devices.safety.StimulationLimits` in the
base class, then one ``STIM`` line per channel goes out (the latest per channel wins when the
link is busy); ``off`` and ``safe_state`` send ``OFF`` ahead of anything queued.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

from ..base import ElectrotactileStimulator
from ..errors import DeviceIOError
from ..safety import StimulationCommand, StimulationLimits, WireStep
from .device import SerialDevice

__all__ = ["SerialStimulator"]


class SerialStimulator(SerialDevice, ElectrotactileStimulator):
    """Electrodes A (thumb), B (index), C (other fingers) of a handlab stimulator.

    Parameters
    ----------
    port : str
        Serial port or pyserial URL.
    role : str
    channels : sequence of str
        Electrode labels; as many as ``limits.n_channels`` and as the stimulator reports.
    limits : StimulationLimits or None
        Caps (default 8 mA, 20 V, 120 Hz, duty 0.3); :meth:`open` refuses a stimulator whose
        own caps are stricter, so that no command is refused in the middle of a trial.
    grades : tuple of models.esf.StimulationGrade or None
        The grade table the grades of ``stimulate``/``set_grades`` index (the protocol's
        ``[[esf.grades]]``; default Table 1 of paper 001).
    current_ma, voltage_v : float
        Amplitude sent with each grade (clipped to the caps).
    clock : callable or None
        Accepted for a uniform signature (the stimulator has no stream).
    baudrate : int
    **link
        Options of :class:`~handlab.devices.serial.transport.LineTransport`.
    """

    driver = "stimulator"
    kind = "stimulator"
    #: ``STIM`` carries Hz and mA and V with two decimals, the duty with four (PROTOCOLS.md 4.3)
    wire_steps = {"max_frequency_hz": WireStep("0.01", "Hz"),
                  "max_duty": WireStep("0.0001", "of the cycle"),
                  "max_current_ma": WireStep("0.01", "mA"),
                  "max_voltage_v": WireStep("0.01", "V")}

    def __init__(self, port: str, *, role: str = "stimulator",
                 channels: Sequence[str] = ("A", "B", "C"),
                 limits: StimulationLimits | None = None, grades: "tuple | None" = None,
                 current_ma: float = 8.0, voltage_v: float = 20.0,
                 clock: Callable[[], float] | None = None, baudrate: int = 115200,
                 **link: Any) -> None:
        ElectrotactileStimulator.__init__(self, role, list(channels),
                                          limits or StimulationLimits(n_channels=len(channels)),
                                          grades=grades, current_ma=current_ma,
                                          voltage_v=voltage_v)
        self._init_link(port, clock=clock, baudrate=baudrate, buffer_s=1.0, link=link)

    def _check_identity(self) -> None:
        ident = self._link.identity
        assert ident is not None
        if ident.n_channels != len(self.channels):
            raise DeviceIOError(f"{self.role}: the stimulator on {self.port} has "
                                f"{ident.n_channels} channels; the driver was configured for "
                                f"{len(self.channels)} ({', '.join(self.channels)})")
        try:
            imax, vmax, fmax, dmax = (float(x) for x in ident.extra[:4])
        except ValueError:
            raise DeviceIOError(f"{self.role}: the stimulator on {self.port} answered ID without "
                                f"its caps (got {' '.join(ident.extra)!r})") from None
        lim = self.limits
        looser = [f"{name} {mine:g} > {theirs:g}" for name, mine, theirs in (
            ("max_current_ma", lim.max_current_ma, imax),
            ("max_voltage_v", lim.max_voltage_v, vmax),
            ("max_frequency_hz", lim.max_frequency_hz, fmax),
            ("max_duty", lim.max_duty, dmax)) if mine > theirs + 1e-9]
        if looser:
            raise DeviceIOError(f"{self.role}: the stimulator on {self.port} has stricter caps "
                                f"than the session's limits ({', '.join(looser)}); lower the "
                                "limits in the session script to the stimulator's")

    def _write_channel(self, command: StimulationCommand) -> None:
        c, w = command, self._wire_decimal
        self._send("STIM", c.channel, w("max_frequency_hz", c.frequency_hz),
                   w("max_duty", c.duty), w("max_current_ma", c.current_ma),
                   w("max_voltage_v", c.voltage_v), key=f"STIM{c.channel}")

    def off(self) -> None:
        """Every channel off (one ``OFF``, sent before anything queued)."""
        self.state = [StimulationCommand(i, 0.0, 0.0, 0.0, 0.0)
                      for i in range(len(self.channels))]
        self._send_safe("OFF")

    def safe_state(self) -> None:
        """Every channel off."""
        self.off()

    def _harmless_command(self) -> tuple[str, tuple[Any, ...]]:
        return "OFF", ()
