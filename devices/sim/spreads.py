"""Between-subject spreads of the simulated cohorts: one distribution per trait, with its reason.

Every simulated world states the distributions its cohort function draws a person's traits
from in one module-level table, ``COHORT_SPREADS``: an immutable mapping (a
:class:`types.MappingProxyType`) from trait name to :class:`Spread`, in the order the cohort
function draws them (the order matters: every draw advances the person's random generator, so
reordering the table changes every person). Worlds whose groups draw different traits (the
amputee, the trained and the untrained subject) nest one table per group.

A :class:`Spread` is a distribution and its parameters, the size of a vector draw, and the
reason the values are what they are (the paper's statement, or what the simulation needs).
:meth:`Spread.draw` makes exactly the :class:`numpy.random.Generator` call the distribution
names, so a cohort that draws through its table draws the same numbers as one that called the
generator with the same literals.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any

import numpy as np

from ..errors import DeviceValueError

__all__ = ["Spread", "spread_table", "DISTRIBUTIONS"]

#: Distribution name -> what its parameters are.
DISTRIBUTIONS = {
    "uniform": "(low, high): Generator.uniform(low, high[, size])",
    "integers": "(low, high): Generator.integers(low, high[, size]), high excluded",
    "choice": "(n, replace): Generator.choice(n, size, replace=replace)",
    "dirichlet": "(alpha_1, ..., alpha_k): Generator.dirichlet(alpha)",
    "fixed": "(value,): the same value for every person; draws nothing",
}


@dataclass(frozen=True)
class Spread:
    """One trait's distribution over the cohort.

    Parameters
    ----------
    dist : str
        One of :data:`DISTRIBUTIONS`.
    params : tuple
        The distribution's parameters (see :data:`DISTRIBUTIONS`).
    size : int, optional
        Draw a vector of this many values (``None``: one scalar).
    reason : str
        Why these values: the paper's statement, or what the simulation needs of the trait.

    Raises
    ------
    DeviceValueError
        An unknown distribution, or parameters it cannot take.
    """

    dist: str
    params: tuple
    size: int | None = None
    reason: str = ""

    def __post_init__(self) -> None:
        if self.dist not in DISTRIBUTIONS:
            raise DeviceValueError(f"Spread.dist: {self.dist!r} is not a distribution; "
                                   f"expected one of {sorted(DISTRIBUTIONS)}")
        want = {"uniform": 2, "integers": 2, "choice": 2, "fixed": 1}.get(self.dist)
        if want is not None and len(self.params) != want:
            raise DeviceValueError(f"Spread.params: {self.dist} takes {want} parameters "
                                   f"({DISTRIBUTIONS[self.dist]}); got {self.params!r}")
        if self.dist == "uniform" and not self.params[0] <= self.params[1]:
            raise DeviceValueError(f"Spread.params: uniform low {self.params[0]!r} is above "
                                   f"high {self.params[1]!r}")

    def draw(self, r: np.random.Generator) -> Any:
        """One person's value: a float (or int) for a scalar, an array for a vector draw."""
        d, p = self.dist, self.params
        if d == "fixed":
            return p[0]
        if d == "uniform":
            return float(r.uniform(*p)) if self.size is None else r.uniform(*p, size=self.size)
        if d == "integers":
            return int(r.integers(*p)) if self.size is None else r.integers(*p, size=self.size)
        if d == "choice":
            return r.choice(p[0], size=self.size, replace=p[1])
        return r.dirichlet(list(p))

    def describe(self) -> str:
        """The distribution in words, e.g. ``uniform(0.25, 0.5)`` or ``uniform(0, 1) x 8``."""
        args = ", ".join(f"{v:g}" if isinstance(v, float) else str(v) for v in self.params)
        text = f"{self.dist}({args})"
        return text if self.size is None else f"{text} x {self.size}"


def spread_table(entries: Mapping[str, Any]) -> MappingProxyType:
    """Freeze a (possibly nested) mapping of trait -> :class:`Spread` into read-only mappings.

    Raises
    ------
    DeviceValueError
        A value is neither a :class:`Spread` nor a mapping of them, or a spread has no reason.
    """
    out: dict[str, Any] = {}
    for name, value in entries.items():
        if isinstance(value, Mapping):
            out[name] = spread_table(value)
        elif isinstance(value, Spread):
            if not value.reason.strip():
                raise DeviceValueError(f"cohort spread {name!r}: give the reason for its values")
            out[name] = value
        else:
            raise DeviceValueError(f"cohort spread {name!r}: expected a Spread or a mapping of "
                                   f"them; got {type(value).__name__}")
    return MappingProxyType(out)
