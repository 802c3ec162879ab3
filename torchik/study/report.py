"""Outputs of a study run: ``results.json`` and ``report.md``; :func:`write_outputs` writes them and calls
:mod:`torchik.study.figures` for the PNG figures and TensorBoard event files.

The markdown tables mirror the study's Tables 3–12, ours beside theirs. The discussion of gaps is generated
from measured numbers (``results["diagnostics"]``): where the test error sits, what blending costs the LMN,
what the bandwidth costs the LWR, and the study's known issues where they concern a model's published figure.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from pathlib import Path

from torchik._io import write_json, write_text
from torchik.study import reference, registry
from torchik.study.compare import KINDS, measured_rows
from torchik.study.diagnostics import format_e as _e
from torchik.study.figures import write_figures, write_tensorboard
from torchik.study.records import StudyResult

__all__ = ["write_outputs", "render_markdown", "verdict", "REPRODUCED_BAND"]

#: The band of ours / the study's test MS inside which a model's published figure counts as reproduced: a factor
#: of 10 either way (the report discusses every gap outside it).
REPRODUCED_BAND = (0.1, 10.0)


# ------------------------------------------------------------------------------------------------ markdown
def _ratio(ours, theirs) -> str:
    if ours is None or theirs is None or theirs == 0 or not math.isfinite(ours):
        return "—"
    return f"{ours / theirs:.3g}"


def verdict(ours: float | None, theirs: float | None) -> str:
    """``"reproduced"``, ``"better"`` or ``"worse"``: where ours / theirs lies against :data:`REPRODUCED_BAND`
    (lower is better); ``"—"`` without both figures (or for a non-finite one of ours: ``"worse"``)."""
    if theirs is None or theirs <= 0 or ours is None:
        return "—"
    if not math.isfinite(ours):
        return "worse"
    lo, hi = REPRODUCED_BAND
    r = ours / theirs
    return "reproduced" if lo <= r <= hi else ("better" if r < lo else "worse")


def _verdict_cell(name: str, m: dict, theirs: float | None, results: dict) -> str:
    """The test table's verdict cell: the verdict, its factor and, outside the band, the first measured reason."""
    ours = m["test_ms"]
    v = verdict(ours, theirs)
    if v == "—" or ours is None or not math.isfinite(ours):
        return v
    r = ours / theirs
    factor = f"{r:.2g}×" if v == "reproduced" else f"{1 / r if r < 1 else r:.2g}× {'lower' if r < 1 else 'higher'}"
    if v == "reproduced":
        return f"reproduced ({factor})"
    why = _model_causes(name, ours, theirs, results.get("diagnostics", {}), results["robot"])
    robot = results["robot"]
    if not why and robot in reference.KNOWN_ISSUES and _affected(robot, name):
        why = [f"known issue: {reference.KNOWN_ISSUES[robot]}"]
    reason = why[0] if why else "no cause isolated"
    return f"{v} ({factor}): {reason}"


def _hp(sel: dict) -> str:
    parts = []
    for k, v in sel.items():
        if k == "grid":
            parts.append(f"{v[0]}×{v[1]}")
        elif isinstance(v, float):
            parts.append(f"{k}={v:.4g}")
        else:
            parts.append(f"{k}={v}")
    return ", ".join(parts) or "—"


def _ref_hp(sel: dict | None) -> str:
    if not sel:
        return "—"
    return ", ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in sel.items())


def _definition(b: dict) -> str:
    return b["definition"].replace("theta", "θ").replace("pi - ", "π − ")


def _boundary_clause(name: str, ours: float, theirs: float, diag: dict) -> str | None:
    b = diag.get("boundary")
    if not b or b["error_share"].get(name) is None:
        return None
    share, frac = b["error_share"][name], b["sample_share"]
    where = f"the {frac:.0%} of test samples near the data set's boundary ({_definition(b)})"
    rest = ours * (1 - share)
    if share > 3 * frac:
        text = (f"its error concentrates at the boundary, where dθ/dx is unbounded (θ2 → 0 outer reach, θ2 → π "
                f"folded arm): {where} carry {share:.0%} of its squared test error")
    elif share > 1.5 * frac:
        text = f"{where} carry {share:.0%} of its squared test error, somewhat more than their share"
    else:
        text = f"its error is spread over the domain ({where} carry {share:.0%} of it)"
    if rest / theirs > 10:
        text += (f"; without them its MS would still be about {rest:.2e}, {rest / theirs:.3g}× the study's, so the "
                 "boundary does not explain the gap")
    return text


def _model_causes(name: str, ours: float, theirs: float, diag: dict, robot: str) -> list[str]:
    """Measured (or explicitly unmeasured) reasons for one model's gap, the model-specific ones first."""
    spec = registry.REGISTRY.get(name)
    why = []
    r = ours / theirs
    row = diag.get(name)
    if spec is not None and spec.diagnostic is not None and row and r > 1:
        why += spec.diagnostic.causes(name, row)
    if spec is not None and spec.note_when_lower and r < 1:
        why.append(spec.note_when_lower)
    clause = _boundary_clause(name, ours, theirs, diag) if r > 1 else None
    if clause:
        why.append(clause)
    if clause and "does not explain" in clause and len(why) == 1:
        why.append("torchik has isolated no other cause")
    note = spec.robot_note(robot) if spec is not None else None
    if note:
        why.append(note)
    return why


def _affected(robot: str, name: str) -> bool:
    """Whether the robot's known issue concerns this model's published test MS."""
    if robot != "hp6":
        return True  # the PUMA inconsistency concerns its whole MS column
    return reference.TEST_MS["hp6"].get(name) == reference.TEST_MS["planar2r"].get(name)


def _discussion(results: dict, ref_ms: dict) -> list[str]:
    robot, models = results["robot"], results["models"]
    diag = results.get("diagnostics", {})
    lines = []
    proto = results.get("protocol", {})
    if proto.get("quick") and ref_ms:
        lines.append(f"This is a --quick run (small grids, {proto.get('runs')} runs, short SOM training): its gaps "
                     "show the method, not the study's comparison.")
    if not ref_ms and robot in reference.TEST_MS:
        lines.append(f"This {robot} data set is sampled in joint space, not the study's; its published figures are "
                     "not comparable and are left out.")
    elif not ref_ms:
        lines.append(f"The reference study did not cover {robot}; there are no published figures to compare with.")
    if robot in reference.KNOWN_ISSUES and ref_ms:
        lines.append(f"Known issue: {reference.KNOWN_ISSUES[robot]}.")
    gaps = 0
    for name, m in models.items():
        ours, theirs = m["test_ms"], ref_ms.get(name)
        if ours is None or theirs is None or theirs <= 0:
            continue
        r = ours / theirs
        if verdict(ours, theirs) == "reproduced":
            continue
        gaps += 1
        text = (f"- **{name}**: our test MS {ours:.2e} is {1 / r if r < 1 else r:.3g}× "
                f"{'lower' if r < 1 else 'higher'} than the study's {theirs:.2e}.")
        why = _model_causes(name, ours, theirs, diag, robot)
        if robot in reference.KNOWN_ISSUES and _affected(robot, name):
            why.append("see the known issue above")
        joined = "; ".join(why)
        text += f" {joined[0].upper()}{joined[1:]}." if why else " No measured explanation: torchik has not isolated a cause for this gap."
        lines.append(text)
    if ref_ms and not gaps:
        lines.append("No model's test MS differs from the study's by more than a factor of 10.")
    return lines


def _where_errors(results: dict) -> list[str]:
    diag = results.get("diagnostics", {})
    lines = []
    b = diag.get("boundary")
    if b:
        lines += ["", f"Share of each model's squared test error from the {b['sample_share']:.0%} of test samples "
                  f"near the data set's boundary ({_definition(b)}):", "",
                  "| model | test MS | boundary share of squared error |", "|---|---|---|"]
        for name in results["ranking"]:
            share = b["error_share"].get(name)
            lines.append(f"| {name} | {_e(results['models'][name]['test_ms'])} | "
                         f"{'—' if share is None else f'{share:.0%}'} |")
    summaries = [registry.REGISTRY[name].diagnostic.summary(name, row) for name, row in diag.items()
                 if name in registry.REGISTRY and registry.REGISTRY[name].diagnostic is not None]
    if summaries:
        lines += ["", *summaries]
    return (["", "## Where the test error is"] + lines) if lines else []


def _out_of_domain(results: dict) -> list[str]:
    models = results["models"]
    kinds = list(next(iter(models.values()))["trajectories"]) if models else []
    if not kinds or "trajectory_out_of_domain_points" not in next(iter(models.values())):
        return []
    shift = next(iter(models.values()))["shifted_trajectory_flagged"]["shift_m"]
    lines = ["", "## Out-of-domain flags (in_domain)", "",
             "Share of trajectory points each selected model flags as out of its domain. The trajectories lie inside "
             "the training region, so none should be flagged there; the same trajectories shifted by "
             f"{shift:g} m along the first axis lie far outside it and should be flagged 100 %.", "",
             "| model | " + " | ".join(f"{k}: flagged | {k} + {shift:g} m: flagged" for k in kinds) + " |",
             "|---|" + "---|---|" * len(kinds)]
    notes = []
    for name, m in models.items():
        cells = []
        for k in kinds:
            pts = m["trajectory_out_of_domain_points"][k]
            cells.append(f"{pts['count'] / pts['n']:.1%} ({pts['count']}/{pts['n']}) | "
                         f"{m['shifted_trajectory_flagged']['share'][k]:.1%}")
            if pts["count"]:
                notes.append(f"- **{name}** flags {pts['count']} of {pts['n']} {k} points inside the training region "
                             f"(first indices {', '.join(map(str, pts['first']))}).")
            if m["shifted_trajectory_flagged"]["share"][k] < 1:
                notes.append(f"- **{name}** misses {1 - m['shifted_trajectory_flagged']['share'][k]:.1%} of the "
                             f"shifted {k} points.")
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return lines + ([""] + notes if notes else ["", "No trajectory point is flagged inside the training region; "
                                                "every shifted point is flagged."])


def _data_set_lines(results: dict) -> list[str]:
    ds = results.get("data_set")
    if not ds or ds.get("sampling") != "joint":
        return []
    ranges = ", ".join(f"[{lo:.4g}, {hi:.4g}]" for lo, hi in ds["joint_ranges"])
    return [f"Data set: {results['n_samples']} joint vectors drawn uniformly in the ranges {ranges} rad"
            f"{' (the URDF limits)' if ds.get('ranges_from') == 'urdf' else ''}, mapped through forward kinematics; "
            f"trajectory: {', '.join(ds['trajectories'])} inside the same ranges. "
            "The study's comparison columns read — (it did not cover this data set).", ""] + (
                [f"**Warning:** {ds['warning'][0].upper()}{ds['warning'][1:]}.", ""] if ds.get("warning") else [])


def joint_structure_lines(results: dict) -> list[str]:
    """What the MS averages: the data set's constant joints and joints that track another, if any."""
    js = results.get("joint_structure")
    if not js or not (js["constant_joints"] or js["tracking_joints"]):
        return []
    n = js["distinct_joints"] + len(js["constant_joints"]) + len(js["tracking_joints"])
    parts = []
    if js["constant_joints"]:
        names = ", ".join(f"θ{k}" for k in js["constant_joints"])
        parts.append(f"{names} {'is' if len(js['constant_joints']) == 1 else 'are'} constant over the data set")
    for joint, other, corr in js["tracking_joints"]:
        parts.append(f"θ{joint} tracks θ{other} (correlation {corr:+.4f})")
    return [f"Joints: {'; '.join(parts)}. Every MS below is the mean over all {n} joints, so it averages "
            f"{js['distinct_joints']} distinct joint maps (a constant joint is learned exactly and lowers it).", ""]


def test_table_lines(results: dict, ref_ms: dict) -> list[str]:
    """The test-error table (study Tables 6, 8, 10): per-joint MSE, MS ours and the study's, their ratio and the
    verdict of :func:`verdict` with, outside :data:`REPRODUCED_BAND`, the first measured reason.

    Args:
        results: The content of ``results.json``.
        ref_ms: The study's test MS per model (empty where the study did not cover the data set).
    """
    models, ranking = results["models"], results["ranking"]
    lines: list[str] = []
    n_joints = len(next(iter(models.values()))["test_joint_mse"]) if models else 0
    joint_cols = " | ".join(f"ξ(θ{k + 1})" for k in range(n_joints))
    lines += [
        "",
        "## Test errors and ranking by MS (study Tables 6, 8, 10)",
        "",
        f"Verdict: reproduced where MS ours / study lies in {REPRODUCED_BAND[0]:g}–{REPRODUCED_BAND[1]:g} (a factor "
        f"of {REPRODUCED_BAND[1]:g} either way), better below, worse above; outside the band the first measured "
        "reason follows (all of them under Discussion).",
        "",
        f"| rank | model | {joint_cols} | MS ours | MS study | MS ours / study | verdict |",
        "|---|---|" + "---|" * n_joints + "---|---|---|---|",
    ]
    for rank, name in enumerate(ranking, 1):
        m = models[name]
        joints = " | ".join(_e(v) for v in m["test_joint_mse"])
        lines.append(f"| {rank} | {name} | {joints} | {_e(m['test_ms'])} | {_e(ref_ms.get(name))} | "
                     f"{_ratio(m['test_ms'], ref_ms.get(name))} | {_verdict_cell(name, m, ref_ms.get(name), results)} |")
    return lines


def render_markdown(results: dict) -> str:
    """The report: tables mirroring the study's Tables 3–12, ours beside theirs, and a discussion."""
    robot = results["robot"]
    models = results["models"]
    ranking = results["ranking"]
    # A built-in loaded from its URDF path is sampled in joint space, not the study's data set: no comparison.
    ref = robot if results.get("data_set", {}).get("sampling", "grid") == "grid" else None
    unit = reference.TRAJ_UNIT_M.get(robot, 1.0) if ref else 1.0
    ref_ms = reference.TEST_MS.get(ref, {})
    lines = [
        f"# Comparative study — {robot}",
        "",
        f"{results['n_samples']} samples; split train/val/test = {results['split']['train']}/"
        f"{results['split']['val']}/{results['split']['test']} (the pool re-split per run, the test set fixed). "
        "Study figures are the dissertation's published numbers (torchik.study.reference). Every ratio column "
        "names what it divides (ours / study: our figure over the study's). Joint errors in rad².",
        "",
        *_data_set_lines(results),
        *joint_structure_lines(results),
        "## Selected hyper-parameters (study Tables 3–5)",
        "",
        "| model | ours | best run | ξ_i*j* ours | study | ξ_i*j* study | ξ_i*j* ours / study |",
        "|---|---|---|---|---|---|---|",
    ]
    for name, m in models.items():
        ref_xi = reference.SELECTION_XI.get(ref, {}).get(name)
        lines.append(
            f"| {name} | {_hp(m['selected'])} | {m['best_run']} | {_e(m.get('selected_val_mse'))} | "
            f"{_ref_hp(reference.SELECTED.get(ref, {}).get(name))} | {_e(ref_xi)} | "
            f"{_ratio(m.get('selected_val_mse'), ref_xi)} |"
        )
    lines += test_table_lines(results, ref_ms)
    study_order = sorted(ref_ms, key=ref_ms.get)
    lines += ["", f"Study ranking: {', '.join(study_order) or '— (not covered)'}. Ours: {', '.join(ranking)}.", ""]

    kinds = list(next(iter(models.values()))["trajectories"]) if models else []
    unit_name = "cm" if unit == 0.01 else "m"
    ref_traj = reference.TRAJECTORY.get(ref, {})
    lines += [
        f"## Trajectory distances d, {unit_name} (study Tables 7, 9, 11)",
        "",
        "| model | " + " | ".join(f"d {k} ours | d {k} study | d {k} ours / study" for k in kinds)
        + " | MStraj ours | MStraj study | in-domain share |",
        "|---|" + "---|---|---|" * len(kinds) + "---|---|---|",
    ]
    traj_order = sorted(models, key=lambda n: models[n]["ms_traj"] if models[n]["ms_traj"] is not None else math.inf)
    for name in traj_order:
        m = models[name]
        cells, theirs_all = [], []
        for k in kinds:
            ours = m["trajectories"][k] / unit
            theirs = ref_traj.get(name, {}).get(k)
            theirs_all.append(theirs)
            cells.append(f"{_e(ours)} | {_e(theirs)} | {_ratio(ours, theirs)}")
        ref_mst = sum(theirs_all) / len(theirs_all) if theirs_all and None not in theirs_all else None
        share = ", ".join(f"{v:.0%}" for v in m.get("trajectory_in_domain", {}).values())
        mst = None if m["ms_traj"] is None else m["ms_traj"] / unit
        lines.append(f"| {name} | " + " | ".join(cells) + f" | {_e(mst)} | {_e(ref_mst)} | {share} |")

    ks = results["ks"]
    ref_ks = reference.KS.get(ref)
    lines += ["", "## Kolmogorov–Smirnov test of the two best models' residuals (study Table 12)", ""]
    if ks.get("pvalue") is not None:
        verdict = "rejected" if ks["rejected"] else "accepted"
        lines.append(
            f"Ours: {ks['models'][0]} × {ks['models'][1]}, residuals pooled over all joints: D = {ks['statistic']:.4g}, "
            f"p = {ks['pvalue']:.4g} → H0 (same distribution) {verdict} at 5 %."
        )
        if "theta1" in ks:
            t1 = ks["theta1"]
            lines.append(f"On θ1 alone: D = {t1['statistic']:.4g}, p = {t1['pvalue']:.4g} "
                         f"({'rejected' if t1['rejected'] else 'accepted'}).")
    if ref_ks:
        lines.append(
            f"Study: {ref_ks['models'][0]} × {ref_ks['models'][1]}, p = {ref_ks['pvalue']:.4g} → "
            f"{'rejected' if ref_ks['rejected'] else 'accepted'}."
        )
    acf_ = results["acf"]
    outside = sum(abs(v) > acf_["bound"] for v in acf_["values"][1:])
    lines += [
        "",
        "## Residual autocorrelation",
        "",
        f"ACF of {acf_['model']}'s θ1 test residuals, lags 1..{acf_['lags'][-1]}: {outside} of "
        f"{len(acf_['values']) - 1} outside ±{acf_['bound']:.3g} (95 %). The test set is in shuffled order, so "
        "this checks for structure that survives shuffling (none is expected);",
    ]
    if "acf_trajectory" in results:
        at = results["acf_trajectory"]
        out_t = sum(abs(v) > at["bound"] for v in at["values"][1:])
        lines.append(f"along the {at['kind']} trajectory (time order) {out_t} of {len(at['values']) - 1} lags fall "
                     "outside the bound: residuals of a smooth model along a smooth path are strongly correlated.")
    if "noise" in results:
        noise = results["noise"]
        lines += ["", "## Input noise (training inputs only; test MS, rad²)", "",
                  "Gaussian noise of std σ (metres, seeded) is added to the training positions x of every run; the "
                  "training targets θ, the validation set (used for LWR's and KSOM's variants) and the test set stay "
                  "clean. Each model keeps its noise-free selection (hyper-parameters, run and seed) and is refitted; "
                  "nothing is re-selected under noise. Figure: `figures/noise.png`.", "",
                  "| model | σ = 0 | " + " | ".join(f"σ = {s:g} m" for s in noise["levels_m"]) + " |",
                  "|---|---|" + "---|" * len(noise["levels_m"])]
        for name, vals in noise["test_ms"].items():
            lines.append(f"| {name} | {_e(models[name]['test_ms'])} | " + " | ".join(_e(v) for v in vals) + " |")

    lines += _out_of_domain(results)
    lines += _where_errors(results)
    lines += ["", f"## Discussion of large gaps (MS ours / study outside {REPRODUCED_BAND[0]:g}–{REPRODUCED_BAND[1]:g})",
              ""]
    lines += _discussion(results, ref_ms)
    edge = [n for n, m in models.items() if len(m["grid"]) > 1 and m.get("selected_index") in (0, len(m["grid"]) - 1)]
    if edge:
        lines.append(f"- Selected at an edge of its grid: {', '.join(edge)}. The validation error was still falling "
                     "there, so a wider grid (more centres or units, another LWR bandwidth) would likely lower it.")
    failed = {n: list(m.get("failed_points", {})) for n, m in models.items() if m.get("failed_points")}
    for n, keys in failed.items():
        lines.append(f"- {n}: {len(keys)} grid point(s) failed to fit and were scored inf ({', '.join(keys)}); "
                     "see failed_points in results.json for the error.")
    if ranking and study_order and ranking[0] != study_order[0]:
        lines.append(f"- The best model differs: ours {ranking[0]}, the study's {study_order[0]}.")
    if ref == "planar2r":
        lines.append("- Planar trajectory distances are compared in cm, the study's unit (ours are computed in m).")
    lines += _baseline_lines(results)
    lines += _tuned_lines(results)
    lines += _metric_lines(results)
    lines += measured_gap_lines(results, ref_ms)
    lines += ["", "Figures: `figures/`; TensorBoard: `tensorboard/` (one `run_NNN` folder per invocation).", ""]
    return "\n".join(lines)


def _baseline_lines(results: dict) -> list[str]:
    """The baselines' table (``results["baselines"]``), against the best of the study's models."""
    baselines = results.get("baselines")
    if not baselines or not results["ranking"]:
        return []
    best = results["ranking"][0]
    best_ms = results["models"][best]["test_ms"]
    lines = [
        "",
        "## Baselines (outside the study's protocol)",
        "",
        f"Fitted once on run 0's training split, selected on its validation split (MLP: the epoch with the least "
        f"validation MSE; GP: length-scale and noise factors), scored on the same test set.",
        "",
        f"| baseline | settings | test MS (rad²) | per-joint MSE (rad²) | test MS {best} (our best study model) / "
        "baseline | fit (s) |",
        "|---|---|---|---|---|---|",
    ]
    for name, b in baselines.items():
        settings = _hp(b["settings"]) if b["settings"] else "defaults"
        if "error" in b:
            lines.append(f"| {name} | {settings} | not fitted: {b['error']} | | | |")
            continue
        joints = ", ".join(f"{v:.2e}" for v in b["test_joint_mse"])
        lines.append(f"| {name} | {settings} | {_e(b['test_ms'])} | {joints} | {_ratio(best_ms, b['test_ms'])} | "
                     f"{b['fit_seconds']:.1f} |")
    return lines


def _finite(v) -> bool:
    return v is not None and math.isfinite(v)


def _tuned_lines(results: dict) -> list[str]:
    """The tuned variants beside the study's models and the baselines, with ratios to the MLP."""
    tuned = results.get("tuned")
    if not tuned:
        return []
    rows = measured_rows(results)
    mlp = next((r["test_ms"] for r in rows if r["kind"] == "baseline" and r["model"] == registry.RATIO_BASELINE),
               None)
    runs = sorted({t["runs"] for t in tuned.values()})
    lines = [
        "",
        "## Tuned variants (outside the study's protocol)",
        "",
        f"Each model's tuned variant runs the study's protocol (grid columns j, runs i, j* = argmin of the mean "
        f"validation MSE, i* its best run, test on the fixed test set) on an extended grid "
        f"(`torchik.study.tuned`), {' or '.join(map(str, runs))} runs per column (the study's models: "
        f"{results.get('protocol', {}).get('runs')}). Test MS in rad²; test MS / {registry.RATIO_BASELINE}'s = the "
        f"row's test MS over the {registry.RATIO_BASELINE} baseline's; "
        "one fit = the selected setting's fit time per run; grid = every column and run (s, on this machine, "
        "under whatever load it carried). Figure: `figures/ms_vs_fit_time.png`.",
        "",
        f"| model | variant | selected | columns × runs | ξ_i*j* (rad²) | test MS (rad²) | test MS / "
        f"{registry.RATIO_BASELINE}'s | one fit (s) | grid (s) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        settings = _hp(r["selected"]) if r["selected"] else "defaults"
        lines.append(f"| {r['model']} | {r['kind']} | {settings} | {r['columns']} × {r['runs']} | {_e(r['val'])} | "
                     f"{_e(r['test_ms'])} | {_ratio(r['test_ms'], mlp)} | {_secs(r['one_fit_s'])} | "
                     f"{_secs(r['search_s'])} |")
    local = [r for r in rows if r["kind"] != "baseline" and _finite(r["test_ms"])]
    if local:
        best = min(local, key=lambda r: r["test_ms"])
        text = f"Best local model: {best['model']} ({best['kind']}), test MS {best['test_ms']:.2e}"
        if _finite(mlp) and mlp > 0:
            text += f", {best['test_ms'] / mlp:.3g}× the {registry.RATIO_BASELINE}'s {mlp:.2e}"
        lines += ["", text + "."]
        better = [n for n, t in tuned.items() if _finite(t["test_ms"]) and _finite(results["models"][n]["test_ms"])
                  and t["test_ms"] < results["models"][n]["test_ms"]]
        lines.append(f"The tuned variant's test MS is below the protocol's for {len(better)} of {len(tuned)} models"
                     f"{': ' + ', '.join(better) if better else ''}.")
    edge = [n for n, t in tuned.items() if t["grid_size"] > 1 and t["selected_index"] in (0, t["grid_size"] - 1)]
    if edge:
        lines.append(f"Tuned selections at an edge of their grid: {', '.join(edge)}.")
    return lines


def _metric_lines(results: dict) -> list[str]:
    """The local models with the ARD input metric (``results["metric_variants"]``) against the MLP: the table of
    the selection, the best local model's ratio and, where it is above 3×, where its error lies."""
    mv = results.get("metric_variants")
    if mv is None:
        return []
    lines = ["", "## Local models with a per-dimension input metric (outside the study's protocol)", ""]
    if not mv["variants"]:
        return lines + [f"Not fitted: {mv.get('note', 'no variant selected')}."]
    base = registry.RATIO_BASELINE
    mlp = results.get("baselines", {}).get(base, {}).get("test_ms")
    lines += [
        f"The tuned settings with ARD weights on standardized inputs, selected on validation splits only by "
        f"`scripts/bench_local_vs_mlp.py` (`{mv['source']}`); \"kept tuned\": the weighted model did not beat the "
        f"tuned one on validation, and the entry is the tuned model. Fitted once on run 0's training split, like "
        f"the baselines; test MS in rad²; near-singular share = the share of the model's squared test error on the "
        f"fifth of the test points nearest a singular configuration (least singular value of the position "
        f"Jacobian's square block).",
        "",
        f"| model | weights | settings | test MS (rad²) | test MS / {base}'s | near-singular share | fit (s) |",
        "|---|---|---|---|---|---|---|",
    ]
    for name, v in mv["variants"].items():
        weights = "kept tuned" if v["kept_tuned"] else ", ".join(f"{w:g}" for w in v["scale"])
        lines.append(f"| {name} | {weights} | {_hp(v['settings'])} | {_e(v['test_ms'])} | "
                     f"{_ratio(v['test_ms'], mlp)} | {v['near_singular_share']:.0%} | {_secs(v['fit_seconds'])} |")
    best_name = min(mv["variants"], key=lambda n: mv["variants"][n]["test_ms"])
    best = mv["variants"][best_name]
    if _finite(mlp) and mlp > 0:
        ratio = best["test_ms"] / mlp
        text = (f"Best of them: {best_name}, {ratio:.3g}× the {base}'s test MS ({best['test_ms']:.2e} against "
                f"{mlp:.2e}); ")
        if ratio <= 3:
            text += "within 3× of it."
        else:
            text += (f"not within 3× of it. {best['near_singular_share']:.0%} of its squared error lies on the "
                     f"near-singular fifth of the test points, where the inverse map's derivative is largest and "
                     f"changes fastest: a weight per input coordinate, the same everywhere, cannot follow it there "
                     f"(the measured frontier, over three re-splits: benchmarks/README.md, \"Local models against "
                     f"the MLP\").")
        text += (f" One split: the {base}'s own test MS varies 2–5× between re-splits, so the ratio does too; the "
                 "means over three re-splits are in benchmarks/README.md (\"Local models against the MLP\").")
        if results.get("protocol", {}).get("quick"):
            text += " This is a --quick run: the MLP was trained briefly, so this ratio shows the method only."
        lines += ["", text]
    return lines


def _secs(v) -> str:
    return "—" if not _finite(v) else (f"{v:.2g}" if v < 0.1 else f"{v:.1f}")


def measured_gap_lines(results: dict, ref_ms: dict) -> list[str]:
    """What the measured models (protocol, tuned, baselines) say about the study's best published test MS.

    Generated from ``results`` and ``ref_ms`` (the study's test MS per model): the lowest error measured here
    against the study's lowest, in factors and orders of magnitude, and what follows.
    """
    if not ref_ms:
        return []
    rows = [r for r in measured_rows(results) if _finite(r["test_ms"]) and r["test_ms"] > 0]
    if not rows:
        return []
    robot = results["robot"]
    study_name = min(ref_ms, key=ref_ms.get)
    study_ms = ref_ms[study_name]
    best = min(rows, key=lambda r: r["test_ms"])
    ratio = best["test_ms"] / study_ms
    kinds = sorted({r["kind"] for r in rows}, key=KINDS.index)
    what = {"protocol": "the six models under the study's rules", "tuned": "their tuned variants",
            "tuned+ARD": "those with the ARD input metric",
            "baseline": "the " + " and ".join(r["model"] for r in rows if r["kind"] == "baseline") + " baselines"}
    n_train = results.get("split", {}).get("train")
    lines = ["", "## The study's best figure against everything measured here", ""]
    text = (f"The study's best published test MS on {robot} is {study_name}'s {study_ms:.2e} rad². The lowest "
            f"measured here, over {', '.join(what[k] for k in kinds)}, on the same data set ({n_train} training "
            f"samples), is {best['model']} ({best['kind']}) at {best['test_ms']:.2e}: ")
    if ratio > 10:
        text += f"{ratio:.3g}× the study's, {math.log10(ratio):.1f} orders of magnitude above it."
    elif ratio < 0.1:
        text += f"{1 / ratio:.3g}× below the study's, {-math.log10(ratio):.1f} orders of magnitude."
    else:
        text += f"{ratio:.3g}× the study's, within a factor of 10."
    per_kind = []
    for k in kinds:
        r = min((r for r in rows if r["kind"] == k), key=lambda r: r["test_ms"])
        per_kind.append(f"best {k} {r['model']} {r['test_ms'] / study_ms:.3g}×")
    text += f" Against the study's figure: {'; '.join(per_kind)}."
    lines.append(text)
    baselines = [r for r in rows if r["kind"] == "baseline"]
    if ratio > 10:
        if baselines:
            baseline_gap = min(r["test_ms"] for r in baselines) / study_ms
            more = (f"Even the general-purpose regressors ({', '.join(r['model'] for r in baselines)}), fitted to the "
                    f"same samples and selected on validation, stay {baseline_gap:.3g}× above it, so at this data size "
                    "the published figure is not reached by any model measured here, local or not. A local model "
                    "reaching it would have to beat them by that factor on the same samples. The measurements do "
                    "not support the figure as a test MS of this protocol on this data set: it reflects something "
                    "other than what is measured here (another data set, metric or evaluation), or an error in "
                    "the publication.")
        else:
            more = ("No baseline was fitted (--no-baselines), so this run cannot say whether any model reaches the "
                    "figure at this data size.")
        if robot in reference.TEST_MS and robot != "planar2r":
            repeated = [n for n, v in reference.TEST_MS[robot].items()
                        if reference.TEST_MS.get("planar2r", {}).get(n) == v]
            if repeated:
                more += (f" Its column repeats the planar arm's values for {', '.join(repeated)} "
                         "(the known issue above).")
        lines += ["", more]
    elif ratio < 0.1:
        lines += ["", "Every model measured here is far below the study's figures, the local models under the "
                  "study's own rules included; with the known issue above, this points to the published figures, "
                  "not to the models."]
    else:
        lines += ["", "The study's figure is within reach of the models measured here."]
    if results.get("protocol", {}).get("quick"):
        lines += ["", "This is a --quick run: small grids, short training; these figures show the method only."]
    return lines


def write_outputs(root: Path, result: StudyResult, *, status: Callable[[str], None] | None = None) -> None:
    """Write ``results.json``, ``report.md`` and, as ``result`` asks, the figures and TensorBoard event files
    under ``root``; ``status`` (if given) is called with one line before and after the figures and the events."""
    say = status or (lambda line: None)
    write_json(root / "results.json", result.summary)
    write_text(root / "report.md", render_markdown(result.summary))
    figs = {}
    if result.figures:
        say(f"writing the figures to {root / 'figures'}")
        start = time.perf_counter()
        figs = write_figures(root, result)
        say(f"{len(figs)} figures written in {time.perf_counter() - start:.1f} s")
    if result.tensorboard:
        start = time.perf_counter()
        run = write_tensorboard(root, result, figs)
        say(f"TensorBoard events written to {run} in {time.perf_counter() - start:.1f} s")
    if figs:
        import matplotlib.pyplot as plt

        for fig in figs.values():
            plt.close(fig)
