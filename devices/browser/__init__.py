"""The subject's screen in a web browser (``driver = "browser"``).

:class:`BrowserDisplay` serves a page (``static/``: HTML, JavaScript and CSS shipped in the
package) from a small server on its own thread, bound to 127.0.0.1 unless the session script
names another address; it sends the display's state over a WebSocket and stores when each
update was painted. :mod:`.widgets` registers what a protocol's ``shows = [...]`` may name.
Importing the package does not import ``websockets``: the server does when it starts. Nor does
it import the driver (and numpy) until one of its names is used, so that ``handlab validate``
can check a protocol's ``shows`` against :mod:`.widgets` cheaply.
"""

from __future__ import annotations

from importlib import import_module
from typing import Any

__all__ = ["BrowserDisplay", "DisplayServer", "DEFAULT_SHOWS", "LATENCY_CHANNELS",
           "WIDGETS", "Widget", "CUE_DURATIONS", "cue_duration_s", "widget_problems",
           "is_loopback"]

_WHERE = {"BrowserDisplay": "driver", "DEFAULT_SHOWS": "driver", "LATENCY_CHANNELS": "driver",
          "DisplayServer": "server", "is_loopback": "server", "WIDGETS": "widgets",
          "Widget": "widgets", "CUE_DURATIONS": "widgets", "cue_duration_s": "widgets",
          "widget_problems": "widgets"}


def __getattr__(name: str) -> Any:
    if name in _WHERE:
        value = getattr(import_module(f".{_WHERE[name]}", __name__), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(list(globals()) + __all__)
