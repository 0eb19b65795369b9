"""The streaming signal chain of an input role (``[signal.<role>]``)."""

from __future__ import annotations

from typing import Annotated, Literal, Union

from pydantic import Field, model_validator

from .base import Frozen, PositiveFloat, PositiveInt

__all__ = ["NotchStep", "HighpassStep", "LowpassStep", "BandpassStep", "RmsStep", "MavStep",
           "SignalStep", "SignalSpec"]


class NotchStep(Frozen):
    kind: Literal["notch"]
    freq_hz: PositiveFloat
    quality: PositiveFloat = 30.0


class HighpassStep(Frozen):
    kind: Literal["highpass"]
    cutoff_hz: PositiveFloat
    order: PositiveInt = 4


class LowpassStep(Frozen):
    kind: Literal["lowpass"]
    cutoff_hz: PositiveFloat
    order: PositiveInt = 4


class BandpassStep(Frozen):
    kind: Literal["bandpass"]
    low_hz: PositiveFloat
    high_hz: PositiveFloat
    order: PositiveInt = 4

    @model_validator(mode="after")
    def _ordered(self) -> "BandpassStep":
        if self.low_hz >= self.high_hz:
            raise ValueError(f"low_hz ({self.low_hz}) must be below high_hz ({self.high_hz})")
        return self


class RmsStep(Frozen):
    kind: Literal["rms"]
    window_s: PositiveFloat


class MavStep(Frozen):
    kind: Literal["mav"]
    window_s: PositiveFloat | None = None
    window_samples: PositiveInt | None = None

    @model_validator(mode="after")
    def _one_window(self) -> "MavStep":
        if (self.window_s is None) == (self.window_samples is None):
            raise ValueError("give exactly one of window_s and window_samples")
        return self


SignalStep = Annotated[
    Union[NotchStep, HighpassStep, LowpassStep, BandpassStep, RmsStep, MavStep],
    Field(discriminator="kind"),
]


class SignalSpec(Frozen):
    """The streaming chain applied to one input role."""

    steps: list[SignalStep] = Field(min_length=1)

