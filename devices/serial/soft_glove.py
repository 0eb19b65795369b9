"""The soft-glove control box on a serial port (paper 000; ``PROTOCOLS.md`` section 4.1).

A :class:`~handlab.devices.base.GloveActuator`: ``command_forces`` (per-finger cap of
:class:`~handlab.devices.safety.GloveLimits` applied by the base class) sends ``F``; the box's FSR
stream (``S`` lines, 2 Hz) is read with ``read_fsr``; ``safe_state`` sends 0 N on every finger
ahead of anything queued.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

from ..base import GloveActuator, SampleBlock
from ..errors import DeviceIOError
from ..safety import GloveLimits, WireStep
from ..stream_facts import SOFT_GLOVE_FSR_RATE_HZ
from .device import SerialDevice
from .lineproto import LineProtocolError

__all__ = ["SerialSoftGlove", "FSR_RATE_HZ"]

FSR_RATE_HZ = SOFT_GLOVE_FSR_RATE_HZ   # paper 000: "FSR data ... at the rate of 2 Hz"


class SerialSoftGlove(SerialDevice, GloveActuator):
    """Soft robotic glove (thumb, index, middle) through its control box.

    Parameters
    ----------
    port : str
        Serial port or pyserial URL (``/dev/ttyUSB0``, ``socket://host:port``, a pty path).
    role : str
        Role name in the session.
    fingers : sequence of str
        Finger names, in the order of the ``F`` command and the ``S`` stream; the box must
        report as many (3 for the reference firmware).
    limits : GloveLimits or None
        Per-finger force cap (default 10 N).
    clock : callable or None
        Session time (s) for the FSR timestamps; ``time.monotonic`` if None.
    baudrate : int
        115200 for the reference firmware.
    buffer_s : float
        FSR samples kept for a reader that does not read (s).
    **link
        ``boot_timeout_s``, ``reply_timeout_s``, ``stall_timeout_s``, ``keepalive_s``,
        ``reconnect_delay_s``, ``reconnect_max_delay_s``, ``serial_options``
        (:class:`~handlab.devices.serial.transport.LineTransport`).
    """

    driver = "soft-glove"
    kind = "soft-glove"
    #: ``F`` carries newtons with two decimals (PROTOCOLS.md 4.1)
    wire_steps = {"max_finger_force_n": WireStep("0.01", "N")}

    def __init__(self, port: str, *, role: str = "glove",
                 fingers: Sequence[str] = ("thumb", "index", "middle"),
                 limits: GloveLimits | None = None, clock: Callable[[], float] | None = None,
                 baudrate: int = 115200, buffer_s: float = 60.0, **link: Any) -> None:
        GloveActuator.__init__(self, role, list(fingers), limits or GloveLimits())
        self.stream_channels = list(self.fingers)
        self.units = "N"
        self._init_link(port, clock=clock, baudrate=baudrate, buffer_s=buffer_s, link=link)

    def _nominal_rate_hz(self) -> float:
        return FSR_RATE_HZ

    def _check_identity(self) -> None:
        ident = self._link.identity
        if ident is not None and ident.n_channels != len(self.fingers):
            raise DeviceIOError(f"{self.role}: the glove box on {self.port} has "
                                f"{ident.n_channels} fingers; the driver was configured for "
                                f"{len(self.fingers)} ({', '.join(self.fingers)})")

    @property
    def firmware_max_force_n(self) -> float | None:
        """The box's own per-finger force cap (N), from its ``ID`` reply."""
        ident = self._link.identity
        return float(ident.extra[0]) if ident is not None and ident.extra else None

    def _on_sample(self, fields: list[str]) -> list[float] | None:
        if fields[0] != "S":
            return None
        values = [float(x) for x in fields[2:]]
        if len(values) != len(self.fingers):
            raise LineProtocolError(f"{len(values)} FSR values; expected {len(self.fingers)}")
        return values

    def _write_forces(self, forces_n: list[float]) -> None:
        self._send("F", *(self._wire_decimal("max_finger_force_n", f) for f in forces_n))

    def safe_state(self) -> None:
        """0 N on every finger, sent before anything still queued."""
        self._sent_forces = [0.0] * len(self.fingers)
        self._send_safe("F", *self._sent_forces)

    def read_fsr(self) -> SampleBlock:
        """FSR forces (N), shape (n_samples, n_fingers), since the last call; never blocks."""
        return self._drain()

    def _caps(self) -> list[tuple[str, float, float | None]]:
        return [("max_finger_force_n", self.limits.max_finger_force_n, self.firmware_max_force_n)]

    def _harmless_command(self) -> tuple[str, tuple[Any, ...]]:
        return "F", tuple([0] * len(self.fingers))
