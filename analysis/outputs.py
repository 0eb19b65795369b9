"""Output folders that are complete or absent: exports and reports are written atomically.

An export or a report is written into a temporary folder beside its target
(``.<name>.partial-<pid>-<token>``), closed with a manifest, then renamed into place. A process
killed midway leaves only the temporary folder, which no reader takes for a finished output
and which the next writer of that target removes; the target itself is either absent, the
previous finished output, or the new finished output.

The manifest, ``.handlab-output.json`` in the finished folder, names what wrote the folder
(``export`` or ``report``, the handlab version) and lists every file with its size and SHA-256,
so a copy of the folder can be checked with :func:`check_output`. It holds no wall-clock time:
the same store gives the same manifest.

Replacing a finished output (``overwrite``) renames the old folder aside
(``.<name>.old-<pid>-<token>``), renames the new one into place and removes the old one: at no
moment does the target hold a mixture of the two. A folder that is neither empty nor a finished
output of the same kind is never replaced (it may hold the user's own files).
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import logging
import os
import secrets
import shutil
from collections.abc import Iterator
from pathlib import Path

from handlab.analysis.errors import AnalysisError

__all__ = ["MANIFEST", "atomic_output", "check_output", "read_manifest"]

logger = logging.getLogger(__name__)

#: File name of the manifest in a finished output folder.
MANIFEST = ".handlab-output.json"
_FORMAT = 1
_KINDS = ("export", "report", "bids", "power")
#: What a finished folder of each kind held before manifests were written: such a folder is
#: recognised as an earlier output and may be replaced.
_LEGACY_CONTENT = {
    "export": {"trials.csv", "attempts.csv", "trials.tsv", "attempts.tsv", "streams"},
    "report": {"report.html", "report.md", "figures"},
}


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("handlab")
    except PackageNotFoundError:   # a source tree that is not installed
        return "unknown"


def read_manifest(folder: str | Path) -> dict | None:
    """The manifest of a finished output folder, or None when it has none (or an unreadable one)."""
    path = Path(folder) / MANIFEST
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    if not isinstance(doc, dict) or doc.get("kind") not in _KINDS:
        return None
    return doc


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _files(folder: Path) -> list[Path]:
    return sorted(p for p in folder.rglob("*") if p.is_file() and p.name != MANIFEST)


def _write_manifest(folder: Path, kind: str) -> None:
    files = {p.relative_to(folder).as_posix(): {"bytes": p.stat().st_size, "sha256": _sha256(p)}
             for p in _files(folder)}
    doc = {"kind": kind, "format": _FORMAT, "handlab": _version(), "files": files}
    path = folder / MANIFEST
    with open(path, "w", encoding="utf-8") as fh:
        fh.write(json.dumps(doc, indent=1, sort_keys=True) + "\n")
        fh.flush()
        os.fsync(fh.fileno())


def check_output(folder: str | Path) -> list[str]:
    """Problems of a finished output folder: missing, changed or unlisted files (empty: intact).

    Raises
    ------
    AnalysisError
        ``folder`` holds no manifest (it is not a finished handlab output).
    """
    folder = Path(folder)
    doc = read_manifest(folder)
    if doc is None:
        raise AnalysisError(f"{str(folder)!r} holds no {MANIFEST}: it is not a finished handlab "
                            "output (or was written before outputs had manifests)")
    problems = []
    listed = doc.get("files", {})
    for rel, facts in sorted(listed.items()):
        path = folder / rel
        if not path.is_file():
            problems.append(f"{rel}: missing")
        elif path.stat().st_size != facts.get("bytes") or _sha256(path) != facts.get("sha256"):
            problems.append(f"{rel}: changed since it was written")
    for path in _files(folder):
        rel = path.relative_to(folder).as_posix()
        if rel not in listed:
            problems.append(f"{rel}: not part of the output")
    return problems


def _pid_alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:   # another user's live process
        return True
    return True


def _remove_leftovers(target: Path) -> None:
    """Remove temporary folders beside ``target`` left by writers that no longer run."""
    parent = target.parent
    if not parent.is_dir():
        return
    for prefix in (f".{target.name}.partial-", f".{target.name}.old-"):
        for path in parent.glob(prefix + "*"):
            pid_text = path.name[len(prefix):].split("-", 1)[0]
            if pid_text.isdigit() and not _pid_alive(int(pid_text)) and path.is_dir():
                logger.info("removing %s, left by an interrupted writer", path)
                shutil.rmtree(path, ignore_errors=True)


def _check_target(target: Path, kind: str, overwrite: bool, option: str) -> bool:
    """Whether ``target`` holds an output to replace; AnalysisError when it may not be written."""
    if target.exists() and not target.is_dir():
        raise AnalysisError(f"{str(target)!r} is a file; expected a folder (existing or new) for "
                            f"the {kind}")
    if not target.is_dir():
        return False
    content = {p.name for p in target.iterdir()}
    if not content:
        return False
    doc = read_manifest(target)
    legacy = doc is None and kind in _LEGACY_CONTENT and content <= _LEGACY_CONTENT[kind]
    if doc is None and not legacy:
        raise AnalysisError(
            f"{str(target)!r} is not empty and is not a finished handlab {kind} (it holds "
            f"{', '.join(sorted(content)[:5])}{', ...' if len(content) > 5 else ''}); write the "
            f"{kind} into a new or empty folder")
    if doc is not None and doc["kind"] != kind:
        article = "an" if kind[0] in "aeiou" else "a"
        raise AnalysisError(f"{str(target)!r} holds a handlab {doc['kind']}, not {article} "
                            f"{kind}; write the {kind} into a new or empty folder")
    if not overwrite:
        raise AnalysisError(f"{str(target)!r} already holds a finished {kind}; write into a new "
                            f"or empty folder, or pass {option} to replace it")
    return True


@contextlib.contextmanager
def atomic_output(target: str | Path, *, kind: str, overwrite: bool = False,
                  option: str = "overwrite=True") -> Iterator[Path]:
    """Yield a temporary folder to write an output into; rename it to ``target`` when the block
    ends without an error (the temporary folder is removed when it raises).

    Parameters
    ----------
    target : str or Path
        The finished output's folder. It may be missing or empty; a finished output of the same
        ``kind`` in it is replaced only with ``overwrite``.
    kind : {"export", "report", "bids"}
        What is written (recorded in the manifest).
    overwrite : bool, default False
        Replace a finished output of the same kind in ``target``.
    option : str
        How the caller's user asks for ``overwrite`` (named in the error message).

    Raises
    ------
    AnalysisError
        ``target`` is a file, a non-empty folder that is not a finished output of this kind, or
        a finished output and ``overwrite`` is False.
    OSError
        The folder cannot be written (full disk, read-only folder); nothing of the target changes.
    """
    if kind not in _KINDS:
        raise AnalysisError(f"kind={kind!r} is not valid; expected one of {', '.join(_KINDS)}")
    target = Path(target).absolute()
    replace = _check_target(target, kind, overwrite, option)
    target.parent.mkdir(parents=True, exist_ok=True)
    _remove_leftovers(target)
    token = f"{os.getpid()}-{secrets.token_hex(4)}"
    tmp = target.parent / f".{target.name}.partial-{token}"
    tmp.mkdir()
    try:
        yield tmp
        _write_manifest(tmp, kind)
        if replace:
            old = target.parent / f".{target.name}.old-{token}"
            os.rename(target, old)
            try:
                os.rename(tmp, target)
            except OSError:
                os.rename(old, target)    # put the finished output back
                raise
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.rename(tmp, target)     # rename(2) replaces an empty folder
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
