"""Errors of the data-set readers."""

from __future__ import annotations

from handlab.analysis.errors import AnalysisError

__all__ = ["DatasetError"]


class DatasetError(AnalysisError):
    """A data set is missing, incomplete or malformed, or a parameter does not fit it.

    The message names the folder or file, what was found and what was expected.
    """
