"""The streaming signal chain of an input role (``[signal.<role>]``)."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Annotated, Literal, Union

from pydantic import Field, model_validator

from ..bounds import MAX_ITEMS
from .base import FilterOrder, Frozen, PositiveFloat, RateHz, SampleCount, Seconds

__all__ = ["NotchStep", "HighpassStep", "LowpassStep", "BandpassStep", "RmsStep", "MavStep",
           "SignalStep", "SignalSpec"]


class NotchStep(Frozen):
    kind: Literal["notch"]
    freq_hz: RateHz
    quality: PositiveFloat = 30.0


class HighpassStep(Frozen):
    kind: Literal["highpass"]
    cutoff_hz: RateHz
    order: FilterOrder = 4


class LowpassStep(Frozen):
    kind: Literal["lowpass"]
    cutoff_hz: RateHz
    order: FilterOrder = 4


class BandpassStep(Frozen):
    kind: Literal["bandpass"]
    low_hz: RateHz
    high_hz: RateHz
    order: FilterOrder = 4

    @model_validator(mode="after")
    def _ordered(self) -> "BandpassStep":
        if self.low_hz >= self.high_hz:
            raise ValueError(f"low_hz ({self.low_hz}) must be below high_hz ({self.high_hz})")
        return self


class RmsStep(Frozen):
    kind: Literal["rms"]
    window_s: Seconds


class MavStep(Frozen):
    kind: Literal["mav"]
    window_s: Seconds | None = None
    window_samples: SampleCount | None = None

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

    steps: list[SignalStep] = Field(min_length=1, max_length=MAX_ITEMS)

    def problems(self, key: str, role: str, rate_hz: float) -> Iterator[str]:
        """What the steps at key path ``key`` get wrong about the sampling rate of ``role``:
        every frequency below half the rate (the Nyquist frequency), every window at least
        one sample (``round(window_s * rate_hz)``, as :mod:`handlab.models.signal` counts)."""
        nyquist = rate_hz / 2.0
        for i, step in enumerate(self.steps):
            where = f"{key}.steps[{i}]"
            for name in ("freq_hz", "cutoff_hz", "low_hz", "high_hz"):
                value = getattr(step, name, None)
                if value is not None and not value < nyquist:
                    yield (f"{where}.{name}: {value:g} Hz is not below half the sampling rate "
                           f"of role '{role}' ({rate_hz:g} Hz / 2 = {nyquist:g} Hz)")
            window_s = getattr(step, "window_s", None)
            if window_s is not None and round(window_s * rate_hz) < 1:
                yield (f"{where}.window_s: {window_s:g} s is 0 samples at the {rate_hz:g} Hz "
                       f"of role '{role}'; expected at least 1 sample (window_s > "
                       f"{0.5 / rate_hz:g})")

