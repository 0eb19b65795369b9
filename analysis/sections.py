"""Report sections: the named parts of a study's report, each registered once.

A protocol lists the sections of its report by name in its ``[analysis]`` table, e.g.
``report = ["force-tracking"]``; :func:`handlab.analysis.report.write_report` writes one common
header and then the blocks of each listed section, in that order. A section is a function
``(ctx: ReportContext) -> list[Block]``. It is registered with a one-line description and the
trial kinds whose trials it reads, and it reads trials by kind only: it never asks which
protocol produced them, and it builds its tables from the levels present in the data and in
the protocol, so a protocol copied under a new id with other factor levels gets the same
report.

This module is light on purpose: it imports neither pandas, numpy, matplotlib nor scipy, so that
``handlab validate`` can check a protocol's section names quickly
(:func:`check_report_sections`). Each section is registered by a ``"module:function"`` target
that is imported only when the section runs.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from handlab.analysis.errors import AnalysisError
from handlab.analysis.render import Block

if TYPE_CHECKING:
    import pandas as pd

    from handlab.sessions.store import StoreReader

__all__ = ["ReportContext", "Section", "SectionFunction", "register_section", "get_section",
           "section_names", "sections", "run_section", "check_report_sections",
           "report_problem"]


@dataclass(frozen=True)
class ReportContext:
    """Everything a report section reads.

    Attributes
    ----------
    reader : sessions.store.StoreReader
        The open store.
    store_path : Path
        Where the store is (for messages).
    sessions : list of dict
        ``reader.sessions()``: every session of the store; they all ran the same protocol text.
    trials : DataFrame
        ``handlab.analysis.store_io.trials_table(reader, with_kind=True)``: the tidy trials table (one
        row per result row of a completed measurement attempt) with a last column ``kind``, the
        trial kind of the attempt the row comes from. Select a section's rows with
        :meth:`kind_rows`.
    attempts : DataFrame
        ``handlab.analysis.store_io.attempts_table(reader)``: every attempt of any kind and status.
    protocol : dict
        The protocol stored with the sessions, parsed from its TOML text (``tomllib`` types).
    out_dir : Path
        The report's folder; a section may write files next to the report (e.g. a CSV).
    fig_dir : Path
        ``out_dir / "figures"`` (created): where a section writes its figures; a figure block's
        ``src`` is relative to ``out_dir`` (``"figures/<name>.png"``).
    """

    reader: StoreReader
    store_path: Path
    sessions: list[dict[str, Any]]
    trials: pd.DataFrame
    attempts: pd.DataFrame
    protocol: dict[str, Any]
    out_dir: Path
    fig_dir: Path

    def kind_rows(self, *kinds: str) -> pd.DataFrame:
        """The rows of :attr:`trials` that come from trials of the given kinds (a copy)."""
        return self.trials[self.trials["kind"].isin(kinds)].copy()

    def trial_specs(self, kind: str) -> list[tuple[dict[str, Any], dict[str, Any]]]:
        """``(block, trial)`` tables of the protocol whose trial is of ``kind``, in order."""
        return [(b, t) for b in self.protocol.get("blocks", []) for t in b.get("trials", [])
                if t.get("kind") == kind]

    def factor_levels(self, kind: str, factor: str) -> list[Any]:
        """The levels of block factor ``factor`` over the blocks holding a ``kind`` trial, in
        protocol order, each once (a trial's own ``factor`` key counts as a level too)."""
        out: list[Any] = []
        for block, trial in self.trial_specs(kind):
            values = list(block.get("factors", {}).get(factor, []))
            if trial.get(factor) is not None:
                values.append(trial[factor])
            out += [v for v in values if v not in out]
        return out

    @property
    def several_sessions(self) -> bool:
        """Whether the store holds more than one session."""
        return len(self.sessions) > 1

    def label_subjects(self, rows: pd.DataFrame) -> pd.DataFrame:
        """``rows`` with ``subject`` as ``<session>/<subject>`` when the store holds several
        sessions (so that runs with the same subject ids stay apart), else unchanged."""
        if not self.several_sessions or rows.empty:
            return rows
        return rows.assign(subject=rows["session"] + "/" + rows["subject"])

    def subject_label(self, session: str, subject: str) -> str:
        """One subject as :meth:`label_subjects` names it."""
        return f"{session}/{subject}" if self.several_sessions else subject


#: What a section is: a function of the report context returning the section's blocks.
SectionFunction = Callable[[ReportContext], list[Block]]


@dataclass(frozen=True)
class Section:
    """A registered report section.

    Attributes
    ----------
    name : str
        The kebab-case name a protocol lists in ``[analysis] report``.
    description : str
        One line: what the section shows.
    kinds : tuple of str
        The trial kinds whose trials (rows, attempts, streams) the section reads.
    target : str or callable
        ``"package.module:function"``, imported when the section runs, or the function itself.
    metrics : tuple of str
        The per-trial metrics (``[analysis] metrics`` names) whose columns the section reads.
    """

    name: str
    description: str
    kinds: tuple[str, ...]
    target: str | SectionFunction
    metrics: tuple[str, ...] = ()

    def metric_problem(self, requested: Any, key: str) -> str | None:
        """What is wrong when the protocol's ``[analysis] metrics`` is ``requested`` (None:
        every metric), or None: the section needs a metric the list leaves out."""
        if not isinstance(requested, list | tuple):
            return None
        missing = [m for m in self.metrics if m not in requested]
        if not missing:
            return None
        return (f"{key}: report section {self.name!r} reads the metrics "
                f"{', '.join(self.metrics)}, but [analysis] metrics does not ask for "
                f"{', '.join(repr(m) for m in missing)}; add "
                f"{'it' if len(missing) == 1 else 'them'} to metrics or drop the section")

    def load(self) -> SectionFunction:
        """The section function (imports its module on first use)."""
        if callable(self.target):
            return self.target
        module, _, function = self.target.partition(":")
        return getattr(importlib.import_module(module), function)


_SECTIONS: dict[str, Section] = {}


def register_section(name: str, *, description: str, kinds: Sequence[str],
                     target: str | SectionFunction, metrics: Sequence[str] = ()) -> Section:
    """Register a report section under ``name`` (once).

    Parameters
    ----------
    name : str
        Kebab-case name, unique among the sections.
    description : str
        One line: what the section shows.
    kinds : sequence of str
        The trial kinds whose trials it reads (at least one).
    target : str or callable
        ``"package.module:function"`` (imported when the section runs, which keeps this
        registry free of heavy imports) or the section function itself.
    metrics : sequence of str
        The per-trial metrics whose columns the section reads (checked against a protocol's
        ``[analysis] metrics``).

    Returns
    -------
    Section

    Raises
    ------
    AnalysisError
        ``name`` is already registered, or ``kinds`` is empty, or ``target`` is a string that
        is not ``"module:function"``.
    """
    if name in _SECTIONS:
        raise AnalysisError(f"report section {name!r} is already registered (target "
                            f"{_SECTIONS[name].target!r}); register each section once, under a "
                            "name of its own")
    if isinstance(kinds, str) or not tuple(kinds):
        raise AnalysisError(f"report section {name!r}: 'kinds' must name at least one trial "
                            f"kind, but got {kinds!r}")
    if isinstance(target, str) and (":" not in target or target.startswith(":")
                                    or target.endswith(":")):
        raise AnalysisError(f"report section {name!r}: target must be 'module:function', but "
                            f"got {target!r}")
    section = Section(name=name, description=description, kinds=tuple(kinds), target=target,
                      metrics=tuple(metrics))
    _SECTIONS[name] = section
    return section


def section_names() -> list[str]:
    """The registered section names, sorted."""
    return sorted(_SECTIONS)


def sections() -> list[Section]:
    """The registered sections, sorted by name."""
    return [_SECTIONS[n] for n in section_names()]


def _unknown(key: str, name: str) -> str:
    from handlab.protocols.errors import did_you_mean

    allowed = ", ".join(repr(n) for n in section_names())
    return (f"{key}: unknown report section {name!r}. Allowed values are {allowed}."
            + did_you_mean(name, section_names()))


def get_section(name: str, key: str = "section") -> Section:
    """The section registered as ``name``.

    Raises
    ------
    AnalysisError
        No section of that name; the message names ``key``, the value, the registered names
        and the nearest one.
    """
    if name not in _SECTIONS:
        raise AnalysisError(_unknown(key, name))
    return _SECTIONS[name]


def run_section(name: str, ctx: ReportContext) -> list[Block]:
    """The blocks of section ``name`` for the report context ``ctx``."""
    return list(get_section(name).load()(ctx))


def report_problem(report: Any, key: str = "analysis.report") -> str | None:
    """What is wrong with a list of section names, or None.

    Parameters
    ----------
    report : Any
        The value of ``[analysis] report``: expected a list of registered section names, each
        listed once.
    key : str
        Its key path, used in the message (entries are ``key[i]``).

    Returns
    -------
    str or None
        The message for the first problem found: not a list, an entry that is not a string,
        an unknown name (with the registered names and the nearest one) or a repeated name.
    """
    if isinstance(report, str) or not isinstance(report, list | tuple):
        return (f"{key} must be a list of report section names, e.g. "
                f"{key.rsplit('.', 1)[-1]} = [\"<section>\", ...], but got {report!r} "
                f"({type(report).__name__}) instead")
    seen: dict[str, int] = {}
    for i, name in enumerate(report):
        if not isinstance(name, str):
            return (f"{key}[{i}] must be a report section name (a string), but got {name!r} "
                    f"({type(name).__name__}) instead")
        if name not in _SECTIONS:
            return _unknown(f"{key}[{i}]", name)
        if name in seen:
            return (f"{key}[{i}]: report section {name!r} is already listed as "
                    f"{key}[{seen[name]}]; list each section once")
        seen[name] = i
    return None


def check_report_sections(report: list[str], path: str | Path | None = None, *,
                          kinds: Sequence[str] | None = None,
                          metrics: Sequence[str] | None = None) -> None:
    """Check a protocol's ``[analysis] report`` list (for ``handlab validate``).

    Parameters
    ----------
    report : list of str
        The section names, in report order.
    path : str or Path or None
        The protocol file, named in the error.
    kinds : sequence of str, optional
        The protocol's trial kinds: each section must read at least one of them.
    metrics : sequence of str, optional
        The protocol's ``[analysis] metrics`` (None: every metric): each section's metrics
        must be among them.

    Raises
    ------
    handlab.protocols.errors.ProtocolError
        The list is not a list of strings, names a section that is not registered (the message
        names ``analysis.report[i]``, the bad value, the registered names and the nearest
        one), lists a section twice, names a section that reads none of the protocol's trial
        kinds, or one that reads a metric ``[analysis] metrics`` leaves out.
    """
    problem = report_problem(report)
    for i, name in enumerate(report if problem is None else ()):
        section, key = _SECTIONS[name], f"analysis.report[{i}]"
        if kinds is not None and not set(section.kinds) & set(kinds):
            problem = (f"{key}: report section {name!r} reads trials of kind "
                       f"{' or '.join(repr(k) for k in section.kinds)}, which this protocol "
                       f"does not have (its trial kinds: {', '.join(kinds)})")
        problem = problem or section.metric_problem(metrics, key)
        if problem is not None:
            break
    if problem is not None:
        from handlab.protocols.errors import ProtocolError

        raise ProtocolError(problem, path)


# -- the sections ---------------------------------------------------------------------------------

register_section(
    "force-tracking",
    description="Force-level tracking: metric definitions, the per object x level table, one "
                "repeated-measures ANOVA per [analysis] anova entry, a summary and the force "
                "figures.",
    kinds=("track-force-levels",),
    target="handlab.analysis.report_force:force_tracking_section",
    metrics=("settling-time", "sse", "level-force"))
register_section(
    "reach-targets",
    description="Target acquisition: metrics per decoder with paired tests across subjects, "
                "the per-target acquisition map and cursor paths.",
    kinds=("reach-target",),
    target="handlab.analysis.report_cursor:target_acquisition_section",
    metrics=("acquisition-rate", "completion-time", "path-efficiency", "overshoot",
             "throughput"))
register_section(
    "posture-balance",
    description="Balance test: the cursor's mean distance from the origin per forearm angle, "
                "compensation off and on, with paired tests and a figure.",
    kinds=("hold-posture",),
    target="handlab.analysis.report_cursor:balance_section",
    metrics=("hold-distance",))
register_section(
    "glove-assistance",
    description="Assist-as-needed glove: estimator calibration and comparison (RBF vs BP), "
                "inter-session verification, reference forces and the assisted grasps.",
    kinds=("estimator-calibration", "grasp-estimate", "reference-force", "aan-grasp"),
    target="handlab.analysis.report_glove:aan_grasp_section",
    metrics=("mse", "assist-share", "reference-force", "estimated-force"))
register_section(
    "esf-success-ratios",
    description="Grasp success ratio per object and feedback condition for the healthy and the "
                "amputee group, per subject, with paired tests across objects.",
    kinds=("esf-grasp",),
    target="handlab.analysis.report_esf:esf_success_ratios_section",
    metrics=("success-ratio",))
register_section(
    "gesture-accuracy",
    description="Gesture recognition: methods, the classifier's training and testing accuracy, "
                "trial and sample accuracy per user and gesture, and the confusion matrix.",
    kinds=("gesture-calibration", "gesture"),
    target="handlab.analysis.report_gesture:gesture_accuracy_section",
    metrics=("accuracy", "confusion-matrix"))
register_section(
    "gripper-commands",
    description="The gripper commands the recognised gestures asked for: sent and held back by "
                "the rate limit.",
    kinds=("gesture",),
    target="handlab.analysis.report_gesture:gripper_commands_section",
    metrics=("gripper-commands",))
register_section(
    "motion-patterns",
    description="Motion-pattern SVM: success ratios per pattern in the Table 6 layout, across "
                "sessions, the grid-searched SVM parameters, figures and success_ratios.csv.",
    kinds=("motion-pattern-svm",),
    target="handlab.analysis.report_patterns:motion_patterns_section",
    metrics=("success-ratio", "svm-parameters"))
