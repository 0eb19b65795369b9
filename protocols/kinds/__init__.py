"""Trial kinds: the few reusable pieces of code that execute a protocol's trials.

Every module of this package defines one or more kinds (spec, checks, metrics and the code
that runs them, see :mod:`.base`) and registers them with :func:`register_kind`. Importing the
package imports every module in it, so adding a trial kind means adding one module here. The
modules import their numerical dependencies (numpy, scipy, scikit-learn, the decoders and the
rest of :mod:`handlab.models`) inside the functions that run a trial, never at module level,
so loading and validating a protocol stays cheap: ``handlab validate`` imports numpy only for a
spec whose default value comes from :mod:`handlab.models` (the pattern SVM's sample caps).
"""

from __future__ import annotations

import importlib
import pkgutil

from ..errors import ProtocolError, did_you_mean
from .base import Metric, TrialKind, TrialOutcome, register_kind, registered_kinds

__all__ = ["TrialKind", "TrialOutcome", "Metric", "register_kind", "trial_kinds", "kind_for",
           "metrics_for"]

_SKIP = {"base"}
for _info in sorted(pkgutil.iter_modules(__path__), key=lambda m: m.name):
    if _info.name not in _SKIP and not _info.name.startswith("_"):
        importlib.import_module(f"{__name__}.{_info.name}")


def trial_kinds() -> dict[str, type[TrialKind]]:
    """Every trial kind by name."""
    return registered_kinds()


def kind_for(name: str) -> type[TrialKind]:
    """The class that runs trials of kind ``name``.

    Raises
    ------
    ProtocolError
        ``name`` is not a registered kind.
    """
    kinds = registered_kinds()
    try:
        return kinds[name]
    except KeyError:
        raise ProtocolError(f"kind: unknown trial kind {name!r}; expected one of "
                            f"{', '.join(kinds)}.{did_you_mean(name, kinds)}") from None


def metrics_for(kinds: list[str] | tuple[str, ...] | set[str]) -> dict[str, dict[str, Metric]]:
    """The metrics the trials of ``kinds`` produce: metric name -> {kind: Metric}."""
    out: dict[str, dict[str, Metric]] = {}
    for k in kinds:
        for name, metric in kind_for(k).metrics.items():
            out.setdefault(name, {})[k] = metric
    return out
