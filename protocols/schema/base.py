"""Types and the base model shared by every part of the protocol schema."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Annotated, Any, Literal

from pydantic import AfterValidator, BaseModel, BeforeValidator, ConfigDict, Field

from ..bounds import (MAX_CHANNELS, MAX_CONTROL_RATE_HZ, MAX_DURATION_S, MAX_FILTER_ORDER,
                      MAX_ITEMS, MAX_RATE_HZ, MAX_REPETITIONS, MAX_SAMPLES, MAX_UNITS,
                      MIN_CONTROL_RATE_HZ, MIN_RATE_HZ)

__all__ = ["Frozen", "at_least", "PositiveFloat", "NonNegativeFloat", "PositiveInt", "Seconds",
           "NonNegativeSeconds", "RateHz", "ControlRateHz", "Repetitions", "Count", "Channels",
           "ChannelIndex", "FilterOrder", "ModelSize", "SampleCount", "Slug", "FINGERS",
           "Finger", "Pair", "Section", "role_problems"]



def at_least(minimum: float, unit: str, reason: str) -> AfterValidator:
    """A lowest value above a ``gt=0`` bound, refused with its ``reason``: 0 and negative
    numbers keep the plain "greater than 0" message, a positive value below ``minimum`` says
    why it is too small. The validator's function carries ``minimum``."""

    def check(value: float) -> float:
        if value < minimum:
            raise ValueError(f"expected at least {minimum:g} {unit} ({reason})")
        return value

    check.minimum = minimum  # type: ignore[attr-defined]
    return AfterValidator(check)


# Numbers are finite everywhere (see Frozen); the bounds are those of handlab.protocols.bounds.
PositiveFloat = Annotated[float, Field(gt=0)]
NonNegativeFloat = Annotated[float, Field(ge=0)]
#: A positive integer with no upper bound of its own; fields use one of the bounded kinds below.
PositiveInt = Annotated[int, Field(gt=0)]
#: A duration above 0, at most ``MAX_DURATION_S`` (6 h).
Seconds = Annotated[float, Field(gt=0, le=MAX_DURATION_S)]
#: A duration of 0 or more, at most ``MAX_DURATION_S``.
NonNegativeSeconds = Annotated[float, Field(ge=0, le=MAX_DURATION_S)]
#: A sampling rate or a filter frequency, ``MIN_RATE_HZ`` (0.001 Hz) to ``MAX_RATE_HZ``
#: (100 kHz).
RateHz = Annotated[float, Field(gt=0, le=MAX_RATE_HZ),
                   at_least(MIN_RATE_HZ, "Hz", "one sample in 1000 s; is it a period?")]
#: The control loop's rate, ``MIN_CONTROL_RATE_HZ`` (1 Hz) to ``MAX_CONTROL_RATE_HZ`` (10 kHz).
ControlRateHz = Annotated[float, Field(gt=0, le=MAX_CONTROL_RATE_HZ),
                          at_least(MIN_CONTROL_RATE_HZ, "Hz", "a control loop ticks at least "
                                   "once a second")]
#: Repetitions of a block or a recording, 1 to ``MAX_REPETITIONS``.
Repetitions = Annotated[int, Field(gt=0, le=MAX_REPETITIONS)]
#: A count of things a person lists or numbers (targets, motors, joints, groups), 1 to
#: ``MAX_ITEMS``.
Count = Annotated[int, Field(gt=0, le=MAX_ITEMS)]
#: Channels of an input role, 1 to ``MAX_CHANNELS``.
Channels = Annotated[int, Field(gt=0, le=MAX_CHANNELS)]
#: A channel number, 0 to ``MAX_CHANNELS - 1``.
ChannelIndex = Annotated[int, Field(ge=0, lt=MAX_CHANNELS)]
#: Order of a filter, 1 to ``MAX_FILTER_ORDER``.
FilterOrder = Annotated[int, Field(gt=0, le=MAX_FILTER_ORDER)]
#: Units of a model (synergies, neurons, centres), 1 to ``MAX_UNITS``.
ModelSize = Annotated[int, Field(gt=0, le=MAX_UNITS)]
#: A number of samples, 1 to ``MAX_SAMPLES``.
SampleCount = Annotated[int, Field(gt=0, le=MAX_SAMPLES)]
Slug = Annotated[str, Field(pattern=r"^[a-z0-9][a-z0-9_\-]*$", max_length=64)]
FINGERS = ("thumb", "index", "middle", "ring", "little")
Finger = Literal["thumb", "index", "middle", "ring", "little"]


def _as_tuple(value: Any) -> Any:
    """A TOML array given for a fixed-length pair becomes a tuple (its items stay strict)."""
    return tuple(value) if isinstance(value, list) else value


#: Two numbers written as a TOML array, e.g. ``dead_zone = [-0.1, 0.1]``.
Pair = Annotated[tuple[float, float], BeforeValidator(_as_tuple)]


class Frozen(BaseModel):
    """Base of every configuration model: frozen, unknown keys forbidden, strict types,
    finite numbers.

    Strict means that a value of the wrong type is refused rather than converted: a string
    where a number is expected (``levels_n = [0.2, "0.4"]``) or a boolean where a number is
    expected (``duration_s = true``) is an error naming the key. An integer is accepted
    where a float is expected. Finite means that ``inf``, ``-inf`` and ``nan`` (valid TOML)
    are refused in every number field of every model built on this one, including the numbers
    inside lists, pairs and tables, with the key path: "expected a finite number".

    The models are built when first used (``defer_build``), so that importing the schema, as
    every command does, costs little.
    """

    model_config = ConfigDict(frozen=True, extra="forbid", strict=True, allow_inf_nan=False,
                              defer_build=True)


def role_problems(protocol: Any, key: str, role: str, kind: str) -> Iterator[str]:
    """``key`` names ``role``: it must be declared under [roles] and be a ``kind`` role."""
    from ..errors import did_you_mean

    roles = protocol.roles
    if role not in roles:
        yield (f"{key}: role '{role}' is not declared under [roles]; declared roles: "
               f"{', '.join(roles)}.{did_you_mean(role, roles)}")
    elif roles[role].kind != kind:
        yield f"{key}: role '{role}' is a '{roles[role].kind}' role; expected a '{kind}' role"


class Section(Frozen):
    """A protocol section that may name roles (decoder, controller, feedback...)."""

    def role_refs(self) -> list[tuple[str, str, str]]:
        """(key, role, required role kind) of every role this section names."""
        return []

    def problems(self, protocol: Any, key: str) -> Iterator[str]:
        """What this section, at key path ``key``, gets wrong about the rest of ``protocol``:
        each a message starting with the key path of the bad value. The loader reports the
        first; so a check after a ``yield`` may assume that nothing before it was wrong."""
        for field, role, kind in self.role_refs():
            yield from role_problems(protocol, f"{key}.{field}", role, kind)
