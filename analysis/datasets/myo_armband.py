"""Reader of the Myo armband evaluation data set (Côté-Allard et al., IEEE TNSRE 27(4), 2019).

Real surface EMG from a Thalmic Labs Myo armband (8 channels, 200 Hz), 18 able-bodied subjects
(``Female0-1``, ``Male0-15``), the evaluation subset of UlysseCoteAllard/MyoArmbandDataset.
Layout::

    <root>/<subject>/<session>/classe_<i>.dat      session in training0, Test0, Test1
                                                   i = 0..27

Each file is one 5 s recording of one gesture, raw little-endian int16, channel-interleaved:
``np.fromfile(path, dtype="<i2").reshape(-1, 8)`` gives (samples, 8), about 1000 samples, in
the armband's raw units (its 8-bit ADC counts, -128..127). Gesture = ``i % 7``, so each session
cycles four times over the seven gestures (:data:`GESTURES`); ``i // 7`` is the cycle.
"""

from __future__ import annotations

import logging
import re
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from handlab.models.checks import did_you_mean

from .errors import DatasetError

__all__ = [
    "GESTURES",
    "N_CHANNELS",
    "N_FILES",
    "RATE_HZ",
    "SESSIONS",
    "MyoRecording",
    "MyoArmbandData",
    "read_myo_armband",
]

logger = logging.getLogger(__name__)

#: Sessions of every subject, in recording order.
SESSIONS: tuple[str, ...] = ("training0", "Test0", "Test1")
#: Gesture names by label (label = i % 7 of ``classe_<i>.dat``).
GESTURES: tuple[str, ...] = (
    "neutral",
    "radial deviation",
    "wrist flexion",
    "ulnar deviation",
    "wrist extension",
    "hand close",
    "hand open",
)
#: Files per session: ``classe_0.dat`` .. ``classe_27.dat`` (4 cycles of 7 gestures).
N_FILES = 28
#: EMG channels of the Myo armband.
N_CHANNELS = 8
#: EMG sampling rate of the Myo armband, Hz.
RATE_HZ = 200.0

_FILE_RE = re.compile(r"^classe_(.*)\.dat$")
_BYTES_PER_SAMPLE = 2 * N_CHANNELS  # int16 x 8 channels


@dataclass(frozen=True)
class MyoRecording:
    """One 5 s recording of one gesture.

    Attributes
    ----------
    subject : str
        Subject folder name, e.g. ``"Male0"``.
    session : str
        One of :data:`SESSIONS`.
    index : int
        ``i`` of ``classe_<i>.dat``, 0..27.
    emg : ndarray, shape (n_samples, 8), int16
        Raw EMG (armband units), read-only.
    path : Path
        The file it was read from.
    """

    subject: str
    session: str
    index: int
    emg: np.ndarray = field(repr=False)
    path: Path

    @property
    def gesture(self) -> int:
        """Gesture label ``index % 7`` (see :data:`GESTURES`)."""
        return self.index % len(GESTURES)

    @property
    def gesture_name(self) -> str:
        """Name of the gesture, e.g. ``"wrist flexion"``."""
        return GESTURES[self.gesture]

    @property
    def cycle(self) -> int:
        """Repetition of the gesture within the session, ``index // 7``, 0..3."""
        return self.index // len(GESTURES)


@dataclass(frozen=True)
class MyoArmbandData:
    """Recordings of the Myo armband evaluation set, as read by :func:`read_myo_armband`.

    Attributes
    ----------
    root : Path
        Folder of the data set.
    recordings : tuple of MyoRecording
        Ordered by subject (in the order asked for, or else the natural order Female0,
        Female1, Male0, Male1, Male2, ..., Male15), then session (:data:`SESSIONS` order),
        then file index.
    """

    root: Path
    recordings: tuple[MyoRecording, ...] = field(repr=False)

    @property
    def subjects(self) -> tuple[str, ...]:
        """Subject names, in order."""
        return tuple(dict.fromkeys(r.subject for r in self.recordings))

    @property
    def sessions(self) -> tuple[str, ...]:
        """Session names read, in :data:`SESSIONS` order."""
        return tuple(dict.fromkeys(r.session for r in self.recordings))

    def session(self, subject: str, session: str) -> tuple[MyoRecording, ...]:
        """The 28 recordings of one session, by file index.

        Parameters
        ----------
        subject : str
            One of :attr:`subjects`.
        session : str
            One of :attr:`sessions`.

        Returns
        -------
        tuple of MyoRecording
            ``N_FILES`` recordings, ``index`` 0..27.
        """
        for param, value, read in (("subject", subject, self.subjects),
                                   ("session", session, self.sessions)):
            if value not in read:
                raise DatasetError(
                    f"Invalid value for the '{param}' parameter: {value!r} was not read; read "
                    f"{param}s are {', '.join(read)}.{did_you_mean(value, read)}"
                )
        return tuple(r for r in self.recordings if r.subject == subject and r.session == session)

    def to_frame(self) -> pd.DataFrame:
        """One row per recording.

        Returns
        -------
        DataFrame
            Columns ``subject`` (str), ``session`` (str), ``index`` (int, 0..27),
            ``gesture`` (int, 0..6), ``gesture_name`` (str), ``cycle`` (int, 0..3),
            ``n_samples`` (int), ``duration_s`` (float, n_samples / 200 Hz), ``path`` (str).
        """
        return pd.DataFrame(
            {
                "subject": [r.subject for r in self.recordings],
                "session": [r.session for r in self.recordings],
                "index": [r.index for r in self.recordings],
                "gesture": [r.gesture for r in self.recordings],
                "gesture_name": [r.gesture_name for r in self.recordings],
                "cycle": [r.cycle for r in self.recordings],
                "n_samples": [r.emg.shape[0] for r in self.recordings],
                "duration_s": [r.emg.shape[0] / RATE_HZ for r in self.recordings],
                "path": [str(r.path) for r in self.recordings],
            }
        )


# --------------------------------------------------------------------------- reading


def _natural_key(name: str) -> list[Any]:
    """Sort key that puts Male2 before Male10."""
    return [int(part) if part.isdigit() else part for part in re.split(r"(\d+)", name)]


def _check_names(param: str, value: Any, allowed: Sequence[str], where: str) -> tuple[str, ...]:
    """Return ``value`` as a tuple of names from ``allowed`` or raise, echoing the bad name."""
    if isinstance(value, str) or not isinstance(value, Sequence):
        raise DatasetError(
            f"Invalid value for the '{param}' parameter: expected a list of names such as "
            f"[{allowed[0]!r}] (or None for all), but got {value!r}"
        )
    names = tuple(value)
    if not names:
        raise DatasetError(f"Invalid value for the '{param}' parameter: the list is empty")
    for name in names:
        if name not in allowed:
            hint = did_you_mean(name, allowed) if isinstance(name, str) else ""
            raise DatasetError(
                f"Invalid value for the '{param}' parameter: {name!r} is not in {where}; "
                f"allowed: {', '.join(allowed)}.{hint}"
            )
    if len(set(names)) != len(names):
        raise DatasetError(
            f"Invalid value for the '{param}' parameter: {list(names)!r} repeats a name"
        )
    return names


def _read_file(path: Path) -> np.ndarray:
    """One ``classe_<i>.dat`` as a read-only int16 array (n_samples, 8)."""
    size = path.stat().st_size
    if size == 0:
        raise DatasetError(f"{path}: the file is empty (expected about 1000 samples x 8 channels)")
    if size % _BYTES_PER_SAMPLE:
        raise DatasetError(
            f"{path}: {size} bytes is not a whole number of samples (each sample is 8 channels "
            f"x int16 = {_BYTES_PER_SAMPLE} bytes; {size % _BYTES_PER_SAMPLE} bytes left over): "
            "the file is truncated or not a Myo armband recording"
        )
    emg = np.fromfile(path, dtype="<i2").reshape(-1, N_CHANNELS)
    emg.flags.writeable = False
    return emg


def _read_session(folder: Path, subject: str, session: str) -> list[MyoRecording]:
    if not folder.is_dir():
        raise DatasetError(
            f"{folder}: session folder not found (every subject folder must hold "
            f"{', '.join(SESSIONS)})"
        )
    found: dict[int, Path] = {}
    for path in folder.iterdir():
        match = _FILE_RE.match(path.name)
        if match is None:
            continue  # e.g. .DS_Store: not part of the data set
        text = match.group(1)
        if not text.isdigit() or int(text) >= N_FILES:
            raise DatasetError(
                f"{path}: unexpected file name (expected classe_0.dat .. classe_{N_FILES - 1}.dat)"
            )
        found[int(text)] = path
    missing = [f"classe_{i}.dat" for i in range(N_FILES) if i not in found]
    if missing:
        shown = ", ".join(missing[:5])
        if len(missing) > 5:
            shown += f" and {len(missing) - 5} more"
        raise DatasetError(
            f"{folder}: expected {N_FILES} files classe_0.dat .. classe_{N_FILES - 1}.dat, "
            f"found {len(found)}; missing {shown}"
        )
    return [
        MyoRecording(subject=subject, session=session, index=i, emg=_read_file(found[i]),
                     path=found[i])
        for i in range(N_FILES)
    ]


def read_myo_armband(
    root: Path | str,
    subjects: Sequence[str] | None = None,
    sessions: Sequence[str] = SESSIONS,
) -> MyoArmbandData:
    """Read the Myo armband evaluation set.

    Parameters
    ----------
    root : Path or str
        Folder holding one folder per subject (``Female0``, ..., ``Male15``).
    subjects : sequence of str or None, default=None
        Subject folders to read; None reads every subject folder in ``root``.
    sessions : sequence of str, default=SESSIONS
        Sessions to read, from :data:`SESSIONS`.

    Returns
    -------
    MyoArmbandData
        ``len(subjects) x len(sessions) x 28`` recordings.

    Raises
    ------
    DatasetError
        When ``root``, a subject or session folder or a file is missing, a file name is
        unexpected, or a file is empty or not a whole number of 8-channel int16 samples.
        The message names the path.

    Examples
    --------
    >>> data = read_myo_armband("../shared/data/myo-armband-evaluation",
    ...                         subjects=["Male0"])                    # doctest: +SKIP
    >>> data.session("Male0", "Test0")[9].gesture_name               # doctest: +SKIP
    'wrist flexion'
    """
    root = Path(root)
    if not root.is_dir():
        what = "is not a folder" if root.exists() else "does not exist"
        raise DatasetError(
            f"Myo armband data set not found: {root} {what} (expected a folder with one "
            "folder per subject, Female0 .. Male15)"
        )
    present = sorted(
        (p.name for p in root.iterdir() if p.is_dir() and not p.name.startswith(".")),
        key=_natural_key,
    )
    if not present:
        raise DatasetError(
            f"{root}: no subject folders found (expected Female0 .. Male15, each with "
            f"{', '.join(SESSIONS)})"
        )
    wanted = tuple(present) if subjects is None else _check_names(
        "subjects", subjects, present, f"{root}")
    chosen_sessions = _check_names("sessions", sessions, SESSIONS, "the data set's sessions")
    chosen_sessions = tuple(s for s in SESSIONS if s in chosen_sessions)
    recordings: list[MyoRecording] = []
    for subject in wanted:
        for session in chosen_sessions:
            recordings.extend(_read_session(root / subject / session, subject, session))
    logger.info("read %d Myo armband recordings (%d subjects x %d sessions) from %s",
                len(recordings), len(wanted), len(chosen_sessions), root)
    return MyoArmbandData(root=root, recordings=tuple(recordings))
