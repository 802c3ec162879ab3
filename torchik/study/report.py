"""Outputs of a study run: ``results.json``, ``report.md``, PNG figures and TensorBoard event files.

The figures mirror the reference study's Figures 22–41: mean and standard deviation of the validation MSE
over each model's grid, desired vs estimated joint trajectories, desired vs estimated scatter plots, the
Cartesian trajectories (desired vs forward kinematics of the prediction), the residual ECDFs of the two best
models and the ACF of the best model's θ1 residuals with 95 % bounds. matplotlib is imported lazily, with
the Agg backend.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

import torch

from torchik.study import reference

__all__ = ["write_outputs", "write_json", "render_markdown"]


def write_json(obj, path: Path) -> None:
    """Write JSON atomically (tmp file + rename)."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(obj, indent=2, sort_keys=False) + "\n")
    os.replace(tmp, path)


def _write_text(text: str, path: Path) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


# ------------------------------------------------------------------------------------------------ markdown
def _e(v) -> str:
    return "—" if v is None or (isinstance(v, float) and not math.isfinite(v)) else f"{v:.4e}"


def _ratio(ours, theirs) -> str:
    if ours is None or theirs is None or theirs == 0 or not math.isfinite(ours):
        return "—"
    return f"{ours / theirs:.3g}"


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


def _gap_sentence(name: str, ours: float | None, theirs: float | None, robot: str) -> str | None:
    if ours is None or theirs is None or theirs <= 0:
        return None
    r = ours / theirs
    if 0.1 <= r <= 10:
        return None
    direction = "lower" if r < 1 else "higher"
    why = []
    if robot == "hp6":
        why.append("the study's HP6 MS column repeats its planar values (LMN 1.1851e-07, LWR 3.7442e-06, KSOM "
                   "3.7007e-03 appear in both), so its HP6 figures are not a reliable target")
    if robot == "puma560":
        why.append("the study's PUMA test MS (~3e-2 rad², i.e. ~0.17 rad per joint) is inconsistent with its "
                   "1e-5 m trajectory errors; our data set uses one continuous IK branch with unwrapped angles "
                   "(study.md §3), which removes the discontinuities such a large joint error suggests")
    if robot == "planar2r" and name in ("RBFN", "LMN", "LWR") and r > 1:
        why.append("the planar map θ2 = acos(·) has a square-root singularity on the outer boundary θ2 = 0 of "
                   "the data set, which limits every smooth fit near the boundary")
    if name in ("LLM", "LMN") and r < 1:
        why.append("torchik's local maps are affine [1; x] (study.md §5 known issue; the study omits the "
                   "constant term), which fits each cell far better")
    if name == "LWR" and r < 1:
        why.append("torchik weights the local fit by W (Schaal's LWR) where the study used plain OLS on the kept "
                   "samples")
    if name == "KSOM":
        why.append("KSOM's error depends strongly on K and the map size; the study selected a 23×23 map for the "
                   "planar arm, outside its stated 16..121 grid, which torchik keeps")
    if name == "CP" and r > 1:
        why.append("CP's prediction is piecewise constant, so its error depends on map size and SOM annealing "
                   "schedule, which the study does not fully state")
    text = f"- **{name}**: our test MS is {1 / r if r < 1 else r:.3g}× {direction} than the study's."
    if why:
        text += " Likely causes: " + "; ".join(why) + "."
    return text


def render_markdown(results: dict) -> str:
    """The report: tables mirroring the study's Tables 3–12, ours beside theirs, and a discussion."""
    robot = results["robot"]
    models = results["models"]
    ranking = results["ranking"]
    unit = reference.TRAJ_UNIT_M.get(robot, 1.0)
    ref_ms = reference.TEST_MS.get(robot, {})
    lines = [
        f"# Comparative study — {robot}",
        "",
        f"{results['n_samples']} samples; split train/val/test = {results['split']['train']}/"
        f"{results['split']['val']}/{results['split']['test']} (the pool re-split per run, the test set fixed). "
        "Study figures are the dissertation's published numbers (torchik.study.reference); ratio = ours / "
        "theirs. Joint errors in rad².",
        "",
        "## Selected hyper-parameters (study Tables 3–5)",
        "",
        "| model | ours | best run | ξ_i*j* ours | study | ξ_i*j* study | ratio |",
        "|---|---|---|---|---|---|---|",
    ]
    for name, m in models.items():
        ref_xi = reference.SELECTION_XI.get(robot, {}).get(name)
        lines.append(
            f"| {name} | {_hp(m['selected'])} | {m['best_run']} | {_e(m.get('selected_val_mse'))} | "
            f"{_ref_hp(reference.SELECTED.get(robot, {}).get(name))} | {_e(ref_xi)} | "
            f"{_ratio(m.get('selected_val_mse'), ref_xi)} |"
        )
    n_joints = len(next(iter(models.values()))["test_joint_mse"]) if models else 0
    joint_cols = " | ".join(f"ξ(θ{k + 1})" for k in range(n_joints))
    lines += [
        "",
        "## Test errors and ranking by MS (study Tables 6, 8, 10)",
        "",
        f"| rank | model | {joint_cols} | MS ours | MS study | ratio |",
        "|---|---|" + "---|" * n_joints + "---|---|---|",
    ]
    for rank, name in enumerate(ranking, 1):
        m = models[name]
        joints = " | ".join(_e(v) for v in m["test_joint_mse"])
        lines.append(f"| {rank} | {name} | {joints} | {_e(m['test_ms'])} | {_e(ref_ms.get(name))} | "
                     f"{_ratio(m['test_ms'], ref_ms.get(name))} |")
    study_order = sorted(ref_ms, key=ref_ms.get)
    lines += ["", f"Study ranking: {', '.join(study_order)}. Ours: {', '.join(ranking)}.", ""]

    kinds = list(next(iter(models.values()))["trajectories"]) if models else []
    unit_name = "cm" if unit == 0.01 else "m"
    ref_traj = reference.TRAJECTORY.get(robot, {})
    lines += [
        f"## Trajectory distances d, {unit_name} (study Tables 7, 9, 11)",
        "",
        "| model | " + " | ".join(f"d {k} ours | d {k} study | ratio" for k in kinds) + " | MStraj ours | MStraj study | in-domain share |",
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
    ref_ks = reference.KS.get(robot)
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
                  "| model | σ = 0 | " + " | ".join(f"σ = {s:g} m" for s in noise["levels_m"]) + " |",
                  "|---|---|" + "---|" * len(noise["levels_m"])]
        for name, vals in noise["test_ms"].items():
            lines.append(f"| {name} | {_e(models[name]['test_ms'])} | " + " | ".join(_e(v) for v in vals) + " |")

    lines += ["", "## Discussion of large gaps (ratio outside 0.1–10)", ""]
    gaps = [s for s in (_gap_sentence(n, models[n]["test_ms"], ref_ms.get(n), robot) for n in models) if s]
    lines += gaps or ["No model's test MS differs from the study's by more than a factor of 10."]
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
    if robot == "planar2r":
        lines.append("- Planar trajectory distances are compared in cm, the study's unit (ours are computed in m).")
    lines += ["", "Figures: `figures/`; TensorBoard: `tensorboard/`.", ""]
    return "\n".join(lines)


# ------------------------------------------------------------------------------------------------ figures
def _figures(root: Path, results, selections, tests, splits, trajs, robot) -> dict:
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    figdir = root / "figures"
    figdir.mkdir(parents=True, exist_ok=True)
    figs = {}

    def save(fig, name):
        # tight_layout costs more than all the quick study's fits; fixed margins are good enough here.
        fig.subplots_adjust(left=0.12, right=0.97, bottom=0.12, top=0.9, wspace=0.35, hspace=0.35)
        path = figdir / f"{name}.png"
        tmp = path.with_name(f".{path.stem}.{os.getpid()}.tmp.png")
        fig.savefig(tmp, dpi=80)
        os.replace(tmp, path)
        figs[name] = fig

    for name, sel in selections.items():
        fig, (a1, a2) = plt.subplots(1, 2, figsize=(9, 3.2))
        x = range(len(sel["mu"]))
        a1.plot(x, sel["mu"].numpy(), marker=".")
        a1.axvline(sel["j_star"], color="r", ls="--", lw=0.8)
        a1.set(title=f"{name}: mean validation MSE μj", xlabel="grid column j", ylabel="rad²", yscale="log")
        a2.plot(x, sel["sigma"].numpy(), marker=".", color="C1")
        a2.set(title=f"{name}: std σj", xlabel="grid column j", yscale="log")
        save(fig, f"val_mse_{name}")

    best2 = results["ranking"][:2]
    kinds = list(trajs)
    for name in best2 if kinds else ():
        n = tests[name]["traj_pred"][kinds[0]].shape[-1]
        # Figures 24–25: desired and estimated joint angles along each trajectory (one column per kind).
        fig, axes = plt.subplots(n, len(kinds), figsize=(4 * len(kinds), 1.3 * n + 0.8), squeeze=False)
        for c, kind in enumerate(kinds):
            theta, pred = trajs[kind][1], tests[name]["traj_pred"][kind]
            for k in range(n):
                ax = axes[k, c]
                if theta is not None:
                    ax.plot(theta[:, k].numpy(), "k-", lw=1, label="desired")
                ax.plot(pred[:, k].numpy(), "r--", lw=1, label="estimated")
                ax.set_ylabel(f"θ{k + 1}", fontsize=8)
            axes[0, c].set_title(f"{name}: {kind}", fontsize=9)
        axes[0, 0].legend(fontsize=7)
        save(fig, f"joints_{name}")
        # Figures 26–27: estimated against desired joint angles (one row per kind).
        fig, axes = plt.subplots(len(kinds), n, figsize=(2.1 * n, 2.2 * len(kinds)), squeeze=False)
        for r, kind in enumerate(kinds):
            theta, pred = trajs[kind][1], tests[name]["traj_pred"][kind]
            for k in range(n):
                ax = axes[r, k]
                if theta is None:
                    continue
                ax.plot(theta[:, k].numpy(), pred[:, k].numpy(), ".", ms=2)
                lo, hi = float(theta[:, k].min()), float(theta[:, k].max())
                ax.plot([lo, hi], [lo, hi], "k-", lw=0.6)
                ax.set_title(f"{kind} θ{k + 1}", fontsize=8)
        fig.suptitle(f"{name}: estimated vs desired", fontsize=9)
        save(fig, f"scatter_{name}")
        # Figure 28: the Cartesian paths, desired and reached (FK of the prediction).
        fig = plt.figure(figsize=(4 * len(kinds), 4))
        for c, kind in enumerate(kinds):
            xd, xe = trajs[kind][0].numpy(), tests[name]["traj_x"][kind].numpy()
            if xd.shape[-1] == 2:
                ax = fig.add_subplot(1, len(kinds), c + 1)
                ax.plot(xd[:, 0], xd[:, 1], "k-", lw=1, label="desired")
                ax.plot(xe[:, 0], xe[:, 1], "r--", lw=1, label="estimated")
                ax.set_aspect("equal")
            else:
                ax = fig.add_subplot(1, len(kinds), c + 1, projection="3d")
                ax.plot(xd[:, 0], xd[:, 1], xd[:, 2], "k-", lw=1, label="desired")
                ax.plot(xe[:, 0], xe[:, 1], xe[:, 2], "r--", lw=1, label="estimated")
            ax.set_title(f"{name}: {kind}", fontsize=9)
        ax.legend(fontsize=7)
        save(fig, f"cartesian_{name}")

    fig, ax = plt.subplots(figsize=(5, 3.5))
    for name in best2:
        r = tests[name]["residuals"].reshape(-1).sort().values.numpy()
        ax.step(r, (torch.arange(1, len(r) + 1) / len(r)).numpy(), where="post", label=name)
    ax.set(title="ECDF of test residuals (all joints)", xlabel="residual (rad)", ylabel="F(e)")
    ax.legend()
    save(fig, "ecdf")

    acf_ = results["acf"]
    fig, ax = plt.subplots(figsize=(5, 3.2))
    ax.stem(acf_["lags"], acf_["values"], basefmt=" ")
    for s in (1, -1):
        ax.axhline(s * acf_["bound"], color="r", ls="--", lw=0.8)
    ax.set(title=f"ACF of {acf_['model']} θ1 test residuals", xlabel="lag", ylabel="r(τ)")
    save(fig, "acf")
    return figs


def _tensorboard(root: Path, results, selections, curves, figs) -> None:
    from torch.utils.tensorboard import SummaryWriter

    tbdir = root / "tensorboard"
    writer = SummaryWriter(log_dir=str(tbdir))
    try:
        for name, sel in selections.items():
            xi = sel["xi"]
            for j in range(xi.shape[1]):
                if math.isfinite(float(sel["mu"][j])):
                    writer.add_scalar(f"{name}/val_mse_mean", float(sel["mu"][j]), j)
                    writer.add_scalar(f"{name}/val_mse_std", float(sel["sigma"][j]), j)
                for r in range(xi.shape[0]):
                    if math.isfinite(float(xi[r, j])):
                        writer.add_scalar(f"{name}/val_mse/run{r:02d}", float(xi[r, j]), j)
            for step, (tr, va) in enumerate(curves.get(name, [])):
                writer.add_scalar(f"{name}/selected/train/mse", tr, step)
                writer.add_scalar(f"{name}/selected/val/mse", va, step)
            m = results["models"][name]
            if m["test_ms"] is not None:
                writer.add_scalar(f"{name}/test/ms", m["test_ms"], 0)
        for fname, fig in figs.items():
            writer.add_figure(f"figures/{fname}", fig, close=False)
    finally:
        writer.close()


def write_outputs(root: Path, results, selections, tests, splits, trajs, robot, cfg, curves) -> None:
    """Write results.json, report.md, figures and TensorBoard event files under ``root``."""
    write_json(results, root / "results.json")
    _write_text(render_markdown(results), root / "report.md")
    figs = _figures(root, results, selections, tests, splits, trajs, robot) if cfg.figures else {}
    if cfg.tensorboard:
        _tensorboard(root, results, selections, curves, figs)
    if figs:
        import matplotlib.pyplot as plt

        for fig in figs.values():
            plt.close(fig)
