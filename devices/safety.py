"""Safety limits applied at the device boundary.

Limits come from the session script's device configuration (or the driver's defaults), never
from a protocol: a protocol can ask for anything, the device sends only what the limits allow.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from handlab.models.checks import check_int, check_nonnegative, check_positive

from .errors import DeviceValueError

#: Wording of the limit checks: "max_on_s must be a positive number; got nan".
_LIMIT = "{name} must be {expected}; got {value!r}"


def _positive(name: str, value: object) -> None:
    check_positive(name, value, error=DeviceValueError, message=_LIMIT,
                   expected="a positive number")


def _count(name: str, value: object) -> None:
    check_int(name, value, minimum=1, error=DeviceValueError, message=_LIMIT,
              expected="a positive integer")


def check_interval(limits: object) -> None:
    """``min_command_interval_s``: the shortest time between two commands a device sends
    (0: no limit). A command sooner than that after the last one sent is not sent; the safe
    state is never limited."""
    check_nonnegative("min_command_interval_s", getattr(limits, "min_command_interval_s"),
                      error=DeviceValueError, message=_LIMIT,
                      expected="a number of seconds >= 0")


__all__ = ["check_interval", "HandLimits", "VibrationLimits", "GloveLimits", "StimulationLimits", "StimulationCommand",
           "GripperLimits", "ProstheticHandLimits", "VibrationMotorLimits"]


@dataclass(frozen=True)
class HandLimits:
    """Joint limits of a hand.

    Parameters
    ----------
    max_joint_velocity_rad_s : float
        Largest joint velocity reference sent (absolute value).
    """

    max_joint_velocity_rad_s: float = 3.0
    min_command_interval_s: float = 0.0

    def __post_init__(self) -> None:
        check_interval(self)
        _positive("max_joint_velocity_rad_s", self.max_joint_velocity_rad_s)

    def clip_velocity(self, qdot: "np.ndarray | list[float]") -> list[float]:
        """Clip to +-max; non-finite entries (a controller fault) become 0.

        Returns plain floats: for a hand's 15 joints this is several times cheaper than
        numpy's per-call overhead, and it runs on every control tick.
        """
        v = self.max_joint_velocity_rad_s
        values = qdot.tolist() if type(qdot) is np.ndarray else qdot
        return [(-v if x < -v else (v if x > v else x)) if x - x == 0.0 else 0.0
                for x in values]


@dataclass(frozen=True)
class VibrationLimits:
    """A vibration motor may be on for at most ``max_on_s`` per command."""

    max_on_s: float = 1.0
    min_command_interval_s: float = 0.0

    def __post_init__(self) -> None:
        check_interval(self)
        _positive("max_on_s", self.max_on_s)

    def with_period(self, period_s: float) -> "VibrationLimits":
        """These limits with the on-time cap no longer than ``period_s`` (a protocol's cue
        period may only make the cap stricter); the other limits kept."""
        return dataclasses.replace(self, max_on_s=min(self.max_on_s, float(period_s)))

    def clip_on_duration(self, on_s: float) -> float:
        on = float(on_s)
        if not math.isfinite(on) or on <= 0:
            return 0.0
        return min(on, self.max_on_s)


@dataclass(frozen=True)
class GloveLimits:
    """A glove finger may be commanded at most ``max_finger_force_n``; never a pull."""

    max_finger_force_n: float = 10.0
    min_command_interval_s: float = 0.0

    def __post_init__(self) -> None:
        check_interval(self)
        _positive("max_finger_force_n", self.max_finger_force_n)

    def clip_forces(self, forces_n: "list[float]") -> list[float]:
        """Each finger to [0, max]; a non-finite command (a controller fault) becomes 0."""
        v = self.max_finger_force_n
        return [(0.0 if f < 0.0 else (v if f > v else f)) if f - f == 0.0 else 0.0
                for f in (float(x) for x in forces_n)]


@dataclass(frozen=True)
class StimulationCommand:
    """What an electrotactile channel is actually driven with (0 frequency: off)."""

    channel: int
    frequency_hz: float
    duty: float
    current_ma: float
    voltage_v: float


@dataclass(frozen=True)
class StimulationLimits:
    """Caps of an electrotactile stimulator (paper 001: 8 mA, +-20 V, 120 Hz, grades 1..6).

    Every request is brought inside the caps: frequency, current and voltage clipped, the duty
    cycle to [0, max_duty]; a non-finite value or an unknown channel switches the channel off.
    The caps can be made stricter per device, never looser than the hardware's.
    """

    n_channels: int = 3
    max_current_ma: float = 8.0
    max_voltage_v: float = 20.0
    max_frequency_hz: float = 120.0
    max_duty: float = 0.3
    min_command_interval_s: float = 0.0

    def __post_init__(self) -> None:
        check_interval(self)
        for name in ("max_current_ma", "max_voltage_v", "max_frequency_hz", "max_duty"):
            _positive(name, getattr(self, name))
        if self.max_duty > 1.0:
            raise DeviceValueError(f"max_duty is a fraction of the cycle (at most 1); got "
                                   f"{self.max_duty!r}")
        if self.max_current_ma > 8.0 or self.max_voltage_v > 20.0 or self.max_frequency_hz > 120.0:
            raise DeviceValueError("stimulation caps may only be stricter than 8 mA, 20 V and "
                                   f"120 Hz; got {self.max_current_ma} mA, {self.max_voltage_v} "
                                   f"V, {self.max_frequency_hz} Hz")
        _count("n_channels", self.n_channels)

    def clip(self, channel: int, frequency_hz: float, duty: float, current_ma: float,
             voltage_v: float) -> StimulationCommand:
        """The command the hardware may receive for this request."""
        ch = channel if isinstance(channel, int) and not isinstance(channel, bool) else -1
        off = StimulationCommand(ch, 0.0, 0.0, 0.0, 0.0)
        try:
            f, d, i, v = (float(x) for x in (frequency_hz, duty, current_ma, voltage_v))
        except (TypeError, ValueError):
            return off
        if not 0 <= ch < self.n_channels or not all(math.isfinite(x) for x in (f, d, i, v)):
            return off

        def box(x: float, hi: float) -> float:
            return 0.0 if x < 0.0 else (hi if x > hi else x)

        f, d = box(f, self.max_frequency_hz), box(d, self.max_duty)
        if f == 0.0 or d == 0.0:
            return off
        return StimulationCommand(ch, f, d, box(i, self.max_current_ma),
                                  box(abs(v), self.max_voltage_v))


@dataclass(frozen=True)
class GripperLimits:
    """A robot gripper takes at most one command per ``min_interval_s``.

    A command that comes sooner after the last one sent is not sent (a classifier flickering
    between gestures must not make the gripper chatter open and shut). The safe state is not
    rate-limited.
    """

    min_interval_s: float = 0.5

    def __post_init__(self) -> None:
        check_nonnegative("min_interval_s", self.min_interval_s, error=DeviceValueError,
                          message=_LIMIT, expected="a number >= 0")

    def allows(self, t_s: float, last_sent_s: float | None) -> bool:
        """Whether a command at ``t_s`` may be sent after one sent at ``last_sent_s``."""
        return last_sent_s is None or t_s - last_sent_s >= self.min_interval_s - 1e-9


@dataclass(frozen=True)
class ProstheticHandLimits:
    """Per-motor cap of a prosthetic hand's closing force (HIT/DLR Prosthetic Hand II).

    The closing force of each motor is commanded, and measured by its base-joint torque
    sensor, in the unit of the paper's Table 1 (printed as N m). The cap (1.2, not stated in
    the paper: above the open top band of grade 6, > 0.85) is hard: every command is clipped
    to ``[0, max_torque_nm]`` and a non-finite value (a controller fault) becomes 0.
    """

    max_torque_nm: float = 1.2
    min_command_interval_s: float = 0.0

    def __post_init__(self) -> None:
        check_interval(self)
        _positive("max_torque_nm", self.max_torque_nm)

    def clip_torques(self, torques_nm: "list[float]") -> list[float]:
        """Each motor to [0, max]; a non-finite command becomes 0."""
        v = self.max_torque_nm
        return [(0.0 if f < 0.0 else (v if f > v else f)) if f - f == 0.0 else 0.0
                for f in (float(x) for x in torques_nm)]


@dataclass(frozen=True)
class VibrationMotorLimits:
    """Caps of an array of vibration motors driven at a pulse frequency each (paper 001's
    vibrotactile condition codes the stimulation grades as vibration frequencies).

    A request above ``max_frequency_hz`` is clipped to it; a negative or non-finite request
    or an unknown motor switches the motor off.
    """

    n_motors: int = 3
    max_frequency_hz: float = 120.0

    def __post_init__(self) -> None:
        _count("n_motors", self.n_motors)
        _positive("max_frequency_hz", self.max_frequency_hz)

    def clip(self, motor: int, frequency_hz: float) -> float:
        """The frequency (Hz) motor ``motor`` may be driven at; 0 is off."""
        if isinstance(motor, bool) or not isinstance(motor, int) or not 0 <= motor < self.n_motors:
            return 0.0
        try:
            f = float(frequency_hz)
        except (TypeError, ValueError):
            return 0.0
        if not math.isfinite(f) or f <= 0.0:
            return 0.0
        return min(f, self.max_frequency_hz)
