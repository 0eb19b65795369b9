"""Errors raised by the analysis package."""

from __future__ import annotations

from handlab.models.errors import HandlabError

__all__ = ["AnalysisError"]


class AnalysisError(HandlabError, ValueError):
    """The data or a parameter cannot be analysed as asked.

    Raised by the metrics, the figures, the exports, the reports and the store readers of
    :mod:`handlab.analysis` when a parameter is out of range, a table lacks a column, or what
    a store holds cannot give the result asked for. Its subclasses are
    :class:`~handlab.analysis.stats.StatsError` (statistical tests) and
    :class:`~handlab.analysis.datasets.errors.DatasetError` (data-set readers). The message
    names the parameter, attempt or file, the bad value and what was expected.
    """
