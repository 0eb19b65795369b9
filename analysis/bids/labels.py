"""BIDS labels for handlab names, and the TSV/JSON writing helpers of the BIDS export.

A BIDS label (``sub-<label>``, ``ses-<label>``, ``task-<label>``, ``recording-<label>``) is
letters and digits only. handlab ids also use ``-`` and ``_``, which are dropped
(``sim-01`` -> ``sim01``, ``force-tracking-dry-run`` -> ``forcetrackingdryrun``); two ids of
one kind that give the same label are an error, never merged.
"""

from __future__ import annotations

import gzip
import json
import math
import re
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

from handlab.analysis.errors import AnalysisError

__all__ = ["bids_label", "LabelMap", "tsv_value", "write_tsv", "write_json", "write_tsv_gz"]

_NOT_ALNUM = re.compile(r"[^A-Za-z0-9]")


def bids_label(what: str, name: str) -> str:
    """``name`` as a BIDS label (letters and digits only).

    Raises
    ------
    AnalysisError
        ``name`` holds no letter or digit.
    """
    label = _NOT_ALNUM.sub("", name)
    if not label:
        raise AnalysisError(f"{what} {name!r} has no letter or digit, so it cannot be a BIDS "
                            "label (BIDS labels are letters and digits)")
    return label


class LabelMap:
    """handlab names of one kind (subjects, sessions...) and their BIDS labels, one to one."""

    def __init__(self, what: str) -> None:
        self.what = what
        self._labels: dict[str, str] = {}
        self._names: dict[str, str] = {}

    def __call__(self, name: str) -> str:
        """The label of ``name`` (made on first use); an AnalysisError when another name
        already has that label."""
        if name in self._labels:
            return self._labels[name]
        label = bids_label(self.what, name)
        other = self._names.get(label.lower())
        if other is not None:
            raise AnalysisError(f"{self.what}s {other!r} and {name!r} both give the BIDS label "
                                f"{label!r} (BIDS labels keep letters and digits only); rename "
                                "one of them in its session script")
        self._labels[name] = label
        self._names[label.lower()] = name
        return label

    def items(self) -> list[tuple[str, str]]:
        """(handlab name, BIDS label) pairs in the order first seen."""
        return list(self._labels.items())


def tsv_value(value: Any) -> str:
    """One TSV field: ``n/a`` for None and nan, JSON for lists and dicts, tabs and line ends
    replaced by spaces, floats as their shortest round-trip text."""
    if value is None:
        return "n/a"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return "n/a" if math.isnan(value) else repr(value)
    if isinstance(value, (dict, list, tuple)):
        text = json.dumps(value, sort_keys=True, default=str)
    else:
        text = str(value)
    return re.sub(r"[\t\r\n]+", " ", text) if text != "" else "n/a"


def write_tsv(path: Path, columns: Sequence[str], rows: Iterable[Sequence[Any]]) -> Path:
    """A TSV file with a header row; every value through :func:`tsv_value`."""
    lines = ["\t".join(columns)]
    lines += ["\t".join(tsv_value(v) for v in row) for row in rows]
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(("\n".join(lines) + "\n").encode("utf-8"))
    return path


def write_tsv_gz(path: Path, rows: Iterable[Sequence[float]]) -> Path:
    """A headerless gzipped TSV of numbers (BIDS ``physio``), reproducible (``mtime=0``)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "wb") as raw, gzip.GzipFile(filename="", mode="wb", fileobj=raw, mtime=0,
                                                 compresslevel=1) as gz:
        block: list[str] = []
        for row in rows:
            block.append("\t".join(tsv_value(float(v)) for v in row))
            if len(block) >= 20_000:
                gz.write(("\n".join(block) + "\n").encode("ascii"))
                block = []
        if block:
            gz.write(("\n".join(block) + "\n").encode("ascii"))
    return path


def write_json(path: Path, data: dict[str, Any]) -> Path:
    """A JSON sidecar, keys in the order given, UTF-8, indented."""
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(data, indent=2, ensure_ascii=False, default=str) + "\n",
                    encoding="utf-8")
    return path
