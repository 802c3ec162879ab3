"""The study's figures and TensorBoard event files. The PNG figures mirror the reference study's Figures
22–41: mean and standard deviation of the validation MSE over each model's grid, desired vs estimated joint
trajectories, desired vs estimated scatter plots, the Cartesian trajectories (desired vs forward kinematics
of the prediction), the residual ECDFs of the two best models, the ACF of the best model's θ1 residuals with
95 % bounds, with input noise, the test MS against the noise level, and the test MS of every model (study
protocol, tuned variants, baselines) against its fit time. The TensorBoard writer logs, for
the study's models and their tuned variants, every run's validation MSE over the grid, the selected cells'
per-step curves and the test errors; for the baselines their test errors and fit times; and the figures.
matplotlib is imported lazily, with the Agg backend, so importing this module does not import it.
"""

from __future__ import annotations

import math
from pathlib import Path

import torch

from torchik._io import atomic_write
from torchik.study import reference
from torchik.study.grid_figures import plot_grid
from torchik.study.records import StudyResult

__all__ = ["new_run_dir", "write_figures", "write_tensorboard"]


def write_figures(root: Path, result: StudyResult) -> dict:
    """Write the PNG figures under ``root/figures``; return ``name -> matplotlib figure`` (still open)."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    # The figures stay open for TensorBoard: more than pyplot's 20 on purpose (they are closed after it).
    with matplotlib.rc_context({"figure.max_open_warning": 0}):
        return _write_figures(root, result)


def _write_figures(root: Path, result: StudyResult) -> dict:
    import matplotlib.pyplot as plt
    from matplotlib.ticker import MaxNLocator

    results, selections, tests, trajs = result.summary, result.selections, result.tests, result.trajs
    figdir = root / "figures"
    figdir.mkdir(parents=True, exist_ok=True)
    figs = {}

    def save(fig, name, **spacing):
        # tight_layout costs more than all the quick study's fits; fixed margins (``spacing`` overrides them),
        # and a tight bounding box at save so that no label is clipped.
        fig.subplots_adjust(**{"left": 0.12, "right": 0.97, "bottom": 0.12, "top": 0.9, "wspace": 0.35,
                               "hspace": 0.35, **spacing})
        atomic_write(figdir / f"{name}.png", lambda f: fig.savefig(f, format="png", dpi=DPI, bbox_inches="tight"))
        figs[name] = fig

    for name, sel in {**selections, **result.tuned_selections}.items():
        fig = plot_grid(name, [float(v) for v in sel.mu], [float(v) for v in sel.sigma], sel.columns, sel.j_star, plt)
        save(fig, f"val_mse_{name}")

    best2 = results["ranking"][:2]
    kinds = list(trajs)
    for name in best2 if kinds else ():
        n = tests[name].traj_pred[kinds[0]].shape[-1]
        # Figures 24–25: desired and estimated joint angles along each trajectory (one column per kind).
        fig, axes = plt.subplots(n, len(kinds), figsize=(4 * len(kinds), 1.3 * n + 0.8), squeeze=False)
        for c, kind in enumerate(kinds):
            theta, pred = trajs[kind][1], tests[name].traj_pred[kind]
            for k in range(n):
                ax = axes[k, c]
                if theta is not None:
                    ax.plot(theta[:, k].numpy(), "k-", lw=1, label="desired")
                ax.plot(pred[:, k].numpy(), "r--", lw=1, label="estimated")
                ax.set_ylabel(f"θ{k + 1} (rad)", fontsize=8)
            axes[-1, c].set_xlabel("trajectory point", fontsize=8)
            axes[0, c].set_title(f"{name}: {kind}", fontsize=9)
        axes[0, 0].legend(fontsize=7)
        save(fig, f"joints_{name}")
        # Figures 26–27: estimated against desired joint angles (one row per kind).
        fig, axes = plt.subplots(len(kinds), n, figsize=(2.1 * n, 2.2 * len(kinds)), squeeze=False)
        for r, kind in enumerate(kinds):
            theta, pred = trajs[kind][1], tests[name].traj_pred[kind]
            for k in range(n):
                ax = axes[r, k]
                if theta is None:
                    continue
                ax.plot(theta[:, k].numpy(), pred[:, k].numpy(), ".", ms=2)
                lo, hi = float(theta[:, k].min()), float(theta[:, k].max())
                ax.plot([lo, hi], [lo, hi], "k-", lw=0.6)
                ax.set_title(f"{kind} θ{k + 1}", fontsize=8)
                ax.set_xlabel("desired (rad)", fontsize=7)
                ax.set_ylabel("estimated (rad)", fontsize=7)
        fig.suptitle(f"{name}: estimated vs desired", fontsize=9)
        # Room between the rows for each panel's title above and the x label below.
        save(fig, f"scatter_{name}", hspace=0.75, wspace=0.45, top=0.86)
        # Figure 28: the Cartesian paths, desired and reached (FK of the prediction).
        fig = plt.figure(figsize=(4 * len(kinds), 4))
        for c, kind in enumerate(kinds):
            xd, xe = trajs[kind][0].numpy(), tests[name].traj_x[kind].numpy()
            if xd.shape[-1] == 2:
                ax = fig.add_subplot(1, len(kinds), c + 1)
                ax.plot(xd[:, 0], xd[:, 1], "k-", lw=1, label="desired")
                ax.plot(xe[:, 0], xe[:, 1], "r--", lw=1, label="estimated")
                ax.set_aspect("equal")
                ax.set(xlabel="x (m)", ylabel="y (m)")
            else:
                ax = fig.add_subplot(1, len(kinds), c + 1, projection="3d")
                ax.plot(xd[:, 0], xd[:, 1], xd[:, 2], "k-", lw=1, label="desired")
                ax.plot(xe[:, 0], xe[:, 1], xe[:, 2], "r--", lw=1, label="estimated")
                # Equal scales on the three axes: autoscaling would stretch a few-millimetre error to the
                # size of the path.
                ax.set_aspect("equal")
                ax.set(xlabel="x (m)", ylabel="y (m)", zlabel="z (m)")
            ax.set_title(f"{name}: {kind}", fontsize=9)
            # At most five ticks per axis: a few-centimetre path in metres has long tick labels.
            for axis in (ax.xaxis, ax.yaxis, *((ax.zaxis,) if hasattr(ax, "zaxis") else ())):
                axis.set_major_locator(MaxNLocator(5))
        ax.legend(fontsize=7)
        save(fig, f"cartesian_{name}", wspace=0.45)

    fig, ax = plt.subplots(figsize=(5, 3.5))
    for name in best2:
        r = tests[name].residuals.reshape(-1).sort().values.numpy()
        ax.step(r, (torch.arange(1, len(r) + 1) / len(r)).numpy(), where="post", label=name)
    ax.set(title="ECDF of test residuals (all joints)", xlabel="residual (rad)", ylabel="F(e)")
    ax.legend()
    save(fig, "ecdf")

    if "noise" in results:
        noise = results["noise"]
        levels = [0.0, *noise["levels_m"]]
        fig, ax = plt.subplots(figsize=(5, 3.5))
        for name, vals in noise["test_ms"].items():
            ys = [results["models"][name]["test_ms"], *vals]
            pts = [(lv, y) for lv, y in zip(levels, ys) if y is not None and y > 0]
            if pts:
                ax.plot(*zip(*pts), marker="o", label=name)
        ax.set(title="Test MS (rad²) vs training-input noise", xlabel="noise std σ (m)", ylabel="rad²", yscale="log")
        ax.legend(fontsize=7)
        save(fig, "noise")

    fig = ms_vs_fit_time(results, plt)
    if fig is not None:
        save(fig, "ms_vs_fit_time")

    acf_ = results["acf"]
    fig, ax = plt.subplots(figsize=(5, 3.2))
    ax.stem(acf_["lags"], acf_["values"], basefmt=" ", label="r(τ)")
    for s in (1, -1):
        ax.axhline(s * acf_["bound"], color="r", ls="--", lw=0.8,
                   label=f"95 % bounds ±{acf_['bound']:.3g}" if s == 1 else None)
    ax.set(title=f"ACF of {acf_['model']} θ1 test residuals", xlabel="lag τ (test samples)", ylabel="r(τ)")
    ax.legend(fontsize=7)
    save(fig, "acf")
    return figs


DPI = 150
"""Resolution of the saved figures (dots per inch)."""

_KIND_MARKER = {"protocol": "o", "tuned": "^", "tuned+ARD": "D", "baseline": "s"}


def ms_vs_fit_time(results: dict, plt):
    """Test MS against fit time, log-log, for every model of ``results``: the study's models, their tuned
    variants, those with the ARD input metric and the baselines (the figure ``ms_vs_fit_time``; ``None`` when
    nothing is finite and positive).

    Left: one fit of the selected setting (a study model's selected cell's time per run; a baseline's whole
    fit, its own selection included). Right: the whole selection (every grid column and run; a baseline's one
    fit). One colour per model, one marker per kind (circle: study protocol, triangle: tuned, diamond: tuned
    with ARD weights, square: baseline); a line joins a model's protocol and tuned points; a dotted line marks the study's best
    published test MS for the robot's own data set.

    Args:
        results: The content of ``results.json``.
        plt: ``matplotlib.pyplot`` (Agg backend).
    """
    from torchik.study.compare import measured_rows

    rows = [r for r in measured_rows(results) if r["test_ms"] is not None and r["test_ms"] > 0 and math.isfinite(r["test_ms"])]
    if not rows:
        return None
    names = list(dict.fromkeys(r["model"] for r in rows))
    # The study's best published test MS, for the study's own data sets (a sampled one is not comparable).
    ref = reference.TEST_MS.get(results["robot"]) if results.get("data_set", {}).get("sampling", "grid") == "grid" else None
    study_best = min(ref.items(), key=lambda kv: kv[1]) if ref else None
    colour = {n: f"C{i % 10}" for i, n in enumerate(names)}
    fig, axes = plt.subplots(1, 2, figsize=(10, 4.2), sharey=True)
    for ax, key, xlabel in ((axes[0], "one_fit_s", "fit time of the selected setting, one fit (s)"),
                            (axes[1], "search_s", "fit time of the whole selection, every column and run (s)")):
        for name in names:
            pts = [r for r in rows if r["model"] == name and r[key] is not None and r[key] > 0]
            if len(pts) > 1:
                ax.plot([r[key] for r in pts], [r["test_ms"] for r in pts], "-", color=colour[name], lw=0.7, alpha=0.6)
            for r in pts:
                ax.plot(r[key], r["test_ms"], _KIND_MARKER[r["kind"]], color=colour[name], ms=7,
                        mfc="none" if r["kind"] == "protocol" else colour[name])
        if study_best is not None:
            ax.axhline(study_best[1], color="k", ls=":", lw=0.8)
        ax.set(xscale="log", yscale="log", xlabel=xlabel)
        ax.grid(True, which="major", lw=0.3, alpha=0.5)
    axes[0].set_ylabel("test MS (rad²)")
    from matplotlib.lines import Line2D

    handles = [Line2D([], [], marker=m, ls="", color="k", mfc="none" if k == "protocol" else "k",
                      label={"protocol": "study protocol", "tuned": "tuned", "tuned+ARD": "tuned + ARD weights",
                             "baseline": "baseline"}[k])
               for k, m in _KIND_MARKER.items() if any(r["kind"] == k for r in rows)]
    if study_best is not None:
        handles.append(Line2D([], [], color="k", ls=":", lw=0.8,
                              label=f"study's best published ({study_best[0]} {study_best[1]:.1e})"))
    # The models by colour in a legend rather than as text beside each point, where names of nearby points
    # overlap.
    models = [Line2D([], [], marker="o", ls="-", lw=0.7, color=colour[n], label=n) for n in names]
    # Below the panels, so it hides no point (the tight bounding box at save keeps it in the file).
    fig.legend(handles=models, fontsize=7, loc="upper center", ncol=len(models), bbox_to_anchor=(0.5, -0.02),
               frameon=False)
    fig.legend(handles=handles, fontsize=7, loc="upper center", ncol=len(handles), bbox_to_anchor=(0.5, -0.08))
    fig.suptitle(f"{results['robot']}: test MS vs fit time", fontsize=10)
    return fig


def new_run_dir(parent: Path) -> Path:
    """A fresh ``parent/run_NNN`` folder (one more than the highest present), created.

    One TensorBoard run per study invocation: writing a second invocation's events into the same folder would
    draw both invocations' curves as one run, doubling every point.
    """
    parent.mkdir(parents=True, exist_ok=True)
    taken = [int(p.name[4:]) for p in parent.glob("run_*") if p.name[4:].isdigit()]
    run = parent / f"run_{max(taken, default=-1) + 1:03d}"
    run.mkdir()
    return run


def write_tensorboard(root: Path, result: StudyResult, figs: dict) -> Path:
    """Write TensorBoard event files into a new run folder ``root/tensorboard/run_NNN``: for every study model
    and every tuned variant (``RBFN-tuned``, ...), each run's validation MSE over the grid, its mean and
    standard deviation, the selected column and the test MS and per-joint MSE; the selected cells' per-step
    curves; for every baseline (``MLP``, ``GP``) its test MS, per-joint MSE and fit time; and the figures
    ``figs``.

    Tags: ``<model>/val_mse_mean`` (step = grid column j), ``<model>/val_mse/runNN``, ``<model>/selected/j``,
    ``<model>/test/ms``, ``<model>/test/mse_theta<k>``, ``<model>/fit_seconds``; the baselines have no grid, so
    only the last three.

    Returns:
        The run folder written.
    """
    from torch.utils.tensorboard import SummaryWriter

    results, curves = result.summary, result.curves
    tuned = {t["name"]: t for t in results.get("tuned", {}).values()}
    tbdir = new_run_dir(root / "tensorboard")
    writer = SummaryWriter(log_dir=str(tbdir))
    try:
        for name, sel in {**result.selections, **result.tuned_selections}.items():
            xi = sel.xi  # [J, R]
            for j in range(xi.shape[0]):
                if math.isfinite(float(sel.mu[j])):
                    writer.add_scalar(f"{name}/val_mse_mean", float(sel.mu[j]), j)
                    writer.add_scalar(f"{name}/val_mse_std", float(sel.sigma[j]), j)
                for r in range(xi.shape[1]):
                    if math.isfinite(float(xi[j, r])):
                        writer.add_scalar(f"{name}/val_mse/run{r:02d}", float(xi[j, r]), j)
            writer.add_scalar(f"{name}/selected/j", sel.j_star, 0)
            for step, (tr, va) in enumerate(curves.get(name, [])):
                writer.add_scalar(f"{name}/selected/train/mse", tr, step)
                writer.add_scalar(f"{name}/selected/val/mse", va, step)
            _test_scalars(writer, name, results["models"].get(name) or tuned.get(name))
        for name, b in results.get("baselines", {}).items():
            _test_scalars(writer, name, b)
        for fname, fig in figs.items():
            writer.add_figure(f"figures/{fname}", fig, close=False)
    finally:
        writer.close()
    return tbdir


def _test_scalars(writer, name: str, row: dict | None) -> None:
    """A model's or a baseline's test MS, per-joint test MSE and fit time (nothing for an unfitted baseline)."""
    if not row or "error" in row:
        return
    if row.get("test_ms") is not None:
        writer.add_scalar(f"{name}/test/ms", row["test_ms"], 0)
    for k, v in enumerate(row.get("test_joint_mse", []), 1):
        if v is not None and math.isfinite(v):
            writer.add_scalar(f"{name}/test/mse_theta{k}", v, 0)
    if row.get("fit_seconds") is not None:
        writer.add_scalar(f"{name}/fit_seconds", row["fit_seconds"], 0)
