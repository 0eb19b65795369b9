"""The tests a power analysis repeats: what each report section decides, on per-subject values.

A protocol's ``[analysis] report`` names its report sections; each section that decides
something across subjects has a builder here, registered under the section's name, that turns
the trials table of a population (or of a pilot study) into :class:`SubjectTests`: one array of
per-subject values (subjects x cells) and the rule that decides, on any subset of its rows,
which effects are significant. The rules are the sections' own:

* ``force-tracking``: one two-way repeated-measures ANOVA per ``[analysis] anova`` entry, on the
  per-subject object x level means (repetitions averaged, as the section does with
  ``aggregate="mean"``), subjects with a missing cell left out (listwise); an effect with more
  than 1 df is decided on its Greenhouse-Geisser-corrected p where Mauchly's test rejects
  sphericity at ``alpha`` or cannot be computed, else on the uncorrected p.
* ``reach-targets``: with exactly two decoders, a paired t-test (and a Wilcoxon signed-rank
  test) across subjects for each metric of Table I.
* ``posture-balance``: per forearm angle, a paired t-test (and Wilcoxon) of the mean distance,
  compensation off against on.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd

from handlab.analysis.errors import AnalysisError
# the ANOVA's per-effect computation, on an array of cell means (rm_anova without its table
# checks): the power sweep repeats it thousands of times on the same cells
from handlab.analysis.stats import StatsError, _effect, _helmert, paired_tests

__all__ = ["SubjectTests", "register_power_tests", "power_sections", "subject_tests",
           "Excluded", "gg_decides"]


class Excluded(Exception):
    """A drawn cohort cannot be analysed (fewer than 2 complete subjects, no error variance)."""


@dataclass
class SubjectTests:
    """One analysis of a report section on per-subject values.

    ``values`` has shape (n_subjects, n_cells), NaN where a subject has no value; ``subjects``
    names its rows. ``kind`` is ``"anova"`` (``contrasts``: effect -> orthonormal contrast
    matrix of shape (n_cells, df)) or ``"paired"`` (two cells, ``effects`` the t-test and the
    Wilcoxon test). ``decide(rows)`` returns effect -> p used for the decision, or raises
    :class:`Excluded`.
    """

    analysis: str
    kind: str
    effects: list[str]
    values: np.ndarray
    subjects: list[str]
    alpha: float
    contrasts: dict[str, np.ndarray]
    cells: list[str]
    #: (levels of the first factor, of the second) of an ANOVA's cells, first factor slowest
    grid: tuple[int, int] | None = None
    #: main effect -> which factor it is (0 first, 1 second)
    main: dict[str, int] = field(default_factory=dict)

    def complete(self, rows: np.ndarray) -> np.ndarray:
        """The rows of ``values`` selected by ``rows`` with a value in every cell."""
        y = self.values[rows]
        return y[~np.isnan(y).any(axis=1)]

    def decide(self, rows: np.ndarray) -> dict[str, float]:
        """Effect -> the p-value the report section decides on, for the subjects ``rows``."""
        y = self.complete(rows)
        if len(y) < 2:
            raise Excluded(f"{len(y)} complete subjects")
        if self.kind == "paired":
            try:
                r = paired_tests(y[:, 0], y[:, 1])
            except (StatsError, ValueError) as exc:
                raise Excluded(str(exc)) from None
            return {self.effects[0]: _finite(r["p_t"]), self.effects[1]: _finite(r["p_wilcoxon"])}
        out = {}
        for name, c in self.contrasts.items():
            try:
                e = _effect(name, y, c)
            except StatsError as exc:
                raise Excluded(str(exc)) from None
            out[name] = float(e["p_gg"] if gg_decides(e, self.alpha) else e["p_unc"])
        return out


def _finite(p: float) -> float:
    return float(p) if math.isfinite(p) else 1.0


def gg_decides(effect: dict[str, Any] | Any, alpha: float) -> bool:
    """Whether the GG-corrected p decides an effect: more than 1 df and Mauchly's test rejects
    sphericity at ``alpha`` or cannot be computed (the rule of the force-tracking section)."""
    get = effect.get if isinstance(effect, dict) else lambda k: getattr(effect, k)
    mp = float(get("mauchly_p"))
    return bool(get("df1") > 1 and (not math.isfinite(mp) or mp < alpha))


Builder = Callable[[dict[str, Any], pd.DataFrame, list[str]], list[SubjectTests]]
_BUILDERS: dict[str, Builder] = {}


def register_power_tests(section: str, builder: Builder) -> Builder:
    """Register the tests of report section ``section`` (once per section)."""
    if section in _BUILDERS:
        raise AnalysisError(f"report section {section!r} already has power tests")
    _BUILDERS[section] = builder
    return builder


def power_sections() -> list[str]:
    """The report sections that have power tests, sorted."""
    return sorted(_BUILDERS)


def subject_tests(protocol: dict[str, Any], trials: pd.DataFrame,
                  subjects: list[str]) -> tuple[list[SubjectTests], list[str]]:
    """The tests of every section of the protocol's ``[analysis] report`` that has some, and
    the sections without (named in the report).

    Raises
    ------
    AnalysisError
        None of the sections decides anything across subjects.
    """
    report = list(protocol.get("analysis", {}).get("report", []))
    tests: list[SubjectTests] = []
    without = []
    for section in report:
        if section in _BUILDERS:
            tests.extend(_BUILDERS[section](protocol, trials, subjects))
        else:
            without.append(section)
    if not tests:
        raise AnalysisError(f"analysis.report: {report} has no test across subjects whose power "
                            f"could be estimated; sections with power tests: {power_sections()}")
    return tests, without


# -- the sections' tests ----------------------------------------------------------------------

def _trial_specs(protocol: dict[str, Any], kind: str) -> list[tuple[dict, dict]]:
    return [(b, t) for b in protocol.get("blocks", []) for t in b.get("trials", [])
            if t.get("kind") == kind]


def _factor_levels(protocol: dict[str, Any], kind: str, factor: str) -> list:
    out: list = []
    for block, _t in _trial_specs(protocol, kind):
        for v in block.get("factors", {}).get(factor, []):
            if v not in out:
                out.append(v)
    return out


def _rows(trials: pd.DataFrame, kind: str) -> pd.DataFrame:
    return trials[trials["kind"] == kind] if "kind" in trials else trials.iloc[0:0]


_FORCE_FACTORS = {"object": "object", "level_n": "force level"}


def _force_tests(protocol: dict[str, Any], trials: pd.DataFrame,
                 subjects: list[str]) -> list[SubjectTests]:
    rows = _rows(trials, "track-force-levels")
    analysis = protocol.get("analysis", {})
    alpha = float(analysis.get("alpha", 0.05))
    objects = [str(o) for o in _factor_levels(protocol, "track-force-levels", "object")]
    objects += [o for o in dict.fromkeys(rows["object"].dropna().astype(str)) if o not in objects]
    levels = sorted({float(x) for _b, t in _trial_specs(protocol, "track-force-levels")
                     for x in t.get("levels_n", [])} | {float(x) for x in rows["level_n"]})
    out = []
    for i, spec in enumerate(analysis.get("anova", [])):
        dv, within = spec.get("dv"), list(spec.get("within", ["object", "level_n"]))
        if dv not in ("settling_time_s", "sse_n2"):
            raise AnalysisError(f"analysis.anova[{i}].dv: {dv!r} is not a measure of the "
                                "force-tracking section; expected settling_time_s or sse_n2")
        bad = [w for w in within if w not in _FORCE_FACTORS]
        if bad or len(within) != 2:
            raise AnalysisError(f"analysis.anova[{i}].within: expected two of "
                                f"{sorted(_FORCE_FACTORS)}; got {within}")
        lv = {"object": objects, "level_n": levels}
        a, b = within
        ka, kb = len(lv[a]), len(lv[b])
        means = rows.groupby(["subject", a, b])[dv].mean()   # repetitions averaged, NaN skipped
        y = np.full((len(subjects), ka * kb), np.nan)
        index = {s: k for k, s in enumerate(subjects)}
        for (s, va, vb), v in means.items():
            if s in index:
                ia = lv[a].index(str(va) if a == "object" else float(va))
                ib = lv[b].index(str(vb) if b == "object" else float(vb))
                y[index[s], ia * kb + ib] = v
        na, nb = _FORCE_FACTORS[a], _FORCE_FACTORS[b]
        mean_a, mean_b = np.ones((ka, 1)) / np.sqrt(ka), np.ones((kb, 1)) / np.sqrt(kb)
        contrasts = {na: np.kron(_helmert(ka), mean_b), nb: np.kron(mean_a, _helmert(kb)),
                     f"{na} * {nb}": np.kron(_helmert(ka), _helmert(kb))}
        cells = [f"{va}/{vb}" for va in lv[a] for vb in lv[b]]
        out.append(SubjectTests(f"anova {dv}", "anova", list(contrasts), y, list(subjects),
                                alpha, contrasts, cells, grid=(ka, kb), main={na: 0, nb: 1}))
    return out


def _paired(name: str, wide: pd.DataFrame, a: Any, b: Any, subjects: list[str],
            alpha: float) -> SubjectTests:
    y = wide.reindex(index=subjects, columns=[a, b]).to_numpy(dtype=float)
    return SubjectTests(name, "paired", ["paired t-test", "Wilcoxon"], y, list(subjects), alpha,
                        {}, [str(a), str(b)])


def _reach_tests(protocol: dict[str, Any], trials: pd.DataFrame,
                 subjects: list[str]) -> list[SubjectTests]:
    from handlab.analysis.report_cursor import decoder_table

    rows = _rows(trials, "reach-target")
    decoders = [str(d) for d in _factor_levels(protocol, "reach-target", "decoder")]
    if rows.empty or len(decoders) != 2:
        return []
    per, _table = decoder_table(rows, decoders)
    alpha = float(protocol.get("analysis", {}).get("alpha", 0.05))
    return [_paired(f"paired {col}", per.pivot(index="subject", columns="decoder", values=col),
                    decoders[0], decoders[1], subjects, alpha)
            for col in ("acquisition_rate", "path_efficiency", "completion_time_s", "overshoots",
                        "throughput_bps")]


def _balance_tests(protocol: dict[str, Any], trials: pd.DataFrame,
                   subjects: list[str]) -> list[SubjectTests]:
    from handlab.analysis.report_cursor import balance_table

    rows = _rows(trials, "hold-posture")
    if rows.empty:
        return []
    per, _table = balance_table(rows)
    alpha = float(protocol.get("analysis", {}).get("alpha", 0.05))
    out = []
    for angle in sorted(per["angle_rad"].unique()):
        w = per[per["angle_rad"] == angle].pivot(index="subject", columns="compensation",
                                                 values="mean_distance")
        out.append(_paired(f"paired mean_distance at {angle:.3f} rad", w, "off", "on",
                           subjects, alpha))
    return out


register_power_tests("force-tracking", _force_tests)
register_power_tests("reach-targets", _reach_tests)
register_power_tests("posture-balance", _balance_tests)
