"""Base of the trial kinds and their registry.

A trial kind is one class: its parameters (``spec_model``, the pydantic model of a trial table
in a protocol file), the checks of those parameters against the rest of the protocol
(:meth:`TrialKind.check`), the metrics its trials produce (``metrics``) and the code that runs a
trial (:meth:`TrialKind.run`). Decorating the class with :func:`register_kind` makes it known by
its ``name``: the protocol schema accepts its trial tables, the loader runs its checks, the
runner runs its trials.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, ClassVar

from pydantic import BaseModel

if TYPE_CHECKING:
    from ..context import TrialContext
    from ..schema.protocol import Block, Protocol

__all__ = ["TrialKind", "TrialOutcome", "Metric", "register_kind", "registered_kinds",
           "check_named"]


@dataclass
class TrialOutcome:
    """What a trial produced besides its streams and events.

    ``results`` holds the trial's measured units (e.g. one row per force level); ``summary``
    holds trial-level facts (e.g. calibration constants).
    """

    summary: dict[str, Any] = field(default_factory=dict)
    results: list[dict[str, Any]] = field(default_factory=list)


@dataclass(frozen=True)
class Metric:
    """A per-trial metric a kind's trials produce.

    Parameters
    ----------
    columns : tuple of str
        The columns of the trial table (one row per result row of a trial) that hold it.
    description : str
        What it measures, with its unit.
    """

    columns: tuple[str, ...]
    description: str


class TrialKind(ABC):
    """A trial kind runs one plan entry against the rig.

    Subclasses set ``name`` (the protocol's ``kind = "..."``) and ``spec_model`` (the schema of
    the trial's parameters, whose ``kind`` field is ``Literal[name]``), may set ``metrics``
    (metric name -> :class:`Metric`) and ``measurement``, may override :meth:`check` and
    :meth:`preload`, and implement :meth:`run`, which raises
    :class:`~handlab.protocols.context.TrialFailed` when the trial cannot be completed. Any other exception is a fault: the runner makes the rig safe and records it.
    """

    name: ClassVar[str]
    spec_model: ClassVar[type[BaseModel]]
    metrics: ClassVar[dict[str, Metric]] = {}
    #: False for the kinds that prepare a measurement (instructions, rests, calibrations)
    #: rather than make one; ``handlab bench`` times a session up to its first measurement.
    measurement: ClassVar[bool] = True

    def __init__(self, ctx: TrialContext) -> None:
        self.ctx = ctx
        self.spec = self.spec_model.model_validate(ctx.entry.spec)

    @classmethod
    def planned_s(cls, spec: Any, protocol: Protocol) -> float:
        """The session time (s) a trial of this kind is planned to take, for the estimate of
        the time a run has left: its phases as the protocol sets them, and the waits that
        depend on the subject (reaching a target, a hand-over) at their limit. The default
        is the spec's ``duration_s`` (0 without one)."""
        return float(getattr(spec, "duration_s", 0.0) or 0.0)

    @classmethod
    def check(cls, spec: Any, protocol: Protocol, block: Block, key: str) -> Iterator[str]:
        """Problems of the trial ``spec`` (at key path ``key``, e.g. ``blocks[0].trials[1]``)
        within ``protocol`` and its ``block``: each a message starting with the key path of
        the bad value. The base class finds none."""
        return iter(())

    @classmethod
    def preload(cls) -> None:
        """Import the numerical code :meth:`run` needs (decoders, scikit-learn), which the kind's
        module leaves out of its import so that loading a protocol stays cheap; called before a
        run is timed. The base class has nothing to load."""

    @abstractmethod
    def run(self) -> TrialOutcome:
        """Run the trial to its end."""


_REGISTRY: dict[str, type[TrialKind]] = {}


def register_kind(cls: type[TrialKind]) -> type[TrialKind]:
    """Class decorator: make the trial kind ``cls`` known by ``cls.name``."""
    name = cls.name
    if name in _REGISTRY and _REGISTRY[name] is not cls:
        raise TypeError(f"trial kind {name!r} is registered twice: {_REGISTRY[name].__module__}."
                        f"{_REGISTRY[name].__qualname__} and {cls.__module__}.{cls.__qualname__}")
    tag = cls.spec_model.model_fields.get("kind")
    if tag is None or getattr(tag.annotation, "__args__", None) != (name,):
        raise TypeError(f"{cls.__qualname__}.spec_model must have a field kind: "
                        f"Literal[{name!r}]")
    _REGISTRY[name] = cls
    return cls


def registered_kinds() -> dict[str, type[TrialKind]]:
    """Every registered trial kind by name (a copy), in registration order."""
    return dict(_REGISTRY)


def check_named(key: str, kind: str, field: str, value: str | None, factors: dict,
                declared: Any) -> Iterator[str]:
    """A trial's ``field`` (e.g. object, decoder) comes from its own key or a block factor of
    that name, and a key names something declared in the protocol (``declared``)."""
    from ..errors import did_you_mean

    if value is None and field not in factors:
        article = "an" if field[0] in "aeiou" else "a"
        yield (f"{key}.{field}: a {kind} trial needs {article} {field}, either as its '{field}' "
               f"key or as a block factor '{field}'")
    elif value is not None and value not in declared:
        yield (f"{key}.{field}: unknown {field} {value!r}; declared: "
               f"{', '.join(declared) or 'none'}.{did_you_mean(value, declared)}")
