"""Types and the base model shared by every part of the protocol schema."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Annotated, Any, Literal

from pydantic import BaseModel, BeforeValidator, ConfigDict, Field

__all__ = ["Frozen", "PositiveFloat", "NonNegativeFloat", "PositiveInt", "Slug", "FINGERS",
           "Finger", "Pair", "Section", "role_problems"]

PositiveFloat = Annotated[float, Field(gt=0)]
NonNegativeFloat = Annotated[float, Field(ge=0)]
PositiveInt = Annotated[int, Field(gt=0)]
Slug = Annotated[str, Field(pattern=r"^[a-z0-9][a-z0-9_\-]*$", max_length=64)]
FINGERS = ("thumb", "index", "middle", "ring", "little")
Finger = Literal["thumb", "index", "middle", "ring", "little"]


def _as_tuple(value: Any) -> Any:
    """A TOML array given for a fixed-length pair becomes a tuple (its items stay strict)."""
    return tuple(value) if isinstance(value, list) else value


#: Two numbers written as a TOML array, e.g. ``dead_zone = [-0.1, 0.1]``.
Pair = Annotated[tuple[float, float], BeforeValidator(_as_tuple)]


class Frozen(BaseModel):
    """Base of every configuration model: frozen, unknown keys forbidden, strict types.

    Strict means that a value of the wrong type is refused rather than converted: a string
    where a number is expected (``levels_n = [0.2, "0.4"]``) or a boolean where a number is
    expected (``duration_s = true``) is an error naming the key. An integer is accepted
    where a float is expected.
    """

    model_config = ConfigDict(frozen=True, extra="forbid", strict=True)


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
