"""What a population's fork server loads before it forks a process per subject.

Importing this module imports the numerical code of every trial kind
(:meth:`~handlab.protocols.kinds.base.TrialKind.preload`), every simulated device and every
model module. A subject's process, forked from the server, then starts with them loaded
instead of importing them again: about 2 s of the 5.4 s a target-acquisition subject took on
its own process. Nothing here computes anything a subject's run depends on, so the runs are
the same with or without it.
"""

from __future__ import annotations

import importlib
import pkgutil
from types import ModuleType

import handlab.devices.sim
import handlab.models
from handlab.protocols.kinds import registered_kinds

__all__ = ["import_package"]


def import_package(package: ModuleType) -> list[str]:
    """Import every module of ``package`` (not its subpackages' modules); return their names."""
    names = [info.name for info in pkgutil.iter_modules(package.__path__, package.__name__ + ".")]
    for name in names:
        importlib.import_module(name)
    return names


for _kind in registered_kinds().values():
    _kind.preload()
import_package(handlab.models)
import_package(handlab.devices.sim)
