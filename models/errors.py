"""The root of every handlab error, and the error of the models package.

Every exception handlab raises on purpose derives from :class:`HandlabError`, so a caller can
catch everything handlab reports with one ``except HandlabError``. Each package adds a small
family under it:

- :class:`ModelError` (here): a bad parameter or input of a computation in
  :mod:`handlab.models`;
- ``handlab.devices.errors``: device I/O faults (also :class:`OSError`) and bad arguments to a
  device or driver (also :class:`ValueError` or :class:`TypeError`);
- ``handlab.protocols.errors.ProtocolError``: an invalid protocol or session script;
- ``handlab.sessions.errors``: a store that cannot be used, a session that cannot run;
- ``handlab.analysis.errors``: data or parameters that cannot be analysed as asked.

The root lives here because :mod:`handlab.models` is the bottom of the dependency chain
(models <- devices <- protocols <- sessions <- analysis): every other package may import from
models, models imports from none of them.
"""

from __future__ import annotations

__all__ = ["HandlabError", "ModelError"]


class HandlabError(Exception):
    """Root of every error handlab raises on purpose.

    Not raised itself: each package raises a subclass that says what went wrong, and that is
    also the matching built-in error (:class:`ValueError` for a bad value, :class:`OSError`
    for an I/O fault), so ``except ValueError`` and ``except OSError`` keep working. The
    message names the file, key or parameter, the bad value and what was expected.
    """


class ModelError(HandlabError, ValueError):
    """Invalid parameter or input for a computation in :mod:`handlab.models`.

    Raised by the signal chain, the feature extractors, the decoders, the controllers and the
    feedback laws when a parameter or an input block is out of range, of the wrong type or of
    the wrong shape. The message names the parameter, the bad value and what was expected.
    """
