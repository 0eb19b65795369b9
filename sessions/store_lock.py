"""One writer per store: an operating-system lock on ``<store>.lock`` beside the store file.

:class:`~handlab.sessions.store.Store` (the runner's write side) takes the lock when it opens
and releases it when it closes, so a second ``handlab run`` (or ``--resume``) of the same store
is refused at once, with a message naming the process that holds it. The lock is an ``flock``
(``fcntl``) on POSIX systems and a ``msvcrt`` byte lock on Windows: the kernel drops it when the
holding process ends in any way, SIGKILL included, so a killed run never blocks the next one.
The file's text (pid, host, start time, command line) only says who holds the lock; it is never
used to decide whether the store is free. The holder removes the file when it closes; a file
left by a killed process is taken over by the next writer.

Readers (:class:`~handlab.sessions.store.StoreReader`: export, report, verify, backup) take no
lock: in SQLite's WAL mode they read while a session runs and see only committed trials.

The lock is held per open file, so a second ``Store`` of one store in the same process is
refused as well. It relies on the file system's own locking: a store on a network share whose
server does not honour ``flock`` is not protected.
"""

from __future__ import annotations

import datetime as _dt
import errno
import json
import logging
import os
import socket
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from .errors import StoreError

__all__ = ["WriterLock", "LockHolder", "lock_path", "read_holder"]

logger = logging.getLogger(__name__)

_TRIES = 5                 # a releasing holder may unlink the file between our open and lock
_HOLDER_WAIT_S = 0.2       # a new holder writes its details just after it takes the lock

try:
    import fcntl as _fcntl
except ImportError:        # Windows
    _fcntl = None
    import msvcrt as _msvcrt

# msvcrt locks a byte range that readers of the holder's details must not need
_WIN_LOCK_OFFSET = 1 << 20


def lock_path(store: str | Path) -> Path:
    """The lock file of a store: ``<store file name>.lock`` in the same folder."""
    p = Path(store)
    return p.with_name(p.name + ".lock")


@dataclass(frozen=True)
class LockHolder:
    """Who holds a store's lock, as the holder wrote it (informational only)."""

    pid: int | None
    host: str | None
    started_utc: str | None
    command: str | None

    def describe(self) -> str:
        """E.g. ``pid 4242 on host lab-pc, since 2026-05-09T10:00:00+00:00 (handlab run
        x.toml)``."""
        if self.pid is None:
            return "a process that has not recorded its pid yet"
        mine = self.pid == os.getpid() and self.host == socket.gethostname()
        text = ("this process (pid " if mine else "pid ") + str(self.pid)
        text += f" on host {self.host or '?'}"
        if mine:
            text += ")"
        if self.started_utc:
            text += f", since {self.started_utc}"
        if self.command:
            text += f" ({self.command})"
        return text


def read_holder(store: str | Path) -> LockHolder | None:
    """The details the current holder of ``store``'s lock wrote, or None when there is no lock
    file. They may be stale (a killed holder's): only the lock itself says the store is busy."""
    try:
        text = lock_path(store).read_text(encoding="utf-8", errors="replace")
    except FileNotFoundError:
        return None
    except OSError as exc:
        logger.debug("reading the lock file of %s: %s", store, exc)
        return LockHolder(None, None, None, None)
    try:
        info = json.loads(text)
    except json.JSONDecodeError:
        return LockHolder(None, None, None, None)
    if not isinstance(info, dict):
        return LockHolder(None, None, None, None)
    pid = info.get("pid")
    return LockHolder(pid if isinstance(pid, int) else None, _str(info.get("host")),
                      _str(info.get("started_utc")), _str(info.get("command")))


def _str(value: object) -> str | None:
    return value if isinstance(value, str) else None


def _try_lock(fd: int) -> bool:
    """Take the exclusive lock on ``fd`` without waiting; False when another holds it."""
    try:
        if _fcntl is not None:
            _fcntl.flock(fd, _fcntl.LOCK_EX | _fcntl.LOCK_NB)
        else:
            os.lseek(fd, _WIN_LOCK_OFFSET, os.SEEK_SET)
            _msvcrt.locking(fd, _msvcrt.LK_NBLCK, 1)
    except (BlockingIOError, PermissionError):
        return False
    except OSError as exc:
        if exc.errno in (errno.EAGAIN, errno.EACCES, errno.EWOULDBLOCK):
            return False
        raise
    return True


def _command_line() -> str:
    """This process's command line, with ``handlab`` for the console script or ``-m``."""
    if not sys.argv:
        return ""
    first = Path(sys.argv[0]).name
    if first in ("handlab", "__main__.py"):
        first = "handlab"
    return " ".join([first, *sys.argv[1:]])


def _same_file(fd: int, path: Path) -> bool:
    try:
        st = os.stat(path)
    except FileNotFoundError:
        return False
    own = os.fstat(fd)
    return (st.st_dev, st.st_ino) == (own.st_dev, own.st_ino)


class WriterLock:
    """The exclusive write lock of one store.

    Parameters
    ----------
    store : str or Path
        The store file; the lock file is :func:`lock_path` of it.
    """

    def __init__(self, store: str | Path) -> None:
        self.store = Path(store)
        self._fd: int | None = None

    @property
    def path(self) -> Path:
        return lock_path(self.store)

    @property
    def held(self) -> bool:
        return self._fd is not None

    def acquire(self) -> None:
        """Take the lock at once or raise.

        Raises
        ------
        StoreError
            Another process (or another open ``Store`` of this process) holds the lock: the
            message names the store and the holder's pid, host, start time and command line;
            or the lock file cannot be created (e.g. a read-only folder).
        """
        if self._fd is not None:
            return
        lp = self.path
        for _ in range(_TRIES):
            try:
                fd = os.open(lp, os.O_RDWR | os.O_CREAT, 0o644)
            except OSError as exc:
                raise StoreError(
                    f"store {str(self.store)!r} cannot be opened for writing: its lock file "
                    f"{str(lp)!r} cannot be created ({exc.strerror or exc}); make the folder "
                    "writable (and check the disk has space), or copy the store into a "
                    "writable folder with handlab backup STORE COPY and run there") from None
            try:
                locked = _try_lock(fd)
            except OSError as exc:
                os.close(fd)
                raise StoreError(f"store {str(self.store)!r}: its lock file {str(lp)!r} cannot "
                                 f"be locked ({exc.strerror or exc}); the file system may not "
                                 "support locks: keep the store on a local disk") from None
            if not locked:
                os.close(fd)
                raise StoreError(
                    f"store {str(self.store)!r} is already open for writing by "
                    f"{self._holder().describe()}; one process writes a store at a time: wait "
                    "for that run to end, or run this session into another store (--store "
                    "OTHER.sqlite). Reading it meanwhile (handlab verify, report, export, "
                    "backup) is fine")
            if not _same_file(fd, lp):          # the previous holder removed it meanwhile
                os.close(fd)
                continue
            self._fd = fd
            self._write_details(fd)
            return
        raise StoreError(f"store {str(self.store)!r}: its lock file {str(lp)!r} kept changing "
                         f"while it was being locked ({_TRIES} tries); another program is "
                         "opening and closing the store: wait for it and run again")

    def _holder(self) -> LockHolder:
        deadline = time.monotonic() + _HOLDER_WAIT_S
        while True:
            holder = read_holder(self.store) or LockHolder(None, None, None, None)
            if holder.pid is not None or time.monotonic() > deadline:
                return holder
            time.sleep(0.01)

    @staticmethod
    def _write_details(fd: int) -> None:
        info = {"pid": os.getpid(), "host": socket.gethostname(),
                "started_utc": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
                "command": _command_line()}
        data = (json.dumps(info) + "\n").encode("utf-8")
        try:
            os.ftruncate(fd, 0)
            os.lseek(fd, 0, os.SEEK_SET)
            os.write(fd, data)
        except OSError as exc:     # the details are informational; the lock is what counts
            logger.warning("could not write the holder's details into the lock file: %s", exc)

    def release(self) -> None:
        """Remove the lock file and drop the lock (nothing happens when it is not held)."""
        fd, self._fd = self._fd, None
        if fd is None:
            return
        try:
            os.unlink(self.path)              # while still locked: a waiter then retries
        except OSError as exc:
            logger.debug("removing the lock file %s: %s", self.path, exc)
        os.close(fd)                          # closing the file drops the lock

    def __enter__(self) -> "WriterLock":
        self.acquire()
        return self

    def __exit__(self, *exc: object) -> None:
        self.release()
