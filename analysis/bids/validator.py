"""Run the official BIDS validator (the Deno implementation, PyPI ``bids-validator-deno``) on
an exported dataset and summarise what it found."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from handlab.analysis.errors import AnalysisError

__all__ = ["ValidatorResult", "run_validator", "validator_command"]


@dataclass(frozen=True)
class ValidatorResult:
    """The validator's issues: ``errors`` and ``warnings`` as ``(code, count, example
    location)``, its ``version`` and the BIDS schema version it checked against."""

    errors: list[tuple[str, int, str]] = field(default_factory=list)
    warnings: list[tuple[str, int, str]] = field(default_factory=list)
    version: str = ""
    schema_version: str = ""

    def summary(self) -> str:
        """One line per issue code: ``ERROR CODE xN (location)``, then the totals."""
        lines = [f"{lvl} {code} x{n} ({where})" for lvl, items in
                 (("ERROR", self.errors), ("WARNING", self.warnings))
                 for code, n, where in items]
        lines.append(f"{sum(n for _, n, _ in self.errors)} errors, "
                     f"{sum(n for _, n, _ in self.warnings)} warnings (bids-validator "
                     f"{self.version}, schema {self.schema_version})")
        return "\n".join(lines)


def validator_command() -> list[str]:
    """The validator's command line: ``bids-validator-deno`` beside this Python, or on PATH.

    Raises
    ------
    AnalysisError
        The validator is not installed.
    """
    beside = Path(sys.executable).with_name("bids-validator-deno")
    if beside.exists():
        return [str(beside)]
    found = shutil.which("bids-validator-deno")
    if found is None:
        raise AnalysisError("the BIDS validator is not installed: pip install "
                            "bids-validator-deno (or pip install -e '.[test]')")
    return [found]


def _group(issues: list[dict[str, Any]]) -> list[tuple[str, int, str]]:
    counts = Counter(i.get("code", "?") for i in issues)
    first: dict[str, str] = {}
    for i in issues:
        first.setdefault(i.get("code", "?"), str(i.get("location", "")))
    return [(code, n, first[code]) for code, n in sorted(counts.items())]


def run_validator(dataset: str | Path, *, timeout_s: float = 300.0) -> ValidatorResult:
    """Validate ``dataset`` with the official BIDS validator (every TSV row checked).

    Raises
    ------
    AnalysisError
        The validator is missing, does not finish within ``timeout_s`` or prints no JSON.
    """
    cmd = [*validator_command(), "--format", "json", "--max-rows", "-1", str(dataset)]
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s,
                              check=False)
    except subprocess.TimeoutExpired:
        raise AnalysisError(f"the BIDS validator did not finish within {timeout_s:g} s on "
                            f"{dataset}") from None
    try:
        report = json.loads(proc.stdout)
    except json.JSONDecodeError:
        raise AnalysisError(f"the BIDS validator printed no JSON report for {dataset} (exit "
                            f"{proc.returncode}): {proc.stderr.strip()[-500:]}") from None
    issues = report.get("issues", {}).get("issues", [])
    errors = [i for i in issues if i.get("severity") == "error"]
    warnings = [i for i in issues if i.get("severity") == "warning"]
    summary = report.get("summary", {})
    return ValidatorResult(_group(errors), _group(warnings),
                           str(summary.get("validatorVersion", "") or _installed_version()),
                           str(summary.get("schemaVersion", "")))


def _installed_version() -> str:
    """The version of the installed ``bids-validator-deno`` (its JSON report has none)."""
    from importlib import metadata

    try:
        return metadata.version("bids-validator-deno")
    except metadata.PackageNotFoundError:
        return "unknown version"
