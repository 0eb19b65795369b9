"""Serial device drivers: handlab's line protocol (``PROTOCOLS.md`` here), one transport, one
driver per device, and emulators of the devices for tests and rehearsal.

``DRIVERS`` maps the driver names of session scripts to their classes; every constructor
takes the port (a device path or a pyserial URL) first, then keyword arguments only.
"""

from __future__ import annotations

from .device import SerialDevice
from .hand import SerialHand
from .lineproto import LineProtocolError
from .prosthetic_hand import SerialProstheticHand
from .smart_glove import SerialSmartGlove
from .soft_glove import SerialSoftGlove
from .stimulator import SerialStimulator
from .transport import DeviceIdentity, LineTransport
from .vibro_motor import SerialVibrationMotor

__all__ = ["DRIVERS", "LineTransport", "DeviceIdentity", "LineProtocolError", "SerialDevice",
           "SerialSoftGlove", "SerialSmartGlove", "SerialStimulator", "SerialVibrationMotor",
           "SerialHand", "SerialProstheticHand"]

#: session-script driver name -> driver class
DRIVERS: dict[str, type[SerialDevice]] = {
    "soft-glove": SerialSoftGlove,
    "smart-glove": SerialSmartGlove,
    "stimulator": SerialStimulator,
    "vibro-motor": SerialVibrationMotor,
    "serial-hand": SerialHand,
    "hitdlr-hand": SerialProstheticHand,
}
