"""Safety limits applied at the device boundary, and the rounding of values for the wire.

Limits come from the session script's device configuration (or the driver's defaults), never
from a protocol: a protocol can ask for anything, the device sends only what the limits allow.
Every field of a limits class is checked when the object is made: a string, a boolean, None,
NaN, infinity or an integer too large for a float is refused with a message naming the field,
the value and what was expected, and the value is stored as a plain ``float`` (counts as an
``int``).

Wire resolution
---------------
A device's wire format carries each value with a fixed resolution: the soft glove's forces in
hundredths of a newton, the vibration motor's on-time in whole milliseconds, a simulated device
a float64. :class:`WireStep` describes that resolution for one limited quantity and
:func:`quantise` brings a value onto it *toward the safe side*: toward zero (the output at
rest), never above the cap and never below the floor, exactly (integer arithmetic on the
decimal the number was written as, so ``6.09`` stays 6.09 N and is not lost to the binary
rounding of the float). Rounding to the nearest step after clipping would let a cap finer than
the format be exceeded by up to half a step; :func:`quantise` cannot.

A cap finer than its device's step (``max_finger_force_n = 6.098`` for a glove that takes
hundredths) is **rounded down to the step** when the limits are applied to the device, and the
device logs a warning naming the limit, its value, the step and the cap it enforces (6.09 N);
the device never refuses to open for it. See :meth:`handlab.devices.base.Device.wire_caps`.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import numbers
from dataclasses import dataclass
from decimal import Decimal
from fractions import Fraction

import numpy as np

from handlab.models.checks import check_int, check_nonnegative, check_positive
from handlab.models.compiled import KERNELS as _KERNELS

from .errors import DeviceValueError, shown

_clip_floats = _KERNELS.clip_floats if _KERNELS is not None else None

#: Wording of the limit checks: "max_on_s must be a positive number; got nan".
_LIMIT = "{name} must be {expected}; got {value}"


def _checked(check, name: str, value: object, expected: str) -> float:
    """``check`` (a function of :mod:`handlab.models.checks`) with the limits' wording; an integer
    too large for a float is refused like any other bad value."""
    if isinstance(value, numbers.Real) and not isinstance(value, bool):
        try:
            float(value)
        except (OverflowError, ValueError):
            raise DeviceValueError(_LIMIT.format(name=name, value=shown(value),
                                                 expected=expected)) from None
    try:
        return check(name, value, error=_LimitError, message="", expected=expected)
    except _LimitError:
        raise DeviceValueError(_LIMIT.format(name=name, value=shown(value),
                                             expected=expected)) from None


class _LimitError(Exception):
    """Raised by the checks of :mod:`handlab.models.checks` inside :func:`_checked` (reworded
    there)."""


def _positive(name: str, value: object) -> float:
    return _checked(check_positive, name, value, "a positive number")


def _nonnegative(name: str, value: object, expected: str) -> float:
    return _checked(check_nonnegative, name, value, expected)


#: Most channels or motors a limits object describes (a sanity bound, far above any device).
MAX_OUTPUTS = 256


def _count(name: str, value: object) -> int:
    try:
        return check_int(name, value, minimum=1, maximum=MAX_OUTPUTS, error=_LimitError,
                         message="")
    except _LimitError:
        raise DeviceValueError(_LIMIT.format(name=name, value=shown(value),
                                             expected=f"an integer from 1 to {MAX_OUTPUTS}")) \
            from None


def _store(limits: object, name: str, value: object) -> None:
    """Replace a field of a frozen limits object by its checked, plain value."""
    object.__setattr__(limits, name, value)


def check_interval(limits: object) -> float:
    """``min_command_interval_s``: the shortest time between two commands a device sends
    (0: no limit). A command sooner than that after the last one sent is not sent; the safe
    state is never limited. Stored as a float; returned."""
    value = _nonnegative("min_command_interval_s", getattr(limits, "min_command_interval_s"),
                         "a number of seconds >= 0")
    _store(limits, "min_command_interval_s", value)
    return value


__all__ = ["check_interval", "HandLimits", "VibrationLimits", "GloveLimits", "StimulationLimits",
           "StimulationCommand", "GripperLimits", "ProstheticHandLimits", "VibrationMotorLimits",
           "WireStep", "quantise", "quantise_steps", "exact_value", "float32_toward_zero",
           "MAX_OUTPUTS"]


# -- rounding toward the safe side ----------------------------------------------------------------

def exact_value(value: object) -> Fraction:
    """The exact number ``value`` stands for, as a :class:`~fractions.Fraction`.

    A float is read as the shortest decimal that gives it back (its ``repr``: the float of
    ``6.09`` is 6.09, not 6.0899999999999998578...), which is the number a person wrote in a
    session script or a protocol; integers, fractions and decimals are taken as they are.

    Raises
    ------
    DeviceValueError
        ``value`` is not a finite real number (booleans, NaN and infinity included).
    """
    if isinstance(value, bool) or isinstance(value, np.bool_):
        raise DeviceValueError(f"expected a finite real number; got {value!r}")
    if isinstance(value, float):                       # float64 and its numpy subclass
        if not math.isfinite(value):
            raise DeviceValueError(f"expected a finite real number; got {value!r}")
        return Fraction(float.__repr__(value))
    if isinstance(value, numbers.Integral):
        return Fraction(int(value))
    if isinstance(value, (Fraction, Decimal)):
        if isinstance(value, Decimal) and not value.is_finite():
            raise DeviceValueError(f"expected a finite real number; got {value!r}")
        return Fraction(value)
    if isinstance(value, numbers.Real):                # numpy float32, float16, ...
        return exact_value(float(value))
    raise DeviceValueError(f"expected a finite real number; got {shown(value)}")


def _as_step(step: "Decimal | str | int") -> Decimal:
    d = Decimal(step) if isinstance(step, (str, int)) and not isinstance(step, bool) else step
    if not isinstance(d, Decimal) or not d.is_finite() or d <= 0:
        raise DeviceValueError(f"a wire step must be a positive decimal such as '0.01'; got "
                               f"{step!r}")
    return d


def _decimal_parts(value: object) -> "tuple[int, int] | None":
    """``(n, e)`` with ``value == n * 10**e`` for a float (read as its shortest repr), an
    integer or a Decimal; None for another real number (a Fraction). Integer arithmetic on
    these is several times faster than :class:`Fraction` on every command."""
    if isinstance(value, float):
        if not math.isfinite(value):
            raise DeviceValueError(f"expected a finite real number; got {value!r}")
        mantissa, _, exp = float.__repr__(value).partition("e")
        whole, _, frac = mantissa.partition(".")
        return int(whole + frac), (int(exp) if exp else 0) - len(frac)
    if isinstance(value, numbers.Integral) and not isinstance(value, (bool, np.bool_)):
        return int(value), 0
    if isinstance(value, Decimal) and value.is_finite():
        sign, digits, exp = value.as_tuple()
        n = int("".join(map(str, digits)) or "0")
        return (-n if sign else n), int(exp)
    return None


@functools.lru_cache(maxsize=64)
def _step_parts(step: Decimal) -> "tuple[int, int] | None":
    return _decimal_parts(step)


@functools.lru_cache(maxsize=1024)
def _grid_bounds(high: object, low: object, step: Decimal) -> tuple[int, int]:
    """The cap rounded down and the floor rounded up, in steps (a device's caps change
    rarely: cached)."""
    num, den = _ratio_to_step(high, step)
    hi = num // den
    num, den = _ratio_to_step(low, step)
    lo = -((-num) // den)
    if lo > hi:
        raise DeviceValueError(f"no multiple of the wire step {step} lies between the floor "
                               f"{low!r} and the cap {high!r}")
    return hi, lo


def _ratio_to_step(value: object, step: Decimal) -> tuple[int, int]:
    """``value / step`` exactly, as ``(numerator, denominator > 0)``."""
    parts, sparts = _decimal_parts(value), _step_parts(step)
    if parts is None or sparts is None:
        q = exact_value(value) / Fraction(step)
        return q.numerator, q.denominator
    (n, e), (sn, sk) = parts, sparts
    if abs(e - sk) > 1000:
        raise DeviceValueError(f"{shown(value)} is out of range for a wire step of {step}")
    if e >= sk:
        return n * 10 ** (e - sk), sn
    return n, sn * 10 ** (sk - e)


def quantise_steps(value: object, step: "Decimal | str | int", *, high: object,
                   low: object = 0) -> int:
    """How many ``step``\\ s to put on the wire for ``value``: the integer ``n`` whose
    ``n * step`` is the multiple of the step nearest ``value`` on the side of zero, kept
    inside ``[low, high]``.

    Parameters
    ----------
    value : real
        The value asked for (usually already clipped to the limits), finite.
    step : Decimal, str or int
        The wire format's resolution in the unit of ``value`` (``"0.01"`` for hundredths).
    high, low : real
        The cap and the floor. ``high`` is rounded *down* to the step and ``low`` *up*, so
        ``n * step`` is never above the cap nor below the floor; ``value`` itself is rounded
        toward zero (the output at rest) and then kept between them.

    Returns
    -------
    int

    Raises
    ------
    DeviceValueError
        A value or bound that is not a finite real number, a step that is not a positive
        decimal, or ``[low, high]`` holding no multiple of the step.

    Examples
    --------
    >>> quantise_steps(6.1, "0.01", high=6.098)     # the cap wins, rounded down: 6.09
    609
    >>> quantise_steps(-2.0004, "0.001", high=3.0, low=-3.0)    # toward zero: -2.000
    -2000
    """
    d = step if type(step) is Decimal else _as_step(step)
    for bound in (high, low):        # checked before the cache, where True would pass as 1
        if isinstance(bound, (bool, np.bool_)) or not isinstance(bound, (numbers.Real, Decimal)):
            raise DeviceValueError(f"quantise: a bound must be a finite real number; got "
                                   f"{shown(bound)}")
    hi, lo = _grid_bounds(high, low, d)
    num, den = _ratio_to_step(value, d)
    n = num // den if num >= 0 else -((-num) // den)     # toward zero
    return hi if n > hi else (lo if n < lo else n)


def quantise(value: object, step: "Decimal | str | int", *, high: object,
             low: object = 0) -> Decimal:
    """``value`` on the wire grid of ``step``, toward the safe side, as an exact
    :class:`~decimal.Decimal` (``quantise_steps(...) * step``); the parameters are those of
    :func:`quantise_steps`.

    Examples
    --------
    >>> quantise(6.1, "0.01", high=6.098)
    Decimal('6.09')
    >>> quantise(0.00049, "0.001", high=1.0)       # below one millisecond: nothing
    Decimal('0.000')
    """
    d = step if type(step) is Decimal else _as_step(step)
    n = quantise_steps(value, d, high=high, low=low)
    sn, sk = _step_parts(d)                     # type: ignore[misc]
    return Decimal(f"{n * sn}E{sk}")            # exact: no context rounding from a string


def float32_toward_zero(value: float, *, high: float, low: float = 0.0) -> float:
    """The float32 nearest ``value`` on the side of zero, inside ``[low, high]`` (returned as a
    Python float). A plain ``numpy.float32(x)`` rounds to nearest and can land above a cap
    (``float32(2.9)`` is 2.9000000953...); use this where a float32 leaves for a device or a
    record that must hold to a cap.

    Raises
    ------
    DeviceValueError
        ``value``, ``high`` or ``low`` is not finite, or no float32 lies in ``[low, high]``.
    """
    for name, v in (("value", value), ("high", high), ("low", low)):
        if not isinstance(v, numbers.Real) or isinstance(v, bool) or not math.isfinite(v):
            raise DeviceValueError(f"float32_toward_zero: {name} must be a finite number; got "
                                   f"{shown(v)}")
    x = min(max(float(value), float(low)), float(high))
    with np.errstate(over="ignore"):                 # beyond float32: inf, stepped back below
        f = np.float32(x)
    zero = np.float32(0.0)
    if abs(float(f)) > abs(x):                       # rounded away from zero: one step back
        f = np.nextafter(f, zero)
    while float(f) > high:
        f = np.nextafter(f, np.float32(-np.inf))
    while float(f) < low:
        f = np.nextafter(f, np.float32(np.inf))
    if not low <= float(f) <= high:
        raise DeviceValueError(f"float32_toward_zero: no float32 lies in [{low!r}, {high!r}]")
    return float(f)


@dataclass(frozen=True)
class WireStep:
    """The resolution of one limited quantity in a driver's wire format.

    A driver lists one per limit field in its ``wire_steps`` (e.g. the soft glove's
    ``{"max_finger_force_n": WireStep("0.01", "N")}``); the role base classes bring every value
    onto it with :func:`quantise` before the driver's ``_write_*`` hook sees it.

    Parameters
    ----------
    step : Decimal or str
        Resolution in the unit of the limit (``"0.001"`` s for whole milliseconds).
    unit : str
        The unit, for messages.
    maximum : float or None
        The largest value the format can carry at all (the Myo's six 16-bit millisecond
        steps: 393.21 s), None if only the limit bounds it.
    """

    step: Decimal
    unit: str
    maximum: float | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "step", _as_step(self.step))
        if self.maximum is not None:
            object.__setattr__(self, "maximum", _positive("maximum", self.maximum))

    def cap(self, limit: float) -> float:
        """The largest value the device is sent under a cap of ``limit``: the cap (and the
        format's maximum) rounded down to the step."""
        return float(self.quantise(limit, limit))

    def quantise(self, value: object, high: float, low: float = 0.0) -> Decimal:
        """``value`` on this grid toward zero, inside ``[low, high]`` and within the format's
        maximum (see :func:`quantise`)."""
        high, low = self._bounds(high, low)
        return quantise(value, self.step, high=high, low=low)

    def count(self, value: object, high: float, low: float = 0.0) -> int:
        """:meth:`quantise` as a number of steps (see :func:`quantise_steps`)."""
        high, low = self._bounds(high, low)
        return quantise_steps(value, self.step, high=high, low=low)

    def _bounds(self, high: float, low: float) -> tuple[float, float]:
        if self.maximum is None:
            return high, low
        return min(high, self.maximum), max(low, -self.maximum)


# -- the limits of each role ----------------------------------------------------------------------

@dataclass(frozen=True)
class HandLimits:
    """Joint limits of a hand.

    Parameters
    ----------
    max_joint_velocity_rad_s : float
        Largest joint velocity reference sent (absolute value).
    min_command_interval_s : float
        See :func:`check_interval`.
    """

    max_joint_velocity_rad_s: float = 3.0
    min_command_interval_s: float = 0.0

    def __post_init__(self) -> None:
        check_interval(self)
        _store(self, "max_joint_velocity_rad_s",
               _positive("max_joint_velocity_rad_s", self.max_joint_velocity_rad_s))

    def clip_velocity(self, qdot: "np.ndarray | list[float]") -> list[float]:
        """Clip to +-max; non-finite entries (a controller fault) become 0.

        Returns plain floats: for a hand's 15 joints this is several times cheaper than
        numpy's per-call overhead, and it runs on every control tick.
        """
        v = self.max_joint_velocity_rad_s
        values = qdot.tolist() if type(qdot) is np.ndarray else qdot
        if _clip_floats is not None and type(values) is list:
            return _clip_floats(values, v)      # the same floats, compiled
        return [(-v if x < -v else (v if x > v else x)) if x - x == 0.0 else 0.0
                for x in values]


@dataclass(frozen=True)
class VibrationLimits:
    """A vibration motor may be on for at most ``max_on_s`` per command."""

    max_on_s: float = 1.0
    min_command_interval_s: float = 0.0

    def __post_init__(self) -> None:
        check_interval(self)
        _store(self, "max_on_s", _positive("max_on_s", self.max_on_s))

    def with_period(self, period_s: float) -> "VibrationLimits":
        """These limits with the on-time cap no longer than ``period_s`` (a protocol's cue
        period may only make the cap stricter); the other limits kept.

        Raises
        ------
        DeviceValueError
            ``period_s`` is not a positive number.
        """
        period = _positive("period_s", period_s)
        return dataclasses.replace(self, max_on_s=min(self.max_on_s, period))

    def clip_on_duration(self, on_s: float) -> float:
        """``on_s`` within ``[0, max_on_s]``; a non-finite or non-positive request is 0."""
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
        _store(self, "max_finger_force_n", _positive("max_finger_force_n",
                                                     self.max_finger_force_n))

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


#: The stimulator's hardware caps (paper 001): current, voltage, frequency.
_STIM_HARDWARE = (("max_current_ma", 8.0, "mA"), ("max_voltage_v", 20.0, "V"),
                  ("max_frequency_hz", 120.0, "Hz"))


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
            _store(self, name, _positive(name, getattr(self, name)))
        if self.max_duty > 1.0:
            raise DeviceValueError(f"max_duty is a fraction of the cycle (at most 1); got "
                                   f"{self.max_duty!r}")
        if any(getattr(self, name) > hw for name, hw, _ in _STIM_HARDWARE):
            raise DeviceValueError("stimulation caps may only be stricter than 8 mA, 20 V and "
                                   f"120 Hz; got {self.max_current_ma} mA, {self.max_voltage_v} "
                                   f"V, {self.max_frequency_hz} Hz")
        _store(self, "n_channels", _count("n_channels", self.n_channels))

    def clip(self, channel: int, frequency_hz: float, duty: float, current_ma: float,
             voltage_v: float) -> StimulationCommand:
        """The command the hardware may receive for this request."""
        ch = channel if isinstance(channel, int) and not isinstance(channel, bool) else -1
        off = StimulationCommand(ch, 0.0, 0.0, 0.0, 0.0)
        try:
            f, d, i, v = (float(x) for x in (frequency_hz, duty, current_ma, voltage_v))
        except (TypeError, ValueError, OverflowError):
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
        _store(self, "min_interval_s", _nonnegative("min_interval_s", self.min_interval_s,
                                                    "a number >= 0"))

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
        _store(self, "max_torque_nm", _positive("max_torque_nm", self.max_torque_nm))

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
    or an unknown motor switches the motor off. ``min_command_interval_s`` (per motor; see
    :func:`check_interval`) never holds back switching a motor off.
    """

    n_motors: int = 3
    max_frequency_hz: float = 120.0
    min_command_interval_s: float = 0.0

    def __post_init__(self) -> None:
        check_interval(self)
        _store(self, "n_motors", _count("n_motors", self.n_motors))
        _store(self, "max_frequency_hz", _positive("max_frequency_hz", self.max_frequency_hz))

    def clip(self, motor: int, frequency_hz: float) -> float:
        """The frequency (Hz) motor ``motor`` may be driven at; 0 is off."""
        if isinstance(motor, bool) or not isinstance(motor, int) or not 0 <= motor < self.n_motors:
            return 0.0
        try:
            f = float(frequency_hz)
        except (TypeError, ValueError, OverflowError):
            return 0.0
        if not math.isfinite(f) or f <= 0.0:
            return 0.0
        return min(f, self.max_frequency_hz)
