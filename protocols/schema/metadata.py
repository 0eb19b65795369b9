"""Recording metadata of a protocol's input roles: what another lab needs to read the data.

An input role may carry a ``recording`` table describing its channels in physical terms::

    [roles.emg.recording]            # a Myo armband: 8 dry electrodes, raw int8 counts
    units = "V"                      # the physical unit of the exported values
    gain = 1.0e-5                    # volts per stored count (stored units "int8")
    gain_source = "assumed: the Myo documentation gives no volts per count"
    electrode_type = "dry"
    electrode_material = "stainless steel"
    placement_scheme = "Other"
    placement_description = "8 bipolar pairs evenly spaced around the proximal forearm"
    target_muscles = ["forearm flexors", ...]   # one per channel
    reference = "bipolar"
    ground = "n/a"
    power_line_hz = 50
    hardware_filters = { highpass_hz = 20.0, notch_hz = 50.0 }

    [roles.imu.recording]            # any other input role: units and types per channel
    channel_units = { qw = "1", ax = "g", gx = "deg/s" }
    channel_types = { qw = "ORNT", ax = "ACCEL", gx = "GYRO" }

:class:`EmgRecording` is the table of an ``emg`` role, :class:`SensorRecording` that of the
other input roles (IMU, hand force sensors, glove FSRs, a smart glove's flex sensors). Both are
optional: a protocol without them still runs; an export then states what is missing.
"""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import Field, model_validator

from ..bounds import MAX_ITEMS
from .base import Frozen, PositiveFloat, RateHz

__all__ = ["HardwareFilters", "EmgRecording", "SensorRecording", "EMG_UNITS", "UNIT_SCALE_TO_V"]

#: Physical units an EMG role may be exported in, and their size in volts.
UNIT_SCALE_TO_V = {"V": 1.0, "mV": 1e-3, "uV": 1e-6}
EMG_UNITS = tuple(UNIT_SCALE_TO_V)

_Text = Annotated[str, Field(min_length=1, max_length=500)]
_Label = Annotated[str, Field(min_length=1, max_length=64)]
_Unit = Annotated[str, Field(min_length=1, max_length=16, pattern=r"^[^\t\n\r]+$")]


class HardwareFilters(Frozen):
    """Filters the amplifier applies before the signal is digitised (Hz)."""

    highpass_hz: RateHz | None = None
    lowpass_hz: RateHz | None = None
    notch_hz: RateHz | None = None
    description: str = ""

    @model_validator(mode="after")
    def _band(self) -> "HardwareFilters":
        if (self.highpass_hz is not None and self.lowpass_hz is not None
                and self.highpass_hz >= self.lowpass_hz):
            raise ValueError(f"highpass_hz {self.highpass_hz:g} must be below lowpass_hz "
                             f"{self.lowpass_hz:g}")
        return self

    def as_bids(self) -> dict[str, dict[str, float]] | str:
        """The BIDS ``HardwareFilters`` object, or ``"n/a"`` when no filter is given."""
        out: dict[str, dict[str, float]] = {}
        if self.highpass_hz is not None:
            out["HighpassFilter"] = {"CutoffFrequency": self.highpass_hz}
        if self.lowpass_hz is not None:
            out["LowpassFilter"] = {"CutoffFrequency": self.lowpass_hz}
        if self.notch_hz is not None:
            out["NotchFilter"] = {"CutoffFrequency": self.notch_hz}
        return out or "n/a"


class EmgRecording(Frozen):
    """``[roles.<emg role>.recording]``: electrodes, amplifier and units of an EMG role.

    ``gain`` converts a stored value to ``units``: it is required when the role stores raw
    counts (``units = "int8"``) or normalised values, and must be left out when the role stores
    volts (the export then only rescales to ``units``). ``gain_source`` says where the figure
    comes from (a data sheet, a paper, or "assumed: ..."). ``target_muscles`` has one entry per
    channel.
    """

    units: Literal["V", "mV", "uV"] = "V"
    gain: PositiveFloat | None = None
    gain_source: str = ""
    electrode_type: _Text
    electrode_material: str = ""
    electrode_manufacturer: str = ""
    placement_scheme: Literal["Measured", "ChannelSpecific", "Other"] = "Other"
    placement_description: _Text
    target_muscles: list[_Label] | None = Field(default=None, max_length=MAX_ITEMS)
    reference: _Text
    ground: str = "n/a"
    interelectrode_distance_mm: PositiveFloat | None = None
    amplifier: str = ""
    skin_preparation: str = ""
    power_line_hz: Literal[50, 60]
    hardware_filters: HardwareFilters = Field(default_factory=HardwareFilters)


class SensorRecording(Frozen):
    """``[roles.<input role>.recording]`` of a non-EMG input: per channel label (of any stream
    the role records), its physical unit (``"g"``, ``"deg/s"``, ``"1"`` for a unit quaternion
    component, ``"N"``), its type (BIDS channel types such as ``ACCEL``, ``GYRO``, ``ORNT``,
    ``MISC``) and a description; ``manufacturer``/``sensor`` describe the transducer."""

    channel_units: dict[_Label, _Unit] = Field(default_factory=dict, max_length=MAX_ITEMS)
    channel_types: dict[_Label, Annotated[str, Field(pattern=r"^[A-Z][A-Z0-9]*$")]] = Field(
        default_factory=dict, max_length=MAX_ITEMS)
    channel_descriptions: dict[_Label, _Text] = Field(default_factory=dict, max_length=MAX_ITEMS)
    sensor: str = ""

    @model_validator(mode="after")
    def _described(self) -> "SensorRecording":
        extra = sorted(set(self.channel_types) - set(self.channel_units))
        if extra:
            raise ValueError(f"channel_types names channels {extra} that channel_units does not "
                             "give a unit; expected a unit for every typed channel")
        return self
