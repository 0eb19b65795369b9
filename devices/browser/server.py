"""The subject page's server: one port for the page (HTTP) and its WebSocket, on a thread.

:class:`DisplayServer` serves the files of ``static/`` (shipped in the package: no CDN, no
network) and upgrades ``/ws`` to a WebSocket (:mod:`websockets.sync.server`, whose
connections run on threads). It binds 127.0.0.1 unless told otherwise; on any other address a
random token is part of the URL and every request without it is refused (403).

One page is the display at a time: a page that connects (a reload, a second window) takes
over and the previous connection is closed with code 4000. Messages are JSON text frames;
what they mean is the driver's business (:mod:`handlab.devices.browser.driver`), the server
only moves them.
"""

from __future__ import annotations

import hmac
import ipaddress
import logging
import secrets
import threading
from collections.abc import Callable
from importlib import resources
from typing import Any
from urllib.parse import parse_qs, urlsplit

from handlab.devices.errors import DeviceError

__all__ = ["DisplayServer", "is_loopback", "STATIC_FILES"]

logger = logging.getLogger(__name__)

#: URL path -> (file in static/, content type)
STATIC_FILES: dict[str, tuple[str, str]] = {
    "/": ("index.html", "text/html; charset=utf-8"),
    "/display.js": ("display.js", "text/javascript; charset=utf-8"),
    "/display.css": ("display.css", "text/css; charset=utf-8"),
}

#: the page's WebSocket path
WS_PATH = "/ws"


def is_loopback(host: str) -> bool:
    """True for ``localhost`` and loopback addresses (127.0.0.0/8, ::1)."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def _read_static() -> dict[str, bytes]:
    folder = resources.files("handlab.devices.browser") / "static"
    return {name: (folder / name).read_bytes() for name, _ in STATIC_FILES.values()}


class DisplayServer:
    """HTTP + WebSocket server of the subject page.

    Parameters
    ----------
    host : str
        Address to bind (default loopback). Any other address gets a random URL token.
    port : int
        TCP port; 0 picks a free one (see :attr:`port` once started).
    on_message : callable
        ``on_message(text)`` for every text frame of the current page (on the connection's
        thread).
    on_connect : callable
        ``on_connect()`` when a page connects (it is then the page :meth:`send` writes to),
        before its messages are read.
    on_disconnect : callable
        ``on_disconnect()`` when the current page goes away.
    """

    def __init__(self, host: str = "127.0.0.1", port: int = 0, *,
                 on_message: Callable[[str], None],
                 on_connect: Callable[[], None],
                 on_disconnect: Callable[[], None]) -> None:
        self.host = host
        self.requested_port = int(port)
        self.token = None if is_loopback(host) else secrets.token_urlsafe(16)
        self._on_message = on_message
        self._on_connect = on_connect
        self._on_disconnect = on_disconnect
        self._server: Any = None
        self._thread: threading.Thread | None = None
        self._current: Any = None
        self._lock = threading.Lock()
        self._files: dict[str, bytes] = {}
        self.port: int | None = None

    # -- life cycle ---------------------------------------------------------------------------

    def start(self) -> None:
        """Bind and serve on a daemon thread.

        Raises
        ------
        DeviceError
            The address cannot be bound (in use, not this machine's).
        """
        from websockets.sync.server import serve

        self._files = _read_static()
        try:
            self._server = serve(self._handle, self.host, self.requested_port,
                                 process_request=self._http, compression=None,
                                 ping_interval=None, max_size=2**16, logger=logger)
        except OSError as exc:
            raise DeviceError(f"cannot serve the subject page on {self.host}:"
                              f"{self.requested_port}: {exc}") from exc
        self.port = int(self._server.socket.getsockname()[1])
        self._thread = threading.Thread(target=self._server.serve_forever, daemon=True,
                                        name=f"display-server-{self.port}")
        self._thread.start()

    def stop(self) -> None:
        """Close the page's connection and stop serving (waits for the thread)."""
        if self._server is None:
            return
        with self._lock:
            current, self._current = self._current, None
        if current is not None:
            current.close(1001, "the session closed the display")
        self._server.shutdown()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
        self._server = None
        self._thread = None

    @property
    def url(self) -> str:
        """The page's address (with its token when there is one)."""
        host = f"[{self.host}]" if ":" in self.host else self.host
        query = f"?token={self.token}" if self.token else ""
        port = self.port if self.port is not None else self.requested_port
        return f"http://{host}:{port}/{query}"

    @property
    def connected(self) -> bool:
        return self._current is not None

    def send(self, text: str) -> bool:
        """Send a text frame to the current page; False when none is connected or the
        connection broke (the page's next connection gets the whole state again)."""
        from websockets.exceptions import ConnectionClosed

        conn = self._current
        if conn is None:
            return False
        try:
            conn.send(text)
        except (ConnectionClosed, OSError):
            return False
        return True

    # -- requests -----------------------------------------------------------------------------

    def _authorised(self, path: str) -> bool:
        if self.token is None:
            return True
        given = parse_qs(urlsplit(path).query).get("token", [""])[0]
        return hmac.compare_digest(given.encode(), self.token.encode())

    def _http(self, connection: Any, request: Any) -> Any:
        """Serve the page's files; let ``/ws`` through to the WebSocket handshake."""
        from websockets.datastructures import Headers
        from websockets.http11 import Response

        path = urlsplit(request.path).path
        if not self._authorised(request.path):
            return connection.respond(403, "This display needs the token of its URL.\n")
        if path == WS_PATH:
            origin = request.headers.get("Origin")
            host = request.headers.get("Host")
            if origin is not None and origin != f"http://{host}":
                return connection.respond(403, f"Origin {origin} may not drive this display.\n")
            return None
        if path == "/favicon.ico":            # the page has none; say so without an error
            return Response(204, "No Content", Headers([("Content-Length", "0"),
                                                        ("Connection", "close")]), b"")
        found = STATIC_FILES.get(path)
        if found is None:
            return connection.respond(404, f"No such page: {path}\n")
        name, ctype = found
        body = self._files[name]
        headers = Headers([("Content-Type", ctype), ("Content-Length", str(len(body))),
                           ("Cache-Control", "no-store"),
                           ("Content-Security-Policy",
                            "default-src 'self'; connect-src 'self' ws: wss:"),
                           ("Connection", "close")])
        return Response(200, "OK", headers, body)

    def _handle(self, conn: Any) -> None:
        from websockets.exceptions import ConnectionClosed

        with self._lock:
            previous, self._current = self._current, conn
        if previous is not None:
            previous.close(4000, "another page took over the display")
        try:
            self._on_connect()
            for message in conn:
                if isinstance(message, str):
                    self._on_message(message)
        except ConnectionClosed:
            pass
        except Exception:   # a bad message must not kill the server thread; say what it was
            logger.exception("display page connection failed")
        finally:
            with self._lock:
                was_current = self._current is conn
                if was_current:
                    self._current = None
            if was_current:
                self._on_disconnect()
