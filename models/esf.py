"""Electrotactile stimulation grades of the HIT/DLR Prosthetic Hand II (paper 001, Table 1).

Six grades, each a stimulation frequency and a PWM duty cycle of a 1 kHz biphasic square
carrier, code six bands of fingertip force. The paper prints the force unit as N m; the bands
are kept as printed. Pure computation: the device boundary
(:class:`handlab.devices.safety.StimulationLimits`) enforces the current, voltage and frequency caps.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from .errors import ModelError

__all__ = ["StimulationGrade", "GRADES", "grade", "grade_for_force", "grade_table",
           "GRASP_SPLITS", "split_force"]


@dataclass(frozen=True)
class StimulationGrade:
    """One row of Table 1: ``number`` 1..6, ``frequency_hz``, ``duty`` (fraction of the
    cycle), and the force band ``[force_low, force_high)`` it codes."""

    number: int
    frequency_hz: float
    duty: float
    force_low: float
    force_high: float


GRADES: tuple[StimulationGrade, ...] = (
    StimulationGrade(1, 2.0, 0.0046, 0.0, 0.05),
    StimulationGrade(2, 10.0, 0.023, 0.05, 0.25),
    StimulationGrade(3, 20.0, 0.046, 0.25, 0.45),
    StimulationGrade(4, 40.0, 0.092, 0.45, 0.65),
    StimulationGrade(5, 80.0, 0.184, 0.65, 0.85),
    StimulationGrade(6, 120.0, 0.276, 0.85, math.inf),
)


def grade(number: int) -> StimulationGrade:
    """The grade ``number`` (1..6)."""
    if isinstance(number, bool) or not isinstance(number, int) or not 1 <= number <= len(GRADES):
        raise ModelError(f"stimulation grade must be an integer from 1 to {len(GRADES)}; "
                         f"got {number!r}")
    return GRADES[number - 1]


def grade_for_force(force: float, grades: "tuple[StimulationGrade, ...] | None" = None) -> int:
    """The grade whose band holds ``force`` (>= 0; lower edge inclusive).

    ``grades`` is the table to use (default: Table 1, :data:`GRADES`); its bands must be in
    increasing order, as :func:`grade_table` checks.
    """
    table = GRADES if grades is None else grades
    f = float(force)
    if not math.isfinite(f) or f < 0:
        raise ModelError(f"force must be a finite number >= 0; got {force!r}")
    for g in table:
        if g.force_low <= f < g.force_high:
            return g.number
    return table[-1].number


def grade_table(rows: "list[tuple[float, float, float, float]]") -> tuple[StimulationGrade, ...]:
    """A grade table from ``(frequency_hz, duty, force_low, force_high)`` rows, grade 1 first.

    Raises
    ------
    ModelError
        Fewer than one row, a band that is empty, or bands that are not contiguous.
    """
    if not rows:
        raise ModelError("a grade table needs at least one grade")
    out = []
    for i, (f, d, lo, hi) in enumerate(rows, start=1):
        if not (hi > lo >= 0):
            raise ModelError(f"grade {i}: force band [{lo}, {hi}) is empty or negative")
        if out and lo != out[-1].force_high:
            raise ModelError(f"grade {i}: band starts at {lo} but grade {i - 1} ends at "
                             f"{out[-1].force_high}; bands must be contiguous")
        out.append(StimulationGrade(i, float(f), float(d), float(lo), float(hi)))
    return tuple(out)


#: How a closure force F_C is shared by the motors (thumb, index, other three fingers) in each
#: grasp type: a power grasp closes every motor with F_C; a hook curls the index and the other
#: three fingers around the object, the thumb stays open; a pinch follows eq. 8 of paper 001
#: (thumb F_C/2, index F_C/2, other three 0).
GRASP_SPLITS: dict[str, tuple[float, float, float]] = {
    "grasp": (1.0, 1.0, 1.0),
    "hook": (0.0, 1.0, 1.0),
    "pinch": (0.5, 0.5, 0.0),
}


def split_force(grasp_type: str, f_c: float) -> tuple[float, float, float]:
    """Per-motor closing force ``(thumb, index, other three)`` for closure force ``f_c``.

    Raises
    ------
    ModelError
        Unknown grasp type, or ``f_c`` not a finite number >= 0.
    """
    try:
        w = GRASP_SPLITS[grasp_type]
    except (KeyError, TypeError):
        raise ModelError(f"grasp type must be one of {', '.join(GRASP_SPLITS)}; "
                         f"got {grasp_type!r}") from None
    f = float(f_c)
    if not math.isfinite(f) or f < 0:
        raise ModelError(f"closure force must be a finite number >= 0; got {f_c!r}")
    return (w[0] * f, w[1] * f, w[2] * f)
