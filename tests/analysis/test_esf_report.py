"""The ESF report's success-ratio table and its comparison sentences, on small tables whose
numbers are counted by hand."""

from __future__ import annotations

import pandas as pd

from handlab.analysis.report_esf import paired_sentence, success_table


def _rows(obj: str, cond: str, outcomes: list[int]) -> list[dict]:
    return [{"object": obj, "condition": cond, "success": s, "grasp_type": "grasp",
             "target_grade": 4} for s in outcomes]


def test_success_ratio_is_successes_over_grasps() -> None:
    t = pd.DataFrame(_rows("G1", "NESF", [1, 0, 0, 1]) + _rows("G1", "WESF", [1, 1, 1, 0])
                     + _rows("G2", "NESF", [0, 0]) + _rows("G2", "WESF", [1, 1]))
    tab = success_table(t)
    assert list(tab["object"]) == ["G1", "G2"]
    assert list(tab["NESF_ratio"]) == [0.5, 0.0] and list(tab["WESF_ratio"]) == [0.75, 1.0]
    assert list(tab["WESF_successes"]) == [3, 2] and list(tab["WESF_grasps"]) == [4, 2]
    assert tab["WVM_grasps"].sum() == 0 and tab["WVM_ratio"].isna().all()
    text = paired_sentence(tab, "WESF", "NESF", "Healthy")
    # pooled: WESF 5/6, NESF 2/6
    assert text.startswith("Healthy: the WESF success ratio over all grasps (83.3 %, 5/6) "
                           "exceeds the NESF one (33.3 %, 2/6).")
    # differences 0.25 and 1.0: paired t(1) = mean / (sd / sqrt 2) = 0.625 / 0.375 = 1.67
    assert "paired t-test t(1) = 1.67" in text


def test_sentences_where_no_test_is_defined() -> None:
    same = success_table(pd.DataFrame(_rows("G1", "NESF", [1, 0]) + _rows("G1", "WESF", [0, 1])
                                      + _rows("G2", "NESF", [1]) + _rows("G2", "WESF", [1])))
    assert "the ratios are identical, so neither the paired t-test nor the Wilcoxon test is " \
           "defined" in paired_sentence(same, "WESF", "NESF", "Amputee")
    one = success_table(pd.DataFrame(_rows("G1", "NESF", [0]) + _rows("G1", "WESF", [1])))
    assert paired_sentence(one, "WESF", "NESF", "Amputee").endswith(
        "A paired test needs at least 2 objects; 1 was grasped under both.")
    assert paired_sentence(one, "WVM", "NESF", "Amputee") == (
        "Amputee: no object was grasped under both WVM and NESF; no comparison.")
