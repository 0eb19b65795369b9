"""A short variant of the force-level-tracking session for tests that run the runner.

8 s levels and 2 s rests instead of 100 s and 600 s; calibration kept; 2 simulated subjects.
"""

from __future__ import annotations

import textwrap
from collections.abc import Sequence
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
LIBRARY_PROTOCOL = ROOT / "protocols" / "library" / "force-level-tracking.toml"
EXAMPLE_SESSION = ROOT / "sessions" / "examples" / "force-tracking-dry-run.toml"
SESSION_TEMPLATE = Path(__file__).resolve().parent / "data" / "sessions" / "short-session.toml"
SHORTEN = [("level_duration_s = 100", "level_duration_s = 8"),
           ("rest_after_s = 600", "rest_after_s = 2")]


def replace_once(text: str, old: str, new: str) -> str:
    if text.count(old) != 1:
        raise AssertionError(f"{old!r} should occur exactly once")
    return text.replace(old, new)


def short_protocol_text() -> str:
    text = LIBRARY_PROTOCOL.read_text()
    for old, new in SHORTEN:
        text = replace_once(text, old, new)
    return text


def write_short_session(folder: Path, name: str = "session.toml",
                        edits: Sequence[tuple[str, str]] = (), append: str = "") -> Path:
    """The session template in ``folder`` with the short protocol next to it (absolute path)."""
    folder.mkdir(parents=True, exist_ok=True)
    proto = folder / "short-protocol.toml"
    if not proto.exists():
        proto.write_text(short_protocol_text())
    text = replace_once(SESSION_TEMPLATE.read_text(), "@PROTOCOL@", str(proto))
    for old, new in edits:
        text = replace_once(text, old, new)
    path = folder / name
    path.write_text(text + append)
    return path


def library_session(path: Path, protocol: str, devices: str, *, subject: str = "sim-01",
                    simulated: bool = True, extra: str = "") -> Path:
    """Write a one-subject session script at ``path`` for the library protocol ``protocol``
    (its file stem), binding the roles with the TOML lines ``devices``, followed by ``extra``
    (e.g. a ``[schedule]`` table). The session id is the file stem."""
    path.write_text(textwrap.dedent(f"""\
        [session]
        id = "{path.stem}"
        study = "{protocol}"
        protocol = "{ROOT / 'protocols' / 'library' / (protocol + '.toml')}"
        [subjects]
        ids = ["{subject}"]
        simulated = {str(simulated).lower()}
        [devices]
        """) + textwrap.dedent(devices) + extra)
    return path
