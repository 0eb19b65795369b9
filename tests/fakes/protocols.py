"""Protocol texts for driver tests: a prompted recording of input roles on the armband world.

:func:`recording_protocol` gives the same protocol (a display, a MAV signal chain for ``emg``,
an NMF decoder and one block of one short screen-guided calibration that fits nothing) around
the input roles a test declares.
"""

from __future__ import annotations

__all__ = ["recording_protocol"]

_HEADER = """
[protocol]
id = "{id}"
title = "{title}"
version = "1"
control_rate_hz = 50

[simulation]
world = "armband"

"""

_TAIL = """
[roles.screen]
kind = "display"

[signal.emg]
steps = [{ kind = "mav", window_samples = 40 }]

[decoders.nmf]
kind = "supervised-nmf"

[[blocks]]
id = "recording"
repetitions = 1
[[blocks.trials]]
kind = "screen-guided-calibration"
repetitions = 1
ramp_s = 0.25
hold_s = 0.5
rest_s = 0.25
fit = false
"""


def recording_protocol(protocol_id: str, title: str, roles: str) -> str:
    """The recording protocol ``protocol_id`` with the TOML tables ``roles`` (``[roles.emg]``
    and any other input role)."""
    return _HEADER.format(id=protocol_id, title=title) + roles.strip("\n") + "\n" + _TAIL
