"""The report-section registry: names checked for ``handlab validate``, a light import, every
registered section loadable, and section tables built from the levels of the data rather than
the library's."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest

from handlab.analysis.errors import AnalysisError
from handlab.analysis.sections import (ReportContext, check_report_sections, get_section,
                                       register_section, section_names, sections)
from handlab.protocols.errors import ProtocolError

REGISTERED = ["esf-success-ratios", "force-tracking", "gesture-accuracy", "glove-assistance",
              "gripper-commands", "motion-patterns", "posture-balance", "reach-targets"]


def test_the_registered_sections() -> None:
    assert section_names() == REGISTERED
    for section in sections():
        assert section.description and section.kinds
        assert callable(section.load()), section.name
    assert get_section("force-tracking").kinds == ("track-force-levels",)
    assert get_section("posture-balance").kinds == ("hold-posture",)


def test_check_report_sections_accepts_registered_names() -> None:
    assert check_report_sections(["reach-targets", "posture-balance"], "p.toml") is None
    assert check_report_sections([], "p.toml") is None


def test_unknown_section_names_the_key_the_value_and_the_nearest_name() -> None:
    with pytest.raises(ProtocolError) as info:
        check_report_sections(["posture-balance", "gesture-acuracy"], Path("lib/x.toml"))
    assert str(info.value) == (
        "lib/x.toml: analysis.report[1]: unknown report section 'gesture-acuracy'. Allowed "
        "values are 'esf-success-ratios', 'force-tracking', 'gesture-accuracy', "
        "'glove-assistance', 'gripper-commands', 'motion-patterns', 'posture-balance', "
        "'reach-targets'. Did "
        "you mean 'gesture-accuracy'?")
    assert info.value.path == "lib/x.toml"


@pytest.mark.parametrize("report, message", [
    ("posture-balance", r"^p\.toml: analysis\.report must be a list of report section names, e\.g\. "
                r"report = \[\"<section>\", \.\.\.\], but got 'posture-balance' \(str\) instead$"),
    (["posture-balance", 3], r"^p\.toml: analysis\.report\[1\] must be a report section name \(a "
                     r"string\), but got 3 \(int\) instead$"),
    (["posture-balance", "force-tracking", "posture-balance"],
     r"^p\.toml: analysis\.report\[2\]: report section 'posture-balance' is already listed as "
     r"analysis\.report\[0\]; list each section once$"),
    (["no-such"], r"^p\.toml: analysis\.report\[0\]: unknown report section 'no-such'\. "
                  r"Allowed values are 'esf-success-ratios', .*'reach-targets'\.$"),
])
def test_bad_report_lists(report: object, message: str) -> None:
    with pytest.raises(ProtocolError, match=message):
        check_report_sections(report, "p.toml")  # type: ignore[arg-type]


def test_the_registry_imports_nothing_heavy() -> None:
    code = ("import sys, handlab.analysis.sections as s; "
            "s.check_report_sections(['force-tracking'], 'p.toml'); "
            "print(sorted(m for m in ('numpy', 'pandas', 'scipy', 'matplotlib') "
            "if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


def test_a_section_is_registered_once() -> None:
    with pytest.raises(AnalysisError, match=r"report section 'posture-balance' is already registered "
                                            r"\(target 'handlab\.analysis\.report_cursor:"
                                            r"balance_section'\); register each section once"):
        register_section("posture-balance", description="again", kinds=("hold-posture",),
                         target="handlab.analysis.report_cursor:balance_section")
    with pytest.raises(AnalysisError, match=r"report section 'x-new': target must be "
                                            r"'module:function', but got 'nocolon'"):
        register_section("x-new", description="d", kinds=("rest",), target="nocolon")
    with pytest.raises(AnalysisError, match=r"report section 'x-new': 'kinds' must name at "
                                            r"least one trial kind, but got \(\)"):
        register_section("x-new", description="d", kinds=(), target="m:f")
    assert section_names() == REGISTERED                # nothing registered by the failures


def test_get_section_of_an_unknown_name() -> None:
    with pytest.raises(AnalysisError, match=r"^section: unknown report section "
                                            r"'posture-balanse'\. .*Did you mean "
                                            r"'posture-balance'\?$"):
        get_section("posture-balanse")


# -- the context and tables built from the data ---------------------------------------------------

def _context(trials: pd.DataFrame, protocol: dict) -> ReportContext:
    return ReportContext(reader=None, store_path=Path("s.sqlite"),  # type: ignore[arg-type]
                         sessions=[{"name": "a"}], trials=trials, attempts=pd.DataFrame(),
                         protocol=protocol, out_dir=Path("out"), fig_dir=Path("out/figures"))


def test_context_selects_rows_by_kind_and_levels_in_protocol_order() -> None:
    trials = pd.DataFrame({"subject": ["s1", "s1", "s2"], "session": ["a", "a", "a"],
                           "kind": ["reach-target", "hold-posture", "reach-target"]})
    protocol = {"blocks": [
        {"id": "b1", "factors": {"decoder": ["lin", "nmf"]}, "trials": [{"kind": "reach-target"}]},
        {"id": "b2", "factors": {"decoder": ["svm", "lin"]},
         "trials": [{"kind": "hold-posture"}, {"kind": "reach-target", "decoder": "elm"}]}]}
    ctx = _context(trials, protocol)
    assert list(ctx.kind_rows("reach-target")["subject"]) == ["s1", "s2"]
    assert ctx.factor_levels("reach-target", "decoder") == ["lin", "nmf", "svm", "elm"]
    assert ctx.factor_levels("hold-posture", "decoder") == ["svm", "lin"]
    assert not ctx.several_sessions and ctx.label_subjects(trials) is trials


def test_decoder_table_uses_the_decoders_of_the_data() -> None:
    from handlab.analysis.report_cursor import decoder_table

    # subject i, decoder j: attempts k = 0..3, acquired when k < 1 + (i + j) % 4
    rows = [{"subject": f"s{i}", "decoder": d, "acquired": int(k < 1 + (i + j) % 4),
             "path_efficiency": 0.5 + 0.01 * i * (j + 1), "completion_time_s": 2.0 + i * j + k,
             "overshoots": i + j * k, "throughput_bps": 1.0 + 0.1 * i * j}
            for i in range(3) for j, d in enumerate(("linear", "nmf", "svm")) for k in range(4)]
    _per, table = decoder_table(pd.DataFrame(rows), ["svm", "linear"], {"svm": "SVM"})
    assert list(table.columns) == ["metric", "SVM", "linear", "nmf"]      # no paired test
    # nmf (j = 1): 2, 3 and 4 of 4 acquired for s0, s1, s2
    assert table.loc[table["metric"] == "Acquisition rate (%)", "nmf"].item() == "75.00 ± 25.00"
    two = pd.DataFrame([r for r in rows if r["decoder"] != "nmf"])
    _per, table = decoder_table(two)
    assert list(table.columns) == ["metric", "linear", "svm", "p (t-test)", "p (Wilcoxon)"]

