"""What the command line writes, without the progress lines of long exports and reports.

``export`` and ``report`` write ``export: 5/14 sim-01 #4 · elapsed 0:01`` lines on standard
error when they take more than a second (:class:`handlab.sessions.progress.StepProgress`),
which depends on the machine's load; tests that require an otherwise silent standard error
compare :func:`without_progress` of it.
"""

from __future__ import annotations

import re

__all__ = ["PROGRESS_LINE", "without_progress"]

#: One progress line of a long export or report.
PROGRESS_LINE = re.compile(r"^(export|report): \d+/\d+( \S.*)? · elapsed \d+:\d\d(:\d\d)?$")


def without_progress(text: str) -> str:
    """``text`` without its progress lines."""
    return "".join(line for line in text.splitlines(keepends=True)
                   if not PROGRESS_LINE.match(line.rstrip("\n")))
