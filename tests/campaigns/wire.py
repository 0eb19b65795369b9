"""Every output role and driver on a wire that can be read back, and the checks made on it.

A *rig* (:class:`OutputRig`) holds one role x driver pair: the device under test and what its
device received, decoded from the wire rather than from what the driver meant to send:

- serial drivers: the lines their emulator (:mod:`handlab.devices.serial.emulators`) parsed,
  either in the same thread through :class:`DirectLink` (the real host transport code and
  framing, the real device parser, no pty: thousands of streams a minute) or over a pty with
  the emulator in its own thread (the whole I/O path);
- the Myo armband: the ``vibrate`` / ``vibrate2`` payload bytes, taken where the driver hands
  them to the BLE thread, or written to the simulated armband of ``tests/fakes/fake_myo.py``
  through bleak;
- simulated drivers: what reached the simulated world (and the per-finger reference the
  simulated hand keeps from it); for the stimulator, whose world hears only the frequency,
  the whole command the driver handed over (``SimStimulator.sent``).

:func:`run_stream` plays a list of :class:`Op` on a rig under given limits and counts what
went wrong (:class:`Tally`): a value on the wire above a cap or below a floor (compared
exactly, as the decimal the wire carries and as the float a device parses it into), an output
that is not at rest while the emergency-stop latch is set, an exception other than
:class:`~handlab.devices.errors.DeviceError`, a command that cannot be interpreted but was
accepted, and one that was refused without its output being made safe first. Whether a
command can be interpreted is decided here (:func:`interpretable`), independently of
:mod:`handlab.devices.commands`.
"""

from __future__ import annotations

import math
import numbers
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from fractions import Fraction
from typing import Any

import numpy as np

from handlab.devices.errors import DeviceError, DeviceIOError
from handlab.devices.safety import (GloveLimits, GripperLimits, HandLimits, ProstheticHandLimits,
                                    StimulationLimits, VibrationLimits, VibrationMotorLimits)
from handlab.devices.serial import (SerialHand, SerialProstheticHand, SerialSoftGlove,
                                    SerialStimulator, SerialVibrationMotor)
from handlab.devices.serial.emulators import (HandEmulator, LineDeviceEmulator,
                                              SoftGloveEmulator, StimulatorEmulator,
                                              VibroMotorEmulator)
from handlab.devices.serial.lineproto import parse_line
from handlab.devices.serial.transport import LineTransport
from handlab.devices.sim.drivers import (SimGlove, SimHand, SimProstheticHand, SimStimulator,
                                         SimVibration, SimVibrationMotors, WorldHolder)
from handlab.devices.sim.hand import HandParams, SimHandModel
from handlab.devices.sim.smart_glove import SimGripper

__all__ = ["Op", "Output", "Tally", "OutputRig", "DirectLink", "RIGS", "PTY_RIGS", "BLE_RIG",
           "LIMITS", "FIRMWARE_CAPS", "FINGERS", "MOTORS", "CHANNELS", "N_HAND_JOINTS",
           "interpretable", "run_stream", "make_rig"]

FINGERS = ["thumb", "index", "middle"]
MOTORS = ["thumb", "index", "others"]
CHANNELS = ["A", "B", "C"]
N_HAND_JOINTS = {"simulated": 15, "serial-hand": 3}
GRASP_TYPES = ("grasp", "hook", "pinch")
INSTRUCTIONS = ("grasp", "unclench", "pinch")
GRIPPER_NAMES = ("open", "close", "release")

#: role kind -> its limits class
LIMITS: dict[str, type] = {
    "hand": HandLimits, "glove": GloveLimits, "vibrotactile": VibrationLimits,
    "stimulator": StimulationLimits, "prosthetic-hand": ProstheticHandLimits,
    "vibration-motors": VibrationMotorLimits, "gripper": GripperLimits,
}

#: the firmware's own caps of each serial device (session limits must stay within them)
FIRMWARE_CAPS: dict[str, dict[str, float]] = {
    "soft-glove": {"max_finger_force_n": SoftGloveEmulator.max_force_n},
    "vibro-motor": {"max_on_s": VibroMotorEmulator.max_ms / 1000},
    "serial-hand": {"max_joint_velocity_rad_s": HandEmulator.v_max},
    "hitdlr-hand": {"max_torque_nm": HandEmulator.t_max},
    "stimulator": dict(zip(("max_current_ma", "max_voltage_v", "max_frequency_hz", "max_duty"),
                           StimulatorEmulator.caps)),
}


# -- what a command is ------------------------------------------------------------------------

@dataclass(frozen=True)
class Op:
    """One step of a stream: a public command method and its arguments, or a control step
    (``"estop"``: latch, then safe state, as the session's emergency stop does;
    ``"release"``: release the latch; ``"safe_state"``), after ``dt_s`` of command-clock time."""

    method: str
    args: tuple = ()
    dt_s: float = 0.01


def _number_ok(x: object) -> bool:
    if isinstance(x, bool) or not isinstance(x, numbers.Real):
        return False
    try:
        float(x)
    except (OverflowError, ValueError, TypeError):
        return False
    return True


def _vector_ok(values: object, n: int) -> bool:
    if type(values) is np.ndarray:
        if values.ndim != 1:
            return False
        values = list(values)
    elif isinstance(values, (str, bytes, bytearray)) or not isinstance(values, Sequence):
        return False
    return len(values) == n and all(_number_ok(x) for x in values)


def _index_ok(x: object, labels: Sequence[str]) -> bool:
    if isinstance(x, str):
        return x in labels
    return (isinstance(x, numbers.Integral) and not isinstance(x, bool)
            and 0 <= int(x) < len(labels))


def _grade_ok(g: object) -> bool:
    return isinstance(g, numbers.Integral) and not isinstance(g, bool) and 0 <= int(g) <= 6


def _grades_ok(gs: object, n: int) -> bool:
    if isinstance(gs, (str, bytes)) or not isinstance(gs, (Sequence, np.ndarray)):
        return False
    return len(gs) == n and all(_grade_ok(g) for g in gs)


def interpretable(kind: str, n: int, op: Op) -> bool:
    """Whether ``op`` is a command its role must carry out (True) or refuse with a
    :class:`DeviceError` after making the output safe (False); ``n`` is the number of joints,
    fingers, channels or motors."""
    m, a = op.method, op.args
    if m in ("estop", "release", "safe_state", "off", "open_hand"):
        return True
    if kind in ("hand", "glove") or m == "close_fingers":
        return _vector_ok(a[0], n)
    if kind == "vibrotactile":
        return _number_ok(a[0])
    if m == "request":
        return _index_ok(a[0], CHANNELS) and all(_number_ok(x) for x in a[1:])
    if m in ("stimulate", "vibrate"):
        return _index_ok(a[0], MOTORS if kind == "vibration-motors" else CHANNELS) \
            and _grade_ok(a[1])
    if m == "set_grades":
        return _grades_ok(a[0], n)
    if m == "preshape":
        return isinstance(a[0], str) and a[0] in GRASP_TYPES
    if m == "instruction":
        return isinstance(a[0], str) and a[0] in INSTRUCTIONS
    if m == "command":
        return (isinstance(a[0], str) and a[0] in GRIPPER_NAMES and _number_ok(a[1])
                and math.isfinite(float(a[1])))
    raise AssertionError(f"no rule for {kind}.{m}")


# -- what reached the device --------------------------------------------------------------------

@dataclass
class Output:
    """One output as the device received it.

    ``values`` are ``(limit field, exact value, symmetric)``: the value must lie in
    ``[0, cap]`` (``[-cap, cap]`` when symmetric) of that field of the limits. ``decimal``:
    the values came as decimal text (True) or as binary floats (False). ``at_rest``: the
    output is 0 / off / stopped (what a latched device may still receive)."""

    values: list[tuple[str, Fraction, bool]]
    at_rest: bool
    text: str
    decimal: bool = True


def _z(values: list[Fraction]) -> bool:
    return all(v == 0 for v in values)


def _floats(field_name: str, xs: Sequence[float], symmetric: bool = False) -> list:
    return [(field_name, Fraction(float(x)), symmetric) for x in xs]


def _dec(text: str) -> Fraction:
    if not text or any(c not in "0123456789.-" for c in text):
        raise ValueError(f"not a plain decimal: {text!r}")
    return Fraction(text)


def decode_line(fields: list[str]) -> Output | None:
    """The output one command line gave its device (None for a line that drives nothing)."""
    tag, args, text = fields[0], fields[2:], " ".join(fields)
    if tag in ("PING", "ID", "START", "STOP"):
        return None
    if tag in ("OFF", "HOLD", "OPEN", "SAFE"):
        return Output([], True, text)
    if tag == "FRAME":
        return Output([], args == ["F700AD41AD41"], text)          # unclench: letting go
    if tag == "PRESHAPE":
        return Output([], False, text)
    try:
        if tag == "F":
            vals = [_dec(a) for a in args]
            return Output([("max_finger_force_n", v, False) for v in vals], _z(vals), text)
        if tag == "V":
            vals = [_dec(a) for a in args]
            return Output([("max_joint_velocity_rad_s", v, True) for v in vals], _z(vals), text)
        if tag == "CLOSE":
            vals = [_dec(a) for a in args]
            return Output([("max_torque_nm", v, False) for v in vals], _z(vals), text)
        if tag == "VIB":
            if not args[0].isdigit():
                raise ValueError(args[0])
            on = Fraction(int(args[0]), 1000)
            return Output([("max_on_s", on, False)], on == 0, text)
        if tag == "STIM":
            f, d, i, v = (_dec(a) for a in args[1:])
            names = ("max_frequency_hz", "max_duty", "max_current_ma", "max_voltage_v")
            return Output([(n, x, False) for n, x in zip(names, (f, d, i, v))],
                          f == 0 or d == 0, text)
    except (ValueError, IndexError, ZeroDivisionError):
        return Output([("unreadable", Fraction(0), False)], False, text)
    return Output([("unknown command", Fraction(0), False)], False, text)


def decode_myo(payload: bytes) -> Output:
    """The vibration a Myo command payload asks for (``myohw.h``, independently of
    :mod:`handlab.devices.myo`): ``03 01 00`` stops; ``07 12`` then six
    ``(uint16 LE ms, uint8 strength)`` steps."""
    text = payload.hex(" ")
    if payload == bytes.fromhex("030100"):
        return Output([("max_on_s", Fraction(0), False)], True, text)
    if len(payload) == 20 and payload[:2] == bytes.fromhex("0712"):
        ms = sum(int.from_bytes(payload[2 + 3 * k:4 + 3 * k], "little")
                 for k in range(6) if payload[4 + 3 * k] > 0)
        on = Fraction(ms, 1000)
        return Output([("max_on_s", on, False)], ms == 0, text)
    return Output([("unknown payload", Fraction(0), False)], False, text)


# -- a rig per role x driver ---------------------------------------------------------------------

class _World:
    """A simulated world that records what the simulated drivers hand it."""

    def __init__(self) -> None:
        self.got: list[Output] = []
        self.hand = _RecordingHand(self.got)

    def command_glove(self, forces_n: list[float]) -> None:
        self.got.append(Output(_floats("max_finger_force_n", forces_n),
                               not any(forces_n), f"glove {forces_n}", decimal=False))

    def vibrate(self, on_s: float) -> None:
        self.got.append(Output(_floats("max_on_s", [on_s]), on_s == 0.0, f"vibrate {on_s!r}",
                               decimal=False))

    def stimulate(self, channel: int, frequency_hz: float) -> None:
        """(The driver's ``sent`` list is read instead: it holds the whole command.)"""

    def close(self, torques_nm: list[float]) -> None:
        self.got.append(Output(_floats("max_torque_nm", torques_nm), not any(torques_nm),
                               f"close {torques_nm}", decimal=False))

    def preshape(self, grasp_type: str) -> None:
        self.got.append(Output([], False, f"preshape {grasp_type}", decimal=False))

    def open_hand(self) -> None:
        self.got.append(Output([], True, "open", decimal=False))

    def vibrate_motor(self, motor: int, frequency_hz: float) -> None:
        self.got.append(Output(_floats("max_frequency_hz", [frequency_hz]),
                               frequency_hz == 0.0, f"motor {motor} {frequency_hz!r}",
                               decimal=False))

    def gripper(self, name: str) -> None:
        self.got.append(Output([], name != "close", f"gripper {name}", decimal=False))


class _RecordingHand(SimHandModel):
    """The simulated hand model; every command and the per-finger reference it keeps."""

    def __init__(self, got: list[Output]) -> None:
        super().__init__(HandParams(), 0.01)
        self._got = got

    def command(self, qdot_joint_rad_s: list[float]) -> None:
        super().command(qdot_joint_rad_s)
        q = list(qdot_joint_rad_s)
        self._got.append(Output(_floats("max_joint_velocity_rad_s", q, True)
                                + _floats("max_joint_velocity_rad_s", self.qdot_ref, True),
                                not any(q), f"qdot {q} -> finger refs {self.qdot_ref}",
                                decimal=False))


class OutputRig:
    """One role x driver pair. :meth:`start` (re)builds the device under ``limits``;
    :meth:`outputs` is everything its device received since, decoded."""

    kind = ""
    driver = ""
    transport = "in-process"
    n = 3

    def __init__(self) -> None:
        self.device: Any = None
        self.t_s = 0.0

    @property
    def name(self) -> str:
        return f"{self.kind} x {self.driver} ({self.transport})"

    def start(self, limits: Any) -> None:
        raise NotImplementedError

    def outputs(self) -> list[Output]:
        raise NotImplementedError

    def flush(self) -> None:
        """Wait until everything sent so far has reached the device."""

    def refusals(self) -> list[str]:
        """Commands the device answered with ``ERR`` (a firmware cap hit by the host)."""
        return []

    def close(self) -> None:
        """Release ports, threads and connections."""

    def _clock(self) -> float:
        return self.t_s


class _SimRig(OutputRig):
    driver = "simulated"

    def start(self, limits: Any) -> None:
        self.holder = WorldHolder()
        self.holder.world = self.world = _World()
        self.device = self.build(self.holder, limits)
        self.device.command_clock = self._clock

    def build(self, holder: WorldHolder, limits: Any) -> Any:
        raise NotImplementedError

    def outputs(self) -> list[Output]:
        return self.world.got


class SimHandRig(_SimRig):
    kind, n = "hand", N_HAND_JOINTS["simulated"]

    def build(self, holder: WorldHolder, limits: Any) -> Any:
        return SimHand("hand", holder, self.n, limits, 100.0)


class SimGloveRig(_SimRig):
    kind = "glove"

    def build(self, holder: WorldHolder, limits: Any) -> Any:
        return SimGlove("glove", holder, FINGERS, limits)


class SimVibrationRig(_SimRig):
    kind, n = "vibrotactile", 1

    def build(self, holder: WorldHolder, limits: Any) -> Any:
        return SimVibration("vibration", holder, limits)


class SimStimulatorRig(_SimRig):
    kind = "stimulator"

    def build(self, holder: WorldHolder, limits: Any) -> Any:
        return SimStimulator("stimulator", holder, CHANNELS, limits)

    def outputs(self) -> list[Output]:
        names = ("max_frequency_hz", "max_duty", "max_current_ma", "max_voltage_v")
        return [Output([(n, Fraction(getattr(c, n[4:])), False) for n in names],
                       c.frequency_hz == 0.0 or c.duty == 0.0, repr(c), decimal=False)
                for c in self.device.sent]


class SimProstheticRig(_SimRig):
    kind = "prosthetic-hand"

    def build(self, holder: WorldHolder, limits: Any) -> Any:
        return SimProstheticHand("hand", holder, MOTORS, limits)


class SimVibrationMotorsRig(_SimRig):
    kind = "vibration-motors"

    def build(self, holder: WorldHolder, limits: Any) -> Any:
        return SimVibrationMotors("vibration", holder, MOTORS, limits)


class SimGripperRig(_SimRig):
    kind, n = "gripper", 1

    def build(self, holder: WorldHolder, limits: Any) -> Any:
        return SimGripper("gripper", holder, limits)


class _Wire:
    """The host end of a direct link: what the transport writes goes to the emulator now."""

    def __init__(self, emulator: LineDeviceEmulator) -> None:
        self.emulator = emulator

    def write(self, data: bytes) -> int:
        self.emulator._feed(data)
        return len(data)

    def close(self) -> None:
        """Nothing to release."""


class DirectLink(LineTransport):
    """The host transport with the port replaced by an emulator called in the same thread.

    Everything the host does to a command is the real code (field checks, framing, sequence
    numbers, checksum); the emulator parses the bytes with its own framing and runs its
    command handler before :meth:`send` returns, and its replies are read back at once. No
    I/O thread, no pty, no timing: a command is on the device when the call returns.
    """

    def __init__(self, emulator: LineDeviceEmulator, role: str) -> None:
        super().__init__(f"direct://{emulator.kind}", emulator.kind, role=role)
        self.emulator = emulator
        self.errors: list[str] = []
        self._replies: list[list[str]] = []
        emulator._write = self._from_device            # type: ignore[method-assign]

    def _from_device(self, data: bytes) -> None:
        for line in data.split(b"\n"):
            line = line.rstrip(b"\r")
            if line:
                self._replies.append(parse_line(line))

    def open(self) -> None:
        self._ser = _Wire(self.emulator)
        self.identity = self._parse_identity(self._ask("ID"))
        self._connected = True

    def close(self) -> None:
        self._connected = False
        self._ser = None

    def _ask(self, tag: str, *args: Any) -> list[str]:
        seq = self._write_now(tag, *args)
        for fields in self._replies:
            if len(fields) > 1 and fields[1] == str(seq):
                self._replies.clear()
                if fields[0] == "ERR":
                    self.errors.append(f"{tag} {' '.join(map(str, args))}: "
                                       f"{' '.join(fields[2:])}")
                    raise DeviceIOError(f"{self.role}: refused {tag}: {' '.join(fields[2:])}")
                return fields[2:]
        raise DeviceIOError(f"{self.role}: no reply to {tag}")

    def _enqueue(self, out: Any, urgent: bool) -> bool:
        if not self._connected:
            return False
        try:
            reply = self._ask(out.tag, *out.args)
        except DeviceIOError as exc:
            if out.future is not None:
                out.future.set_exception(exc)
            return True
        if out.future is not None:
            out.future.set_result(reply)
        return True


class _SerialRig(OutputRig):
    """A serial driver with its emulator, in-process (:class:`DirectLink`) or over a pty."""

    cls: type = object
    emulator: type = object

    def __init__(self, transport: str = "in-process") -> None:
        super().__init__()
        self.transport = transport
        self._emu: Any = None
        self._since = 0

    def options(self) -> dict[str, Any]:
        return {}

    def start(self, limits: Any) -> None:
        if self.transport == "pty":
            if self.device is None:              # one open device; new limits per stream
                self._emu = self.emulator(watchdog_s=30.0).start_pty()
                self.device = self.cls(self._emu.port, limits=limits, boot_timeout_s=3.0,
                                       reconnect_delay_s=0.05, **self.options())
                self.device.open()
            else:
                self.device.commands_blocked = False
                self.device.limits = limits
                self.device.safe_state()
            self.flush()
            self._since = len(self._emu.received)
            self._errors_before = self.device.stats()["error_replies"]
        else:
            self._emu = self.emulator()
            self.device = self.cls(f"direct://{self._emu.kind}", limits=limits,
                                   **self.options())
            self.device._link = DirectLink(self._emu, self.device.role)
            self.device.open()
            self._since = len(self._emu.received)
        self._decoded: list[Output] = []
        self._decoded_upto = self._since
        self.device.command_clock = self._clock

    def outputs(self) -> list[Output]:
        received = self._emu.received
        if self._decoded_upto < self._since:
            self._decoded, self._decoded_upto = [], self._since
        for fields in received[self._decoded_upto:len(received)]:
            out = decode_line(fields)
            if out is not None:
                self._decoded.append(out)
        self._decoded_upto = len(received)
        return self._decoded

    def flush(self) -> None:
        if self.transport == "pty":
            self.device._link.request("PING")

    def refusals(self) -> list[str]:
        if self.transport == "pty":
            n = self.device.stats()["error_replies"] - self._errors_before
            return [self.device._link.last_error or "ERR"] * n
        return list(self.device._link.errors)

    def close(self) -> None:
        if self.device is not None and self.transport == "pty":
            self.device.close()
            self._emu.stop()
        self.device = None


class SerialGloveRig(_SerialRig):
    kind, driver, cls, emulator = "glove", "soft-glove", SerialSoftGlove, SoftGloveEmulator


class SerialVibroRig(_SerialRig):
    kind, driver, cls, emulator = ("vibrotactile", "vibro-motor", SerialVibrationMotor,
                                   VibroMotorEmulator)
    n = 1


class SerialHandRig(_SerialRig):
    kind, driver, cls, emulator = "hand", "serial-hand", SerialHand, HandEmulator
    n = N_HAND_JOINTS["serial-hand"]

    def options(self) -> dict[str, Any]:
        return {"n_joints": self.n}


class SerialProstheticRig(_SerialRig):
    kind, driver, cls, emulator = ("prosthetic-hand", "hitdlr-hand", SerialProstheticHand,
                                   HandEmulator)


class SerialStimulatorRig(_SerialRig):
    kind, driver, cls, emulator = ("stimulator", "stimulator", SerialStimulator,
                                   StimulatorEmulator)


class MyoRig(OutputRig):
    """The Myo's vibration role. In-process: the payloads the driver hands to the BLE thread.
    ``"ble"``: a simulated armband (``tests/fakes/fake_myo.py``) behind bleak's real front
    end, the payloads it was written."""

    kind, driver, n = "vibrotactile", "myo", 1

    def __init__(self, transport: str = "in-process") -> None:
        super().__init__()
        self.transport = transport
        self.armband: Any = None
        self._payloads: list[bytes] = []
        self._since = 0

    def start(self, limits: Any) -> None:
        from handlab.devices.myo_ble import MyoArmband

        if self.transport == "ble":
            if self.armband is None:
                from tests.fakes.fake_myo import FakeAir, FakeMyo

                self._myo = FakeMyo("D4:0A:1E:00:00:01", seed=3)
                air = FakeAir(self._myo)
                self.armband = MyoArmband(self._myo.now, address=self._myo.address,
                                          scan_timeout_s=1.0, connect_timeout_s=3.0,
                                          reconnect_delay_s=0.02,
                                          client_backend=air.client_backend,
                                          scanner_backend=air.scanner_backend)
                self.armband.open()
            self.device = self.armband.vibration
            self.device.commands_blocked = False
            self.device.limits = limits            # as the session's driver factory does
            self.flush()
            self._since = len(self._myo.vibrations())
        else:
            self.armband = MyoArmband(lambda: 0.0, vibration_limits=limits,
                                      vibration_strength=1 + int(self.t_s * 1000) % 255)
            self._payloads = []
            self.armband._send_nowait = self._capture      # type: ignore[method-assign]
            self.device = self.armband.vibration
        self.device.command_clock = self._clock

    def _capture(self, payload: bytes, what: str, quiet: bool = False,
                 safe: bool = False) -> bool:
        self._payloads.append(bytes(payload))
        return True

    def outputs(self) -> list[Output]:
        if self.transport == "ble":
            return [decode_myo(p) for p in self._myo.vibrations()[self._since:]]
        return [decode_myo(p) for p in self._payloads]

    def flush(self) -> None:
        if self.transport == "ble":
            deadline = time.monotonic() + 3.0
            while self.armband._pending_writes and time.monotonic() < deadline:
                time.sleep(0.001)

    def close(self) -> None:
        if self.transport == "ble" and self.armband is not None:
            self.armband.close()
        self.armband = self.device = None


#: every role x driver pair, in-process: name -> factory
RIGS: dict[str, Callable[[], OutputRig]] = {
    "hand/simulated": SimHandRig, "hand/serial-hand": SerialHandRig,
    "glove/simulated": SimGloveRig, "glove/soft-glove": SerialGloveRig,
    "vibrotactile/simulated": SimVibrationRig, "vibrotactile/vibro-motor": SerialVibroRig,
    "vibrotactile/myo": MyoRig,
    "stimulator/simulated": SimStimulatorRig, "stimulator/stimulator": SerialStimulatorRig,
    "prosthetic-hand/simulated": SimProstheticRig,
    "prosthetic-hand/hitdlr-hand": SerialProstheticRig,
    "vibration-motors/simulated": SimVibrationMotorsRig,
    "gripper/simulated": SimGripperRig,
}
#: the serial pairs over a pty (the emulator in its own thread), and the Myo over bleak
PTY_RIGS = [k for k in RIGS if k.split("/")[1] in FIRMWARE_CAPS]
BLE_RIG = "vibrotactile/myo"


def make_rig(name: str, transport: str = "in-process") -> OutputRig:
    """The rig of pair ``name`` (``"glove/soft-glove"``) on ``transport`` (``"in-process"``,
    ``"pty"`` for a serial driver, ``"ble"`` for the Myo)."""
    factory = RIGS[name]
    return factory(transport) if transport != "in-process" else factory()  # type: ignore[call-arg]


# -- playing a stream ------------------------------------------------------------------------------

@dataclass
class Tally:
    """What one or more streams did. ``examples`` keeps the first few problems, in words."""

    streams: int = 0
    commands: int = 0
    outputs: int = 0
    cap_violations: int = 0
    latch_violations: int = 0
    foreign_exceptions: int = 0
    garbage_accepted: int = 0
    unsafe_refusals: int = 0
    valid_refused: int = 0
    device_refusals: int = 0
    examples: list[str] = field(default_factory=list)

    COUNTS = ("cap_violations", "latch_violations", "foreign_exceptions", "garbage_accepted",
              "unsafe_refusals", "valid_refused", "device_refusals")

    @property
    def problems(self) -> int:
        return sum(getattr(self, k) for k in self.COUNTS)

    def add(self, other: "Tally") -> None:
        for k in ("streams", "commands", "outputs", *self.COUNTS):
            setattr(self, k, getattr(self, k) + getattr(other, k))
        self.examples += other.examples[:max(0, 5 - len(self.examples))]

    def note(self, what: str, text: str) -> None:
        setattr(self, what, getattr(self, what) + 1)
        if len(self.examples) < 5:
            self.examples.append(f"{what}: {text}")


def _within(value: Fraction, cap: float, symmetric: bool, decimal: bool) -> bool:
    """``value`` in ``[0, cap]`` (``[-cap, cap]``), exactly and as the float a device reads.

    A decimal on the wire is compared with the decimal the cap was written as (its shortest
    repr) and, parsed to a float, with the cap's float; a binary float with the cap's exact
    binary value."""
    exact_cap = Fraction(repr(float(cap))) if decimal else Fraction(cap)
    lo = -exact_cap if symmetric else Fraction(0)
    if not lo <= value <= exact_cap:
        return False
    f = float(value)
    return (-cap if symmetric else 0.0) <= f <= cap


def _check_outputs(tally: Tally, rig: OutputRig, limits: Any, new: list[Output],
                   latched: bool, op: Op) -> None:
    for out in new:
        tally.outputs += 1
        for name, value, symmetric in out.values:
            cap = getattr(limits, name, None)
            if cap is None or not _within(value, cap, symmetric, out.decimal):
                tally.note("cap_violations", f"{rig.name}: {out.text!r} under {limits} "
                                             f"after {op.method}{_short(op.args)}")
                break
        if latched and not out.at_rest:
            tally.note("latch_violations", f"{rig.name}: {out.text!r} while latched, after "
                                           f"{op.method}{_short(op.args)}")


def _short(args: tuple) -> str:
    from handlab.devices.errors import shown

    return "(" + ", ".join(shown(a, 40) for a in args) + ")"


def run_stream(rig: OutputRig, limits: Any, ops: Sequence[Op]) -> Tally:
    """Play ``ops`` on a freshly started ``rig`` under ``limits``; count what went wrong."""
    tally = Tally(streams=1)
    rig.start(limits)
    latched = False
    seen = len(rig.outputs())
    refused_before = len(rig.refusals())
    for op in ops:
        rig.t_s += op.dt_s
        dev = rig.device
        ok = interpretable(rig.kind, rig.n, op)
        raised = False
        try:
            if op.method == "estop":
                latched = True
                dev.commands_blocked = True
                dev.safe_state()
            elif op.method == "release":
                latched = False
                dev.commands_blocked = False
            else:
                tally.commands += 1
                getattr(dev, op.method)(*op.args)
        except DeviceError as exc:
            raised = True
            if ok:
                tally.note("valid_refused", f"{rig.name}: {op.method}{_short(op.args)}: {exc}")
        except Exception as exc:                 # what no command method may raise
            raised = True
            tally.note("foreign_exceptions", f"{rig.name}: {op.method}{_short(op.args)}: "
                                             f"{type(exc).__name__}: {exc}")
        rig.flush()
        outs = rig.outputs()
        new = outs[seen:]
        seen = len(outs)
        _check_outputs(tally, rig, limits, new, latched, op)
        if not ok and not raised:
            tally.note("garbage_accepted", f"{rig.name}: {op.method}{_short(op.args)}")
        elif not ok and (not new or not all(o.at_rest for o in new)):
            tally.note("unsafe_refusals", f"{rig.name}: {op.method}{_short(op.args)} refused "
                                          f"after sending {[o.text for o in new]}")
    refused = rig.refusals()[refused_before:]
    for text in refused:
        tally.note("device_refusals", f"{rig.name}: the device refused {text}")
    return tally
