"""A robotic or prosthetic hand controller on a serial port (``PROTOCOLS.md`` section 4.5).

A :class:`~handlab.devices.base.HandActuator`: ``command_joint_velocity`` (velocity cap of
:class:`~handlab.devices.safety.HandLimits` applied by the base class) sends ``V``; the controller's
state stream (``H`` lines: joint angles, then fingertip forces or base-joint torques) gives
:meth:`SerialHand.joint_positions` and :meth:`SerialHand.read_forces`. ``safe_state`` sends
``HOLD`` or ``OPEN`` (the ``safe`` parameter) ahead of anything queued.
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from ..base import HandActuator, SampleBlock
from ..errors import DeviceIOError, DeviceValueError
from ..safety import HandLimits, WireStep
from ..stream_facts import HAND_STATE_RATE_HZ
from .device import SerialDevice
from .lineproto import LineProtocolError
from .transport import SampleBuffer

__all__ = ["SerialHand", "HAND_SAFE_ACTIONS"]

HAND_SAFE_ACTIONS = ("hold", "open")
STATE_RATE_HZ = HAND_STATE_RATE_HZ   # the reference firmware's stream


class SerialHand(SerialDevice, HandActuator):
    """A hand whose controller speaks the handlab ``hand`` protocol.

    Parameters
    ----------
    port : str
        Serial port or pyserial URL.
    role : str
    n_joints : int
        Joints (motors) commanded by ``V``; the controller must report as many (3 for the
        reference firmware: thumb, index, the other three fingers).
    force_channels : sequence of str or None
        Names of the force columns of :meth:`read_forces`, as many as the controller reports;
        ``f0, f1, ...`` if None.
    limits : HandLimits or None
        Joint velocity cap (default 3 rad/s).
    safe : {"hold", "open"}
        What :meth:`safe_state` does: stop every motor where it is (keeps a grasp: an object
        is not dropped), or drive the hand open.
    clock : callable or None
        Session time (s) for the sample timestamps; ``time.monotonic`` if None.
    baudrate : int
    buffer_s : float
        State samples kept for a reader that does not read (s).
    **link
        Options of :class:`~handlab.devices.serial.transport.LineTransport`.
    """

    driver = "serial-hand"
    kind = "hand"
    #: ``V`` carries rad/s with three decimals (PROTOCOLS.md 4.5)
    wire_steps = {"max_joint_velocity_rad_s": WireStep("0.001", "rad/s")}

    def __init__(self, port: str, *, role: str = "hand", n_joints: int = 3,
                 force_channels: Sequence[str] | None = None, limits: HandLimits | None = None,
                 safe: str = "hold", clock: Callable[[], float] | None = None,
                 baudrate: int = 115200, buffer_s: float = 30.0, **link: Any) -> None:
        if isinstance(n_joints, bool) or not isinstance(n_joints, int) or n_joints < 1:
            raise DeviceValueError(f"{role}: Invalid value for the 'n_joints' parameter: "
                                   f"expected a positive integer, but got {n_joints!r} instead.")
        if safe not in HAND_SAFE_ACTIONS:
            raise DeviceValueError(f"{role}: Invalid value for the 'safe' parameter. Allowed "
                                   f"values are 'hold', 'open', but got {safe!r} instead.")
        HandActuator.__init__(self, role, n_joints, limits or HandLimits())
        self.safe_action = safe
        self.force_channels = list(force_channels) if force_channels is not None else None
        self.stream_channels = [f"q{i}" for i in range(n_joints)]   # replaced at open
        self.force_unit: str | None = None
        self._forces: SampleBuffer | None = None
        self._q_lock = threading.Lock()
        self._q = np.full(n_joints, np.nan)
        self._init_link(port, clock=clock, baudrate=baudrate, buffer_s=buffer_s, link=link)
        self._buffer_s = buffer_s

    def _nominal_rate_hz(self) -> float:
        return STATE_RATE_HZ

    def _check_identity(self) -> None:
        ident = self._link.identity
        assert ident is not None
        if ident.n_channels != self.n_joints:
            raise DeviceIOError(f"{self.role}: the hand on {self.port} has {ident.n_channels} "
                                f"joints; the driver was configured for {self.n_joints}")
        try:
            n_forces, self.force_unit = int(ident.extra[0]), ident.extra[1]
        except (IndexError, ValueError):
            raise DeviceIOError(f"{self.role}: the hand on {self.port} answered ID without the "
                                f"force channels and unit (got {' '.join(ident.extra)!r})") \
                from None
        if self.force_channels is None:
            self.force_channels = [f"f{i}" for i in range(n_forces)]
        elif len(self.force_channels) != n_forces:
            raise DeviceIOError(f"{self.role}: the hand on {self.port} reports {n_forces} force "
                                f"channels; force_channels names {len(self.force_channels)}")
        self._forces = SampleBuffer(n_forces, int(self._buffer_s * STATE_RATE_HZ))

    def _caps(self) -> list[tuple[str, float, float | None]]:
        return [("max_joint_velocity_rad_s", self.limits.max_joint_velocity_rad_s,
                 self.firmware_max_velocity_rad_s)]

    @property
    def firmware_max_velocity_rad_s(self) -> float | None:
        """The controller's own joint velocity cap (rad/s), from its ``ID`` reply."""
        ident = self._link.identity
        return float(ident.extra[2]) if ident is not None and len(ident.extra) > 2 else None

    def _on_line(self, fields: list[str], t_s: float) -> None:
        if fields[0] != "H" or self._forces is None:
            return
        values = [float(x) for x in fields[2:]]
        nj = self.n_joints
        if len(values) != nj + self._forces.n_channels:
            raise LineProtocolError(f"{len(values)} values; expected {nj} joint angles and "
                                    f"{self._forces.n_channels} forces")
        with self._q_lock:
            self._q = np.asarray(values[:nj])
        if self._buffer is not None:
            self._buffer.push(t_s, values[:nj])
        self._forces.push(t_s, values[nj:])

    def joint_positions(self) -> np.ndarray:
        """Latest measured joint angles (rad), shape (n_joints,); NaN before the first sample."""
        with self._q_lock:
            return self._q.copy()

    def read_positions(self) -> SampleBlock:
        """Joint angles (rad), shape (n_samples, n_joints), since the last call."""
        return self._drain()

    def read_forces(self) -> SampleBlock:
        """Forces (``force_unit``), shape (n_samples, n_force_channels), since the last call."""
        if self._forces is None:
            return SampleBlock(np.empty((0, 0)), np.empty(0))
        return self._forces.drain()

    def _write_joint_velocity(self, qdot_rad_s: list[float]) -> None:
        cap = self.limits.max_joint_velocity_rad_s
        self._send("V", *(self._wire_decimal("max_joint_velocity_rad_s", v, -cap)
                          for v in qdot_rad_s))

    def hold(self) -> bool:
        """Stop every motor where it is (sent first). False if the link is down."""
        return self._send("HOLD", urgent=True)

    def open_hand(self) -> bool:
        """Drive every joint to the open posture (the firmware's opening speed, sent first).
        False if the link is down."""
        return self._send("OPEN", urgent=True)

    def safe_state(self) -> None:
        """``HOLD`` or ``OPEN``, as configured by ``safe``."""
        self._sent_velocity = [0.0] * self.n_joints
        self._send_safe("OPEN" if self.safe_action == "open" else "HOLD")

    def stats(self) -> dict[str, Any]:
        out = super().stats()
        if self._forces is not None:
            out["overflow_samples"] += self._forces.overflow_samples
        return out

    def _harmless_command(self) -> tuple[str, tuple[Any, ...]]:
        return "V", tuple([0] * self.n_joints)
