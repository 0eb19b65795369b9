"""Instruction frames of the HIT/DLR Prosthetic Hand II (paper 001, Table 5).

The hand's DSP accepts these frames from the voice-control board over Bluetooth; a serial or
Bluetooth driver of the hand sends them as bytes. They are defined here once, as the paper
prints them (hexadecimal text).
"""

from __future__ import annotations

from .errors import DeviceValueError

__all__ = ["FRAME_GRASP", "FRAME_UNCLENCH", "FRAME_PINCH", "INSTRUCTION_FRAMES", "frame_bytes"]

FRAME_GRASP = "F700AA11AA11"
FRAME_UNCLENCH = "F700AD41AD41"
FRAME_PINCH = "F700AC31AC31"

#: Instruction name -> frame (hexadecimal text), in the order of Table 5.
INSTRUCTION_FRAMES: dict[str, str] = {
    "grasp": FRAME_GRASP,
    "unclench": FRAME_UNCLENCH,
    "pinch": FRAME_PINCH,
}


def frame_bytes(instruction: str) -> bytes:
    """The bytes of the named instruction frame (6 bytes).

    Raises
    ------
    DeviceValueError
        ``instruction`` is not one of ``grasp``, ``unclench``, ``pinch``.
    """
    try:
        return bytes.fromhex(INSTRUCTION_FRAMES[instruction])
    except (KeyError, TypeError):
        raise DeviceValueError(f"unknown instruction {instruction!r}; expected one of "
                               f"{', '.join(INSTRUCTION_FRAMES)}") from None
