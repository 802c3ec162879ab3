"""Helpers shared by the study's tests (not a test module)."""

import json


def strip_timings(results: dict) -> dict:
    """A copy of ``results.json``'s content without the wall-clock fields, which differ between equal runs."""
    out = json.loads(json.dumps(results))
    for m in (*out["models"].values(), *out.get("tuned", {}).values()):
        m.pop("fit_seconds")
        m.pop("selected_fit_seconds")
    return out
