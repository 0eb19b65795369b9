"""handlab's compiled kernels (``models/_kernels.c``), where they are built.

The control tick's hottest small steps have a C twin: the signal chain's per-block stages
(:mod:`handlab.models.signal`), the hand's velocity clip (:class:`handlab.devices.safety.
HandLimits`), the simulated hand's finger means and the recorder's row writes. Each twin does
the same floating-point operations in the same order as the Python path it replaces, so a run
gives the same numbers with or without it; the tests check both paths against each other.

The extension is built at install time when a C compiler is present. Without one the install
goes on and every step runs its Python path. Setting ``HANDLAB_NO_KERNELS=1`` in the
environment (before handlab is imported) makes a process use the Python paths on purpose, to
compare or to rule the kernels out.

This module imports nothing heavy: the command line's ``validate`` loads it without NumPy.
"""

from __future__ import annotations

import os
from types import ModuleType

__all__ = ["KERNELS", "COMPILED"]


def _load() -> ModuleType | None:
    if os.environ.get("HANDLAB_NO_KERNELS", "") not in ("", "0"):
        return None
    try:
        from . import _kernels
    except ImportError:  # pragma: no cover - an install without a C compiler
        return None
    return _kernels


#: The compiled module, or None where it is not built or HANDLAB_NO_KERNELS is set.
KERNELS: ModuleType | None = _load()

#: True when the compiled kernels run in this process.
COMPILED: bool = KERNELS is not None
