"""report.md's verdicts (reproduced within the study's band, better, worse) and its ratio columns, on crafted
results whose expected verdicts are worked out here from the study's published test MS."""

from __future__ import annotations

import pytest

from torchik.study import report

# The study's planar test MS (study.md §7), written here, not read from torchik.study.reference.
STUDY_PLANAR = {"LMN": 1.1851e-07, "RBFN": 1.5853e-07, "KSOM": 3.7007e-03}


def _results(ms: dict[str, float]) -> dict:
    models = {n: {"test_ms": v, "test_joint_mse": [v, v]} for n, v in ms.items()}
    return {"robot": "planar2r", "models": models, "ranking": sorted(ms, key=ms.get), "diagnostics": {}}


@pytest.mark.parametrize("ours, theirs, expected", [
    (1.0, 1.0, "reproduced"), (0.1, 1.0, "reproduced"), (10.0, 1.0, "reproduced"),
    (0.099, 1.0, "better"), (10.1, 1.0, "worse"), (float("inf"), 1.0, "worse"), (1.0, None, "—"), (None, 1.0, "—"),
])
def test_verdict_band(ours, theirs, expected):
    assert report.verdict(ours, theirs) == expected


def test_test_table_has_a_verdict_per_model_with_the_reason_for_large_gaps():
    # LMN 2.37e-7 = 2.0× the study's: reproduced. RBFN 1.5853e-9 = 1/100: better. KSOM 0.37 = 100×: worse, and the
    # registry's planar note on KSOM's selection is the measured reason given.
    ms = {"LMN": 2 * STUDY_PLANAR["LMN"], "RBFN": STUDY_PLANAR["RBFN"] / 100, "KSOM": STUDY_PLANAR["KSOM"] * 100}
    lines = report.test_table_lines(_results(ms), STUDY_PLANAR)
    header = next(line for line in lines if line.startswith("| rank"))
    assert header.endswith("| MS ours | MS study | MS ours / study | verdict |")
    rows = {line.split(" | ")[1]: line for line in lines if line.startswith("| ") and not line.startswith("| rank")}
    assert rows["LMN"].endswith("| 2 | reproduced (2×) |")
    assert "| 0.01 | better (1e+02× lower)" in rows["RBFN"]
    assert "| 100 | worse (1e+02× higher): the study's planar KSOM selection (23×23 units)" in rows["KSOM"]
    assert all(row.count("|") == header.count("|") for row in rows.values())


def test_no_table_calls_a_column_plain_ratio():
    ms = {"LMN": 2 * STUDY_PLANAR["LMN"], "RBFN": STUDY_PLANAR["RBFN"]}
    text = "\n".join(report.test_table_lines(_results(ms), STUDY_PLANAR))
    assert "| ratio |" not in text and "MS ours / study" in text
