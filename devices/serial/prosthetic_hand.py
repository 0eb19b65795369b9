"""The HIT/DLR Prosthetic Hand II layout on a serial port (paper 001; ``PROTOCOLS.md``
section 4.5).

A :class:`~handlab.devices.base.ProstheticHand` on a controller that speaks the handlab ``hand``
protocol: ``preshape`` sends ``PRESHAPE``, ``close_fingers`` (closing force per motor, cap of
:class:`~handlab.devices.safety.ProstheticHandLimits` applied by the base class) ``CLOSE``,
``open_hand`` ``OPEN``; positions and base-joint torques come from the ``H`` stream. The
instruction frames of the paper's Table 5 (:mod:`handlab.devices.hitdlr`) are sent by name with
:meth:`SerialProstheticHand.instruction`.
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from ..base import ProstheticHand
from ..errors import DeviceIOError, DeviceValueError
from ..hitdlr import INSTRUCTION_FRAMES
from ..safety import ProstheticHandLimits, WireStep
from ..stream_facts import PROSTHETIC_HAND_STATE_RATE_HZ
from .device import SerialDevice
from .hand import HAND_SAFE_ACTIONS
from .lineproto import LineProtocolError

__all__ = ["SerialProstheticHand"]

STATE_RATE_HZ = PROSTHETIC_HAND_STATE_RATE_HZ   # the reference firmware's stream


class SerialProstheticHand(SerialDevice, ProstheticHand):
    """Three motors (thumb, index, the other three fingers) with position and torque sensors.

    Parameters
    ----------
    port : str
        Serial port or pyserial URL.
    role : str
    motors : sequence of str
        Motor names; the controller must report as many joints and as many torque channels.
    limits : ProstheticHandLimits or None
        Closing-force cap per motor (default 1.2 N m).
    safe : {"hold", "open"}
        What :meth:`safe_state` does: stop squeezing and hold the posture (the role's
        default: a held object is not dropped), or open the hand.
    clock : callable or None
        Session time (s) for the sample timestamps; ``time.monotonic`` if None.
    baudrate : int
    buffer_s : float
        State samples kept for a reader that does not read (s).
    **link
        Options of :class:`~handlab.devices.serial.transport.LineTransport`.
    """

    driver = "hitdlr-hand"
    kind = "hand"
    #: ``CLOSE`` carries N m with three decimals (PROTOCOLS.md 4.5)
    wire_steps = {"max_torque_nm": WireStep("0.001", "N m")}

    def __init__(self, port: str, *, role: str = "hand",
                 motors: Sequence[str] = ("thumb", "index", "others"),
                 limits: ProstheticHandLimits | None = None, safe: str = "hold",
                 clock: Callable[[], float] | None = None, baudrate: int = 115200,
                 buffer_s: float = 30.0, **link: Any) -> None:
        if safe not in HAND_SAFE_ACTIONS:
            raise DeviceValueError(f"{role}: Invalid value for the 'safe' parameter. Allowed "
                                   f"values are 'hold', 'open', but got {safe!r} instead.")
        ProstheticHand.__init__(self, role, list(motors), limits or ProstheticHandLimits())
        self.safe_action = safe
        self.safe_mode = safe
        #: every instruction carried out: (name, frame of Table 5)
        self.instructions: list[tuple[str, str]] = []
        n = len(self.motors)
        self.stream_channels = [f"q_{m}" for m in self.motors] + [f"tau_{m}" for m in self.motors]
        self._state_lock = threading.Lock()
        self._q = np.full(n, np.nan)
        self._tau = np.full(n, np.nan)
        self._init_link(port, clock=clock, baudrate=baudrate, buffer_s=buffer_s, link=link)

    def _nominal_rate_hz(self) -> float:
        return STATE_RATE_HZ

    def _check_identity(self) -> None:
        ident = self._link.identity
        assert ident is not None
        n = len(self.motors)
        try:
            n_torques, unit = int(ident.extra[0]), ident.extra[1]
        except (IndexError, ValueError):
            raise DeviceIOError(f"{self.role}: the hand on {self.port} answered ID without its "
                                f"torque channels and unit (got {' '.join(ident.extra)!r})") \
                from None
        if ident.n_channels != n or n_torques != n:
            raise DeviceIOError(f"{self.role}: the hand on {self.port} has {ident.n_channels} "
                                f"motors and {n_torques} torque sensors; the driver was "
                                f"configured for {n} ({', '.join(self.motors)})")
        if unit != "Nm":
            raise DeviceIOError(f"{self.role}: the hand on {self.port} measures {unit!r}; the "
                                "prosthetic-hand role needs base-joint torques ('Nm')")

    # -- stream --------------------------------------------------------------------------------

    def _on_sample(self, fields: list[str]) -> list[float] | None:
        if fields[0] != "H":
            return None
        values = [float(x) for x in fields[2:]]
        n = len(self.motors)
        if len(values) != 2 * n:
            raise LineProtocolError(f"{len(values)} values; expected {n} positions and {n} "
                                    "torques")
        with self._state_lock:
            self._q = np.asarray(values[:n])
            self._tau = np.asarray(values[n:])
        return values

    def positions(self) -> np.ndarray:
        """Latest motor positions (rad), shape (n_motors,); NaN before the first sample."""
        with self._state_lock:
            return self._q.copy()

    def torques(self) -> np.ndarray:
        """Latest base-joint torques (N m), shape (n_motors,); NaN before the first sample."""
        with self._state_lock:
            return self._tau.copy()

    def read_state(self) -> Any:
        """Positions then torques, shape (n_samples, 2 n_motors), since the last call."""
        return self._drain()

    # -- commands ------------------------------------------------------------------------------

    def _write_preshape(self, grasp_type: str) -> None:
        self._send("PRESHAPE", grasp_type)

    def _write_close(self, torques_nm: list[float]) -> None:
        self._send("CLOSE", *(self._wire_decimal("max_torque_nm", t) for t in torques_nm))

    def _write_open_hand(self) -> None:
        self._send("OPEN", key="MOVE")

    def safe_state(self) -> None:
        """``HOLD`` (no closing force, posture held) or ``OPEN``, as configured by ``safe``;
        sent before anything queued."""
        self._sent_close = [0.0] * len(self.motors)
        self._send_safe("OPEN" if self.safe_action == "open" else "HOLD")

    def instruction(self, name: str) -> bool:
        """Carry out the instruction ``name`` of paper 001's Table 5 (``grasp``, ``unclench``,
        ``pinch``); False if the link is down or the command was held back (an emergency
        stop, the rate limit).

        ``unclench`` sends its frame (F700AD41AD41): opening is safe. The closing instructions
        are not sent as their raw frames, which close the hand in position mode with no torque
        limit: ``grasp`` (F700AA11AA11) and ``pinch`` (F700AC31AC31) preshape for the grasp
        type, then close with the per-motor cap split as the grasp type splits the closure
        (eq. 8 for the pinch) through :meth:`close_fingers`, so the session's limits, the stop
        latch and the rate limit apply. :attr:`instructions` logs each instruction with its
        frame.

        Raises
        ------
        DeviceValueError
            ``name`` is not one of the frames of :data:`handlab.devices.hitdlr.INSTRUCTION_FRAMES`.
        """
        frame = INSTRUCTION_FRAMES.get(name) if isinstance(name, str) else None
        if frame is None:
            raise DeviceValueError(f"{self.role}: unknown instruction {name!r}; expected one of "
                                   f"{', '.join(INSTRUCTION_FRAMES)}")
        self.instructions.append((name, frame))
        if name == "unclench":
            return self._send("FRAME", frame, key="MOVE")
        if self.commands_blocked:
            self.blocked_commands += 1
            return False
        from handlab.models.esf import GRASP_SPLITS

        held_back = self.blocked_commands + self.rate_limited
        self.preshape(name)
        cap = self.limits.max_torque_nm
        self.close_fingers([cap * share for share in GRASP_SPLITS[name]])
        return self.blocked_commands + self.rate_limited == held_back

    @property
    def firmware_max_torque_nm(self) -> float | None:
        """The controller's own closing-torque cap, from its ``ID`` reply."""
        ident = self._link.identity
        return float(ident.extra[3]) if ident is not None and len(ident.extra) > 3 else None

    def _caps(self) -> list[tuple[str, float, float | None]]:
        return [("max_torque_nm", self.limits.max_torque_nm, self.firmware_max_torque_nm)]

    def _harmless_command(self) -> tuple[str, tuple[Any, ...]]:
        return "HOLD", ()
