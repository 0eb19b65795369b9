"""Errors of the devices package.

Two kinds of problem, two branches under one root:

- an **I/O fault** (:class:`DeviceIOError`, also an :class:`OSError`): a device cannot be
  found or opened, the link drops, a reply does not come in time, the device answers
  something it should not, or a driver's library is not installed;
- a **bad argument** (:class:`DeviceValueError`, also a :class:`ValueError`, and
  :class:`DeviceTypeError`, also a :class:`TypeError`): a value passed to a device, a driver
  or a wire-format function is out of range, unknown or of the wrong type. The line and
  payload parsers (:class:`~handlab.devices.myo.MyoProtocolError`,
  :class:`~handlab.devices.smart_glove.LineError`,
  :class:`~handlab.devices.serial.lineproto.LineProtocolError`) raise subclasses of
  :class:`DeviceValueError`: the bytes they are given do not follow the format.

``except DeviceError`` catches both.
"""

from __future__ import annotations

from handlab.models.errors import HandlabError

__all__ = ["DeviceError", "DeviceIOError", "DeviceValueError", "DeviceTypeError", "shown"]


class DeviceError(HandlabError):
    """Root of the errors of :mod:`handlab.devices`; catch it to catch every device error.

    Not raised itself: a device raises :class:`DeviceIOError` for an I/O fault and
    :class:`DeviceValueError` or :class:`DeviceTypeError` for a bad argument. The message
    starts with the device's role where there is one (``"hand: ..."``).
    """


class DeviceIOError(DeviceError, OSError):
    """A device failed, went silent, or could not be reached.

    Raised when a device cannot be found or opened (no Bluetooth adapter, a serial port that
    does not exist or is busy, a missing driver library), when the link drops, when a reply
    does not come in time, and when a device answers something other than what its protocol
    says (the wrong kind of device, an unknown protocol version, a refused command).
    """


class DeviceValueError(DeviceError, ValueError):
    """A value passed to a device or driver is out of range or unknown.

    Raised for an unknown channel, command, option or safe state, a count that does not match
    the device (three forces for a two-finger glove), an integer outside its range, and bytes
    that do not follow a wire format (by the parsers' subclasses of this class).
    """


class DeviceTypeError(DeviceError, TypeError):
    """A value passed to a device or driver has the wrong type.

    Raised, e.g., for a clock that is not callable or a command that is not a sequence of
    numbers.
    """


def shown(value: object, limit: int = 80) -> str:
    """``repr(value)`` for an error message, cut to about ``limit`` characters.

    Never fails: an integer of more than 256 bits is described by its size (Python refuses to
    print one of more than 4300 digits), and an object whose ``repr`` raises by its type.

    Examples
    --------
    >>> shown(10 ** 5000)
    'an integer of 16610 bits'
    >>> shown("abc")
    "'abc'"
    """
    if isinstance(value, int) and not isinstance(value, bool) and value.bit_length() > 256:
        return f"{'a negative' if value < 0 else 'an'} integer of {value.bit_length()} bits"
    try:
        text = repr(value)
    except Exception:                   # a repr that fails (a huge int inside a list...)
        return f"a {type(value).__name__}"
    return text if len(text) <= limit else text[:limit - 3] + "..."
