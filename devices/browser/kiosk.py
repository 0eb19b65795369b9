"""Open the subject's page in a full-screen kiosk window on this machine (``run --kiosk``).

Only Chromium-family browsers (Chromium, Chrome) are supported: their ``--kiosk --app=URL``
mode shows the page alone, full screen.
"""

from __future__ import annotations

import logging
import shutil
import subprocess
import tempfile
from pathlib import Path

from handlab.devices.errors import DeviceValueError

__all__ = ["KIOSK_BROWSERS", "Kiosk", "KioskWindows", "find_kiosk_browser", "open_kiosk"]

logger = logging.getLogger(__name__)

#: browsers looked for on PATH, in order, when none is named
KIOSK_BROWSERS = ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable")


def find_kiosk_browser(browser: str | None = None) -> str:
    """The executable to open the page with: ``browser`` (a path or a name on PATH), or the
    first of :data:`KIOSK_BROWSERS` found.

    Raises
    ------
    DeviceValueError
        ``browser`` is not an executable, or none of :data:`KIOSK_BROWSERS` is installed.
    """
    names = (browser,) if browser else KIOSK_BROWSERS
    for name in names:
        found = shutil.which(name)
        if found:
            return found
    if browser:
        raise DeviceValueError(f"--kiosk: browser {browser!r} is not an executable file or a "
                               "program on PATH; give the path of Chromium or Chrome")
    raise DeviceValueError(f"--kiosk: none of {', '.join(KIOSK_BROWSERS)} is installed; install "
                           "Chromium (Debian: apt-get install chromium) or give --kiosk PATH")


class Kiosk:
    """A kiosk window this process started: :meth:`close` ends it and removes its profile.

    Attributes
    ----------
    process : subprocess.Popen
    profile : Path
        The fresh browser profile it runs in.
    """

    def __init__(self, process: subprocess.Popen, profile: Path) -> None:
        self.process = process
        self.profile = profile

    def close(self, timeout_s: float = 5.0) -> None:
        """End the browser (terminate, then kill after ``timeout_s``) and delete its
        profile."""
        if self.process.poll() is None:
            self.process.terminate()
            try:
                self.process.wait(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait(timeout=timeout_s)
        shutil.rmtree(self.profile, ignore_errors=True)


def open_kiosk(url: str, browser: str | None = None) -> Kiosk:
    """Start a Chromium-family browser showing ``url`` full screen, without browser chrome,
    in a fresh profile (so no other tabs, extensions or sign-in appear on the subject's
    screen). Close the returned :class:`Kiosk` when the session is over.

    Parameters
    ----------
    url : str
        The page's address (:attr:`handlab.devices.browser.BrowserDisplay.url`).
    browser : str, optional
        Executable or program name; see :func:`find_kiosk_browser`.
    """
    exe = find_kiosk_browser(browser)
    profile = Path(tempfile.mkdtemp(prefix="handlab-kiosk-"))
    args = [exe, "--kiosk", f"--app={url}", "--no-first-run", "--disable-session-crashed-bubble",
            "--disable-infobars", "--noerrdialogs", f"--user-data-dir={profile}"]
    logger.info("opening the subject's page: %s", " ".join(args))
    try:
        process = subprocess.Popen(args, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                   stderr=subprocess.DEVNULL)
    except OSError:
        shutil.rmtree(profile, ignore_errors=True)
        raise
    return Kiosk(process, profile)


class KioskWindows:
    """While started, a kiosk window opens on every page a browser display serves in this
    process; :meth:`close` closes them all (``handlab run --kiosk``).

    Parameters
    ----------
    browser : str, optional
        See :func:`find_kiosk_browser`; checked by :meth:`start`.
    """

    def __init__(self, browser: str | None = None) -> None:
        self.browser = browser
        self.windows: list[Kiosk] = []

    def start(self) -> "KioskWindows":
        """Check the browser is there and watch for pages; returns self.

        Raises
        ------
        DeviceValueError
            No such browser (see :func:`find_kiosk_browser`).
        """
        from .driver import PAGE_SERVED_HOOKS

        find_kiosk_browser(self.browser)
        PAGE_SERVED_HOOKS.append(self._open)
        return self

    def _open(self, role: str, url: str) -> None:
        logger.info("%s: opening a kiosk window on %s", role, url)
        self.windows.append(open_kiosk(url, self.browser))

    def close(self) -> None:
        """Stop watching and close every window opened."""
        from .driver import PAGE_SERVED_HOOKS

        if self._open in PAGE_SERVED_HOOKS:
            PAGE_SERVED_HOOKS.remove(self._open)
        for window in self.windows:
            window.close()
        self.windows = []
