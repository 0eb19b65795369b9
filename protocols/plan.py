"""Expand a protocol into the ordered list of trials each subject will run.

Blocks run in file order. Inside a block the cells of the factors' cross product are ordered
``fixed`` (file order), ``random`` (seeded per subject and block), ``latin-square`` (row
``subject_index mod n`` of a balanced Latin square, so each cell appears once in each position
across ``n`` subjects and, for even ``n``, each cell follows every other once) or
``permutation`` (permutation number ``subject_index mod n!`` of the cells, in lexicographic
order). Each cell runs ``repetitions`` times, and each run is the block's list of trials; a rest
follows each run when ``rest_after_s > 0``.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import asdict, dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from .errors import ProtocolError

if TYPE_CHECKING:
    from .schema.protocol import Block, Protocol

__all__ = ["PlanEntry", "expand_plan", "balanced_latin_square", "cell_order"]


@dataclass(frozen=True)
class PlanEntry:
    """One trial of the expanded plan.

    ``index`` is the position in the whole session (all subjects); ``trial`` the 1-based number
    of this trial within its block for this subject (a rest carries the number of the trial it
    follows).
    """

    index: int
    subject: str
    subject_index: int
    block: str
    block_index: int
    trial: int
    kind: str
    conditions: dict[str, Any] = field(default_factory=dict)
    repetition: int = 1
    spec: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def balanced_latin_square(n: int) -> list[list[int]]:
    """Williams' balanced Latin square of order ``n`` (rows = subjects, values = cells).

    For odd ``n`` a true first-order balance needs 2n rows; this returns the first ``n``
    (each cell once in every position), and :func:`cell_order` uses the mirrored rows for
    subjects ``n..2n-1``.
    """
    if n < 1:
        raise ProtocolError(f"Latin square order must be >= 1; got {n}")
    first = [0]
    lo, hi = 1, n - 1
    take_lo = True
    while len(first) < n:
        first.append(lo if take_lo else hi)
        if take_lo:
            lo += 1
        else:
            hi -= 1
        take_lo = not take_lo
    rows = [[(v + r) % n for v in first] for r in range(n)]
    if n % 2 == 1:
        rows += [list(reversed(row)) for row in rows]
    return rows


def cell_order(block: Block, n_cells: int, subject_index: int, seed: int) -> list[int]:
    """Order of the block's cells for one subject."""
    if block.order == "fixed" or n_cells <= 1:
        return list(range(n_cells))
    if block.order == "random":
        rng = np.random.default_rng([seed, subject_index, _stable_hash(block.id)])
        return [int(i) for i in rng.permutation(n_cells)]
    if block.order == "latin-square":
        rows = balanced_latin_square(n_cells)
        return rows[subject_index % len(rows)]
    # full permutation, lexicographic, cycling through all n! orders across subjects
    k = subject_index % math.factorial(n_cells)
    return list(next(itertools.islice(itertools.permutations(range(n_cells)), k, None)))


def _stable_hash(text: str) -> int:
    h = 2166136261
    for ch in text.encode():
        h = ((h ^ ch) * 16777619) & 0xFFFFFFFF
    return h


def expand_plan(protocol: Protocol, subjects: list[str], seed: int) -> list[PlanEntry]:
    """Expand ``protocol`` for ``subjects`` into the session's ordered trials."""
    entries: list[PlanEntry] = []
    for s_idx, subject in enumerate(subjects):
        for b_idx, block in enumerate(protocol.blocks):
            names = list(block.factors)
            cells = [dict(zip(names, combo)) for combo in itertools.product(*block.factors.values())]
            if not cells:
                cells = [{}]
            trial_no = 0
            for c in cell_order(block, len(cells), s_idx, seed):
                for rep in range(1, block.repetitions + 1):
                    for spec in block.trials:
                        trial_no += 1
                        entries.append(PlanEntry(
                            index=len(entries), subject=subject, subject_index=s_idx,
                            block=block.id, block_index=b_idx, trial=trial_no, kind=spec.kind,
                            conditions=dict(cells[c]), repetition=rep,
                            spec=spec.model_dump(mode="json"),
                        ))
                    if block.rest_after_s > 0:  # numbered as the trial it follows
                        entries.append(PlanEntry(
                            index=len(entries), subject=subject, subject_index=s_idx,
                            block=block.id, block_index=b_idx, trial=trial_no, kind="rest",
                            conditions=dict(cells[c]), repetition=rep,
                            spec={"kind": "rest", "duration_s": block.rest_after_s,
                                  "text": block.rest_text},
                        ))
    return entries
