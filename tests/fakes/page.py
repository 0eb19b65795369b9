"""A stand-in for the subject's page of the browser display, for tests that run a real subject.

A real subject's session must bind its display to ``driver = "browser"``; tests that are about
other devices (an armband, a serial glove) run such sessions with :class:`AutoPage` looking at
the screen: a WebSocket client on a thread that (re)connects to the display's server, pings it
as the page does and acknowledges every update as painted at once. Real Chromium drives the
real page in tests/devices/test_browser_display_page.py.
"""

from __future__ import annotations

import json
import socket
import threading
import time
from types import TracebackType

__all__ = ["AutoPage", "free_port", "browser_screen"]


def free_port() -> int:
    """A TCP port free on 127.0.0.1 now (the display binds it a moment later)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def browser_screen(port: int, role: str = "screen") -> str:
    """The session-script line binding ``role`` to a browser display on ``port``."""
    return f'{role} = {{ driver = "browser", port = {port} }}'


class AutoPage:
    """The page's side of the display protocol, connected to ``http://127.0.0.1:PORT/``
    until :meth:`close` (or the end of a ``with`` block). ``updates`` counts the updates
    it acknowledged."""

    def __init__(self, port: int, *, ping_s: float = 0.2) -> None:
        self.url = f"ws://127.0.0.1:{port}/ws"
        self.ping_s = ping_s
        self.updates = 0
        self.connections = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="auto-page", daemon=True)

    def __enter__(self) -> "AutoPage":
        self._thread.start()
        return self

    def __exit__(self, kind: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5.0)

    def _run(self) -> None:
        from websockets.sync.client import connect

        while not self._stop.is_set():
            try:
                with connect(self.url, open_timeout=1.0) as ws:
                    self.connections += 1
                    self._serve(ws)
            except (OSError, TimeoutError, Exception):   # not up yet, or it went away: retry
                self._stop.wait(0.05)

    def _serve(self, ws) -> None:
        ping_id = 0
        last_ping = 0.0
        while not self._stop.is_set():
            now = time.monotonic()
            if now - last_ping >= self.ping_s:
                ping_id += 1
                last_ping = now
                ws.send(json.dumps({"type": "ping", "id": ping_id, "t0": now * 1e3, "fps": 60}))
            try:
                msg = json.loads(ws.recv(timeout=0.05))
            except TimeoutError:
                continue
            if msg.get("type") == "update":
                self.updates += 1
                ws.send(json.dumps({"type": "ack", "seq": msg["seq"],
                                    "raf_ms": time.monotonic() * 1e3,
                                    "painted_ms": time.monotonic() * 1e3}))
