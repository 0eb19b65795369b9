"""Real drivers for a session's bindings.

:class:`DriverFactory` turns each ``[devices]`` binding into the role device the protocol asks
for. The roles of one Myo armband (EMG, IMU and its vibration motor) share a single
connection: bindings naming the same armband (``address`` or ``name``) get role views of one
:class:`handlab.devices.myo_ble.MyoArmband`. Likewise the EMG and IMU roles of one BrainFlow
board (same ``board``, ``serial_port`` and ``mac_address``) share one BrainFlow session
(:class:`handlab.devices.brainflow_board.BrainflowBoard`); an ``lsl`` binding is an inlet of
its own (:mod:`handlab.devices.lsl`); a ``browser`` binding is the subject's screen served as a
page (:mod:`handlab.devices.browser`).

The safety limits of a binding are built here from the session script (never from the
protocol) and handed to the driver, whose base class applies them to every command.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from handlab.devices.base import Device
from handlab.devices.errors import DeviceValueError

__all__ = ["DriverFactory", "BLE_BACKENDS"]

#: bleak backends for the Myo driver: ``{"client": cls, "scanner": cls}``. Empty means the
#: platform's own (BlueZ, CoreBluetooth, WinRT); the test suite installs a simulated armband.
BLE_BACKENDS: dict[str, type] = {}


class DriverFactory:
    """Builds the real devices of one session, sharing connections where the hardware does."""

    def __init__(self, clock: Callable[[], float], *, grades: "tuple | None" = None) -> None:
        self.clock = clock
        #: the protocol's stimulation grade table for drivers that code grades (None: the
        #: driver's default, Table 1 of paper 001)
        self.grades = grades
        self._armbands: dict[tuple[str | None, str | None], Any] = {}
        self._boards: dict[tuple[str, str | None, str | None], Any] = {}

    def build(self, role: str, spec: Any, binding: Any, limits: Any) -> Device:
        """The device for ``role`` (protocol role ``spec``) bound by ``binding``."""
        if binding.driver == "myo":
            return self._myo_role(role, spec, binding, limits)
        if binding.driver == "lsl":
            return _lsl_role(role, spec, binding, self.clock)
        if binding.driver == "brainflow":
            return self._brainflow_role(role, spec, binding)
        if binding.driver == "browser":
            from handlab.devices.browser import BrowserDisplay

            return BrowserDisplay(role, self.clock, shows=list(spec.shows), host=binding.host,
                                  port=binding.port, ack_timeout_s=binding.ack_timeout_s)
        return _serial_device(role, spec, binding, limits, self.clock, grades=self.grades)

    def _myo_role(self, role: str, spec: Any, binding: Any, limits: Any) -> Device:
        from handlab.devices.myo_ble import MyoArmband

        key = (binding.address, binding.name)
        arm = self._armbands.get(key)
        if arm is None:
            arm = MyoArmband(self.clock, name=binding.name, address=binding.address,
                             role=f"myo:{binding.address or binding.name or 'any'}",
                             emg_mode=binding.emg_mode, scan_timeout_s=binding.scan_timeout_s,
                             connect_timeout_s=binding.connect_timeout_s,
                             client_backend=BLE_BACKENDS.get("client"),
                             scanner_backend=BLE_BACKENDS.get("scanner"))
            self._armbands[key] = arm
        if spec.kind == "emg":
            view = arm.emg
            if spec.channels != 8 or spec.rate_hz != 200:
                raise DeviceValueError(f"devices.{role}: the Myo streams 8 EMG channels at 200 "
                                       f"Hz; protocol role '{role}' asks for {spec.channels} "
                                       f"channels at {spec.rate_hz:g} Hz")
        elif spec.kind == "imu":
            view = arm.imu
        else:
            from handlab.devices.safety import VibrationLimits

            view = arm.vibration
            view.limits = (limits or VibrationLimits()).with_period(spec.period_s)
        view.role = role
        return view


    def _brainflow_role(self, role: str, spec: Any, binding: Any) -> Device:
        """A role view of the BrainFlow board the binding names (one session per board and
        port, shared by its EMG and IMU roles)."""
        from handlab.devices.brainflow_board import BrainflowBoard

        key = (binding.board, binding.serial_port, binding.mac_address)
        board = self._boards.get(key)
        if board is None:
            board = BrainflowBoard(self.clock, binding.board, serial_port=binding.serial_port,
                                   mac_address=binding.mac_address,
                                   role=f"brainflow:{binding.board}")
            self._boards[key] = board
        if spec.kind == "emg":
            labels = spec.channel_labels or [f"ch{i}" for i in range(spec.channels)]
            return board.emg_role(role, labels, spec.rate_hz, spec.units,
                                  select=binding.channels)
        if binding.channels is not None:
            raise DeviceValueError(f"devices.{role}.channels: an IMU role takes its channels "
                                   f"from the protocol ({list(spec.channels)}); remove channels")
        return board.imu_role(role, list(spec.channels), spec.rate_hz)


def _lsl_role(role: str, spec: Any, binding: Any, clock: Callable[[], float]) -> Device:
    """An LSL inlet for an input role, the stream named by the binding."""
    from handlab.devices.lsl import LslEmg, LslImu, LslSmartGlove

    kw: dict[str, Any] = {"name": binding.name, "type": binding.type,
                          "source_id": binding.source_id, "timeout_s": binding.timeout_s,
                          "select": binding.channels}
    if spec.kind == "emg":
        labels = spec.channel_labels or [f"ch{i}" for i in range(spec.channels)]
        return LslEmg(role, clock, labels, spec.rate_hz, spec.units, **kw)
    if spec.kind == "imu":
        return LslImu(role, clock, list(spec.channels), spec.rate_hz, **kw)
    return LslSmartGlove(role, clock, spec.rate_hz, **kw)


def _serial_device(role: str, spec: Any, binding: Any, limits: Any,
                   clock: Callable[[], float], grades: "tuple | None" = None) -> Device:
    """A serial driver of :mod:`handlab.devices.serial` for ``role``, configured from the protocol's
    role (channels, fingers, rates) and the binding (port, link, limits, safe state)."""
    from handlab.devices.safety import VibrationLimits
    from handlab.devices.serial import DRIVERS

    cls = DRIVERS[binding.driver]
    kw: dict[str, Any] = {"role": role, "clock": clock, "baudrate": binding.baudrate,
                          "reply_timeout_s": binding.timeout_s}
    kind = spec.kind
    if limits is not None:
        kw["limits"] = limits
    if kind == "glove":
        kw["fingers"] = list(spec.fingers)
    elif kind == "smart-glove":
        kw["rate_hz"] = spec.rate_hz
    elif kind == "stimulator":
        kw.update(channels=list(spec.channels), current_ma=spec.current_ma,
                  voltage_v=spec.voltage_v)
        if grades is not None:
            kw["grades"] = grades
    elif kind == "vibrotactile":
        # the protocol's cue period may only make the on-time cap stricter
        kw["limits"] = (limits or VibrationLimits()).with_period(spec.period_s)
    elif kind == "hand":
        kw["n_joints"] = len(spec.fingers) * spec.joints_per_finger
        if spec.force_sensors:
            axes = ("x", "y", "z") if spec.force_axes == 3 else ("z",)
            kw["force_channels"] = [f"{f}_{a}" for f in spec.force_sensors for a in axes]
    elif kind == "prosthetic-hand":
        kw["motors"] = list(spec.motors)
    if kind in ("hand", "prosthetic-hand"):
        kw["safe"] = binding.safe or "hold"
    return cls(binding.port, **kw)
