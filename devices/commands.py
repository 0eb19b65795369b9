"""What a command value may be: the checks the role base classes apply to every command.

A role's public command method (``command_forces``, ``vibrate``, ``request``...) takes numbers.
What it is given decides one of three outcomes:

- **a real number** (``int``, ``float``, a NumPy integer or float, a ``Fraction``) is a
  command: it is clipped to the limits and quantised for the wire;
- **NaN or an infinity** is what a float controller produces when it fails: that output goes
  to its rest value (0 N, 0 rad/s, off), the other outputs of the command are sent, and no
  error is raised (the limits classes in :mod:`handlab.devices.safety` document it as "a
  non-finite command becomes 0");
- **anything else** cannot be interpreted: a boolean (``True`` is not a velocity), None, a
  string, a complex or ``Decimal`` value, a nested list, an array of another shape, a count
  of values that does not match the device, or an integer beyond the range of a float. The
  role base class first sends the command's rest value (every output of that command at 0 or
  off, through the same hook, never held back by the stop latch or the rate limit), then
  raises :class:`~handlab.devices.errors.DeviceTypeError` (wrong type) or
  :class:`~handlab.devices.errors.DeviceValueError` (wrong count, shape or size). No other
  exception leaves a command method.

:func:`command_number` and :func:`command_vector` do the checking; they raise
:class:`Uninterpretable` or :class:`WrongCount`, which the role base class turns into its own
message once the output is safe.
"""

from __future__ import annotations

import numbers
from collections.abc import Sequence

import numpy as np

from .errors import DeviceError, DeviceTypeError, DeviceValueError, shown

__all__ = ["Uninterpretable", "WrongCount", "command_number", "command_vector"]


class Uninterpretable(Exception):
    """A command value that is not a number (or not one a float can hold).

    Attributes
    ----------
    detail : str
        What is wrong, e.g. ``"entry 1 is True, not a number"``.
    error_class : type of DeviceError
        :class:`DeviceTypeError` for a wrong type, :class:`DeviceValueError` for a wrong
        shape or size.
    """

    def __init__(self, detail: str, error_class: type[DeviceError] = DeviceTypeError) -> None:
        super().__init__(detail)
        self.detail = detail
        self.error_class = error_class

    def error(self, prefix: str) -> DeviceError:
        """The device error to raise: ``"<prefix>: <detail>"``."""
        return self.error_class(f"{prefix}: {self.detail}")


class WrongCount(Exception):
    """A sequence of command values whose length does not match the device."""

    def __init__(self, count: int) -> None:
        super().__init__(count)
        self.count = count


def command_number(value: object, what: str = "the value") -> float:
    """``value`` as a float (NaN and infinities pass: the limits make them 0).

    Parameters
    ----------
    value : object
        One command value.
    what : str
        How to name it in the message (``"entry 2"``, ``"frequency_hz"``).

    Raises
    ------
    Uninterpretable
        ``value`` is not a real number (a boolean, None, a string, a complex, a Decimal, a
        list...), or is an integer or fraction too large for a float.
    """
    if type(value) is float:                 # the per-tick case: no further checks
        return value  # type: ignore[return-value]
    if isinstance(value, numbers.Real) and not isinstance(value, bool):
        try:
            return float(value)
        except (OverflowError, ValueError):
            raise Uninterpretable(f"{what} is {shown(value)}, beyond the range of a float",
                                  DeviceValueError) from None
        except TypeError:
            pass
    raise Uninterpretable(f"{what} is {shown(value)}, not a number")


def command_vector(values: object, n: int) -> list[float]:
    """The ``n`` numbers of a vector command (one per joint, finger or motor).

    A list, a tuple (any sequence but a string or bytes) or a one-dimensional NumPy array of
    ``n`` real numbers.

    Raises
    ------
    WrongCount
        A sequence of another length.
    Uninterpretable
        Not such a sequence (None, a number, a string, a mapping, an array of another shape),
        or an entry that :func:`command_number` refuses.
    """
    if type(values) is np.ndarray:
        if values.ndim != 1:
            raise Uninterpretable(f"an array of shape {values.shape} is not a flat sequence of "
                                  f"{n} numbers", DeviceValueError)
        values = values.tolist()
    elif isinstance(values, (str, bytes, bytearray)) or not isinstance(values, Sequence):
        raise Uninterpretable(f"a {type(values).__name__} is not a sequence of {n} numbers")
    if len(values) != n:
        raise WrongCount(len(values))
    if _ALL_FLOAT >= set(map(type, values)):   # the per-tick case: every entry a float
        return list(values)
    return [x if type(x) is float else command_number(x, f"entry {i}")
            for i, x in enumerate(values)]


_ALL_FLOAT = frozenset((float,))
