"""Every measured model of one study's results, side by side: the study's models as the protocol selected
them, their tuned variants, those with the ARD input metric and the baselines, as rows of one shape (:func:`measured_rows`), for the report's
tables and the test-MS-vs-fit-time figure.
"""

from __future__ import annotations

__all__ = ["measured_rows", "KINDS"]

#: The kinds of row, in the order the report lists them.
KINDS = ("protocol", "tuned", "tuned+ARD", "baseline")


def measured_rows(results: dict) -> list[dict]:
    """Every measured model of the study, protocol, tuned and tuned with the ARD input metric (where the
    selection did not keep the tuned model), and every fitted baseline, as rows of ``model``, ``kind``
    (``"protocol"``, ``"tuned"``, ``"tuned+ARD"``, ``"baseline"``), ``selected``, ``test_ms``,
    ``one_fit_s`` (one fit of the selected setting), ``search_s`` (the whole grid, every run) and ``columns``,
    ``runs`` (the grid's size)."""
    rows = []
    runs = results.get("protocol", {}).get("runs")
    tuned = results.get("tuned", {})
    for name, m in results["models"].items():
        rows.append({"model": name, "kind": "protocol", "selected": m["selected"], "test_ms": m["test_ms"],
                     "val": m.get("selected_val_mse"), "one_fit_s": m.get("selected_fit_seconds"),
                     "search_s": m["fit_seconds"], "columns": len(m["grid"]), "runs": runs})
        t = tuned.get(name)
        if t is not None:
            rows.append({"model": name, "kind": "tuned", "selected": t["selected"], "test_ms": t["test_ms"],
                         "val": t.get("selected_val_mse"), "one_fit_s": t["selected_fit_seconds"],
                         "search_s": t["fit_seconds"], "columns": t["grid_size"], "runs": t["runs"]})
    for name, v in results.get("metric_variants", {}).get("variants", {}).items():
        if not v["kept_tuned"]:
            selected = {**v["settings"], "scale": v["scale"]}
            rows.append({"model": name, "kind": "tuned+ARD", "selected": selected, "test_ms": v["test_ms"],
                         "val": v["val_ms"], "one_fit_s": v["fit_seconds"], "search_s": v["fit_seconds"],
                         "columns": 1, "runs": 1})
    for name, b in results.get("baselines", {}).items():
        if "error" not in b:
            rows.append({"model": name, "kind": "baseline", "selected": b["settings"], "test_ms": b["test_ms"],
                         "val": None, "one_fit_s": b["fit_seconds"], "search_s": b["fit_seconds"], "columns": 1,
                         "runs": 1})
    return rows
