"""The comparative study's protocol (§6 of the reference) for one robot.

For every model and every column j of its grid, nr runs are trained (one ``fit_ensemble`` call per fit
point, the runs batched), each on its own re-split of the train+validation pool, giving the matrix ξ
[nr × nq] of validation MSE. The column j* = argmin μj and its best run i* are selected; that fitted model
is tested: per-joint test MSE, MS, trajectory distances through forward kinematics. The models are ranked
by test MS; the two best are compared with a two-sample KS test of their residuals, and the ACF of the
best model's θ1 residuals is computed.

Every fit point's runs are cached as one file ``cache/<model>/<key>.pt`` (validation MSE of every variant
and the fitted state of every run), written atomically, so a killed study resumes where it stopped and
the selected model is reloaded, not refitted. Seeds are derived from the study seed, the model, the fit
point and the run, so the same seed gives the same numbers.

Beyond the study: any URDF robot runs through the same protocol on joint-uniform samples and its
``joint_path`` trajectory; ``input_noise`` refits each selected model on noisy training inputs
(:func:`noisy_training_inputs`); every selected model's out-of-domain flag is checked on the trajectories and on
them shifted by ``FAR_SHIFT_M``; ``results["diagnostics"]`` holds the measurements behind the report's
discussion of gaps (boundary share of the planar error, LMN blending, LWR bandwidth).

The data sets, splits and trajectories live in :mod:`torchik.study.splits`, the cache in
:mod:`torchik.study.cache`, the diagnostics in :mod:`torchik.study.diagnostics`; this module is the protocol:
its settings, seeds, fitting, selection and testing.
"""

from __future__ import annotations

import hashlib
import math
import sys
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import torch
from torch import Tensor

from torchik import metrics
from torchik.study.cache import atomic_save, cell_meta, load_cell
from torchik.study.grids import MODEL_NAMES, FitPoint, columns, model_grid
from torchik.study.splits import (
    Splits,
    config_joint_ranges,
    data_set_info,
    make_dataset,
    make_splits,
    noisy_training_inputs,
    trajectories,
)

__all__ = ["StudyConfig", "StudyStats", "run_study", "derive_seed", "build_model", "apply_variant",
           "noisy_training_inputs", "FAR_SHIFT_M", "BOUNDARY_MARGIN"]

#: Significance level of the KS test.
KS_ALPHA = 0.05
#: Largest lag of the residual ACF.
ACF_MAX_LAG = 20
#: Shift (metres, along the first task axis) of the trajectories used to check the out-of-domain flag: every
#: shifted point lies far outside the training region and should be flagged.
FAR_SHIFT_M = 1.0
#: Planar arm: test samples with θ2 < margin or θ2 > π − margin are "near the data set's boundary", where
#: dθ/dx is unbounded (θ2 → 0 outer reach, θ2 → π folded arm).
BOUNDARY_MARGIN = 0.2


@dataclass
class StudyConfig:
    """Settings of one study run (see :func:`torchik.study.main` for the command line).

    ``robot`` is a built-in name or a URDF path. A robot without the study's grid data set (any URDF, or a
    built-in with another ``end_link``) gets ``samples`` joint vectors drawn uniformly in ``joint_ranges``
    (``[dof, 2]`` radians, default its joint limits) and the ``joint_path`` trajectory inside those ranges.
    """

    robot: str
    samples: int = 2000
    joint_ranges: tuple[tuple[float, float], ...] | None = None
    end_link: str | None = None
    models: tuple[str, ...] = MODEL_NAMES
    runs: int = 10
    quick: bool = False
    seed: int = 0
    out: Path = Path("results")
    input_noise: tuple[float, ...] = ()
    progress: bool = True
    #: Worker processes for the fits (1: everything in this process). Each worker runs torch single-threaded.
    jobs: int = 1
    tensorboard: bool = True
    figures: bool = True
    #: Replaces the grid of the named models (tests use tiny grids).
    grid_override: dict[str, list[FitPoint]] = field(default_factory=dict)
    #: Called after every finished fit point as ``on_cell(model, key, cached)``; tests raise in it to
    #: simulate an interruption.
    on_cell: Callable[[str, str, bool], None] | None = None


@dataclass
class StudyStats:
    """What a study run did: fit points fitted now and fit points read from the cache."""

    fitted: list[tuple[str, str]] = field(default_factory=list)
    cached: list[tuple[str, str]] = field(default_factory=list)


def derive_seed(seed: int, *parts: object) -> int:
    """A deterministic 31-bit seed from the study seed and the parts naming a cell (model, hp, run)."""
    if parts and parts[0] in ("RBFN", "LMN"):
        # RBFN and LMN with the same Q and run draw the same K-means initialization (so the same centres):
        # their comparison is then about the output layer alone.
        parts = ("KMEANS", *parts[1:])
    text = "|".join([str(seed), *map(str, parts)])
    return int.from_bytes(hashlib.blake2b(text.encode(), digest_size=8).digest(), "little") % (2**31 - 1)


# ---------------------------------------------------------------------------------------------- models
def _model_class(name: str):
    import torchik.models as tm

    module = __import__(f"torchik.models.{name.lower()}", fromlist=[name])
    return getattr(module, name, None) or getattr(tm, name)


def build_model(name: str, kwargs: dict, seed: int):
    """A fresh, unfitted model ``name(**kwargs, seed=seed)`` (LWR takes no seed: it is deterministic)."""
    cls = _model_class(name)
    if name == "LWR":
        return cls(**kwargs)
    return cls(**kwargs, seed=seed)


def apply_variant(name: str, model, variant: dict, x_val: Tensor) -> dict:
    """Set a variant's hyper-parameter on a fitted model; return what the report shows for it.

    KSOM: the number of winners K. LWR: the cutoff w_cut = mean(W) + 0.1 K with W the weights of the
    validation queries ``x_val`` (a cutoff at or below zero cuts nothing, the study's "no cut").
    """
    if name == "KSOM" and "K" in variant:
        model.k = int(variant["K"])
        return {"K": int(variant["K"])}
    if name == "LWR" and "K" in variant:
        w_mean = float(model.mean_weight(x_val))
        w_cut = w_mean + 0.1 * variant["K"]
        # LWR accepts cutoffs in [0, 1): below 0 nothing is cut, at 1 or above everything would be (LWR then
        # keeps each query's heaviest sample), so the rule's value is clamped into that range.
        model.cutoff = min(max(w_cut, 0.0), 1.0 - 1e-12)
        return {"K": int(variant["K"]), "w_cut": w_cut, "mean_W": w_mean}
    return {}


# ---------------------------------------------------------------------------------------------- protocol
class _Progress:
    def __init__(self, total: int, enabled: bool, desc: str) -> None:
        self._bar = None
        if enabled:
            try:
                from tqdm.auto import tqdm

                self._bar = tqdm(total=total, desc=desc, unit="run", file=sys.stderr, leave=False)
            except ImportError:
                self._bar = None

    def update(self, n: int, postfix: str = "") -> None:
        if self._bar is not None:
            self._bar.set_postfix_str(postfix, refresh=False)
            self._bar.update(n)

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()


def _fit_point(name: str, point: FitPoint, splits: Splits, cfg: StudyConfig) -> dict:
    """Fit ``runs`` models of one fit point (one ``fit_ensemble`` call) and score every variant."""
    cls = _model_class(name)
    seeds = [derive_seed(cfg.seed, name, point.key, r) for r in range(cfg.runs)]
    models = [build_model(name, point.kwargs, s) for s in seeds]
    n_var = len(point.variants)
    val = torch.full((cfg.runs, n_var), math.inf, dtype=torch.float64)
    shown: list[list[dict]] = [[{} for _ in range(n_var)] for _ in range(cfg.runs)]
    states = []
    failed = None
    with warnings.catch_warnings(record=True) as caught:
        # Rank-deficient cells are expected in a grid sweep (tiny Voronoi cells, large K); they are recorded
        # in the cache entry instead of flooding the terminal.
        warnings.simplefilter("always")
        t0 = time.perf_counter()
        try:
            models = cls.fit_ensemble(models, splits.train_x, splits.train_theta)
        except (ValueError, RuntimeError) as exc:
            # ValueError: e.g. more units than samples, the column is infeasible. RuntimeError: a numerical
            # failure inside a model's kernel. Either way the column is scored inf rather than ending the study.
            failed = f"{type(exc).__name__}: {exc}"
        seconds = time.perf_counter() - t0
        if failed is None:
            for r, model in enumerate(models):
                for v, variant in enumerate(point.variants):
                    shown[r][v] = apply_variant(name, model, variant, splits.val_x[r])
                    with torch.no_grad():
                        pred = model(splits.val_x[r])
                    err = float(metrics.mse(pred, splits.val_theta[r]))
                    val[r, v] = err if math.isfinite(err) else math.inf
                states.append({k: t.detach().clone() if isinstance(t, Tensor) else t for k, t in model.state_dict().items()})
    return {"val_mse": val, "shown": shown, "states": states, "seconds": seconds, "error": failed, "seeds": seeds,
            "warnings": sorted({str(w.message) for w in caught})[:5]}


def _points(name: str, cfg: StudyConfig, task_dim: int) -> list[FitPoint]:
    return cfg.grid_override.get(name) or model_grid(name, task_dim, quick=cfg.quick)


def _worker_init() -> None:
    torch.set_num_threads(1)
    warnings.simplefilter("ignore")


def _worker_fit(name: str, point: FitPoint, splits: Splits, cfg: StudyConfig, path: Path, meta: dict) -> dict | None:
    entry = _fit_point(name, point, splits, cfg)
    entry["meta"] = meta
    if entry["error"] is None:
        atomic_save(entry, path)
        return None
    return entry


def _prefit_parallel(cfg: StudyConfig, splits: Splits, root: Path, bar: _Progress) -> dict[tuple[str, str], dict | None]:
    """Fit every uncached fit point in ``cfg.jobs`` worker processes; each writes its own cache entry.

    Returns ``(model, key) -> None`` for the points fitted and cached, or the (uncached) entry of a failed one.
    """
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor, as_completed

    todo = []
    for name in cfg.models:
        for point in _points(name, cfg, splits.test_x.shape[-1]):
            path = root / "cache" / name / f"{point.key}.pt"
            meta = cell_meta(point, splits, cfg)
            if load_cell(path, meta) is None:
                todo.append((name, point, path, meta))
    if not todo:
        return {}
    # Big maps and many centres first, so that the last jobs to finish are short ones.
    todo.sort(key=lambda t: -(t[1].hp.get("units", 0) * 10 + t[1].hp.get("Q", 0)))
    light = StudyConfig(robot=cfg.robot, models=cfg.models, runs=cfg.runs, quick=cfg.quick, seed=cfg.seed)
    done = {}
    ctx = multiprocessing.get_context("spawn")  # fork after torch has started threads can hang
    with ProcessPoolExecutor(max_workers=cfg.jobs, mp_context=ctx, initializer=_worker_init) as pool:
        futures = {pool.submit(_worker_fit, n, p, splits, light, path, meta): (n, p.key) for n, p, path, meta in todo}
        for fut in as_completed(futures):
            done[futures[fut]] = fut.result()
            bar.update(cfg.runs, " ".join(futures[fut]))
    return done


def _run_model(name: str, splits: Splits, cfg: StudyConfig, stats: StudyStats, bar: _Progress, root: Path,
               prefitted: dict[tuple[str, str], dict | None] | None = None) -> dict:
    prefitted = prefitted or {}
    points = _points(name, cfg, splits.test_x.shape[-1])
    entries = []
    for point in points:
        path = root / "cache" / name / f"{point.key}.pt"
        meta = cell_meta(point, splits, cfg)
        entry = prefitted.get((name, point.key)) or load_cell(path, meta)
        cached = entry is not None and (name, point.key) not in prefitted
        if (name, point.key) in prefitted:
            stats.fitted.append((name, point.key))
        elif cached:
            stats.cached.append((name, point.key))
        else:
            entry = _fit_point(name, point, splits, cfg)
            entry["meta"] = meta
            if entry["error"] is None:  # a failure is retried on the next run, never cached
                atomic_save(entry, path)
            stats.fitted.append((name, point.key))
        if entry is None:
            raise RuntimeError(f"study: the worker's cache entry {path} could not be read back")
        entries.append(entry)
        if (name, point.key) not in prefitted:
            bar.update(cfg.runs, f"{name} {point.key}")
        if cfg.on_cell is not None:
            cfg.on_cell(name, point.key, cached)
    cols = columns(points)
    xi = torch.stack([entries[i]["val_mse"][:, v] for i, v, _ in cols], dim=1)  # [nr, nq]
    finite = torch.where(torch.isfinite(xi), xi, torch.nan)
    mu = finite.nanmean(dim=0)
    sigma = torch.stack([c[torch.isfinite(c)].std() if int(torch.isfinite(c).sum()) > 1 else torch.tensor(0.0, dtype=xi.dtype)
                         for c in xi.T]) if xi.shape[1] else xi.new_zeros(0)
    if not bool(torch.isfinite(mu).any()):
        raise ValueError(f"study: every grid point of {name} failed to fit: {entries[0]['error']}")
    j_star = int(torch.where(torch.isfinite(mu), mu, torch.inf).argmin())
    i_star = int(xi[:, j_star].argmin())
    fi, vi, hp = cols[j_star]
    point, entry = points[fi], entries[fi]
    model = build_model(name, point.kwargs, entry["seeds"][i_star])
    model.load_state_dict(entry["states"][i_star])
    shown = apply_variant(name, model, point.variants[vi], splits.val_x[i_star])
    return {
        "points": points,
        "columns": cols,
        "xi": xi,
        "mu": mu,
        "sigma": sigma,
        "j_star": j_star,
        "i_star": i_star,
        "seed": entry["seeds"][i_star],
        "selected": {**hp, **shown},
        "model": model,
        "point": point,
        "variant": point.variants[vi],
        "fit_seconds": float(sum(e["seconds"] for e in entries)),
        "failed": {p.key: e["error"] for p, e in zip(points, entries) if e["error"] is not None},
    }


def _clean(v: float) -> float | None:
    return float(v) if math.isfinite(float(v)) else None


def _test_model(name: str, sel: dict, robot, splits: Splits, trajs: dict) -> dict:
    with warnings.catch_warnings(record=True) as caught:
        # e.g. LWR's rank-deficient local fits at a few queries: kept in results.json, not on the terminal.
        warnings.simplefilter("always")
        out = _test_model_kernel(sel["model"], robot, splits, trajs)
    out["warnings"] = sorted({str(w.message) for w in caught})[:5]
    return out


def _test_model_kernel(model, robot, splits: Splits, trajs: dict) -> dict:
    with torch.no_grad():
        pred = model(splits.test_x)
    jm = metrics.joint_mse(pred, splits.test_theta)
    out = {"pred": pred, "residuals": pred - splits.test_theta, "joint_mse": jm, "ms": float(metrics.selection_metric(jm))}
    d, share, traj_pred, traj_x, flagged, far = {}, {}, {}, {}, {}, {}
    for kind, (x, _) in trajs.items():
        with torch.no_grad():
            th = model(x)
            inside = model.in_domain(x)
            share[kind] = float(inside.to(torch.float64).mean())
            flagged[kind] = [int(i) for i in torch.nonzero(~inside).reshape(-1)]
            shifted = x.clone()
            shifted[:, 0] += FAR_SHIFT_M
            far[kind] = float((~model.in_domain(shifted)).to(torch.float64).mean())
            traj_x[kind] = robot.fk(th)  # kept for the figures: FK is the slow part here
        traj_pred[kind] = th
        d[kind] = float(metrics.task_distance(traj_x[kind], x))
    out.update(d=d, in_domain=share, flagged=flagged, far=far, traj_pred=traj_pred, traj_x=traj_x, ms_traj=sum(d.values()) / len(d) if d else None)
    return out


def _noise_study(name: str, sel: dict, noisy: list[Splits]) -> list[float | None]:
    """Test MS of the selected configuration (same hyper-parameters, same run and seed) refitted on each
    noisy training set; the hyper-parameters are not re-selected under noise."""
    cls = _model_class(name)
    i_star = sel["i_star"]
    out = []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the rank warnings of the clean sweep and test repeat here
        for splits in noisy:
            model = build_model(name, sel["point"].kwargs, sel["seed"])
            try:
                model = cls.fit_ensemble([model], [splits.train_x[i_star]], [splits.train_theta[i_star]])[0]
            except (ValueError, RuntimeError):
                out.append(None)
                continue
            apply_variant(name, model, sel["variant"], splits.val_x[i_star])
            out.append(_test_ms(model, splits))
    return out


def _test_ms(model, splits: Splits) -> float | None:
    with torch.no_grad():
        return _clean(metrics.selection_metric(metrics.joint_mse(model(splits.test_x), splits.test_theta)))


def _step_curves(name: str, sel: dict, splits: Splits, cfg: StudyConfig) -> list[tuple[float, float]]:
    """Per-step train/validation MSE of the selected cell, refitted with start/step (iterative models)."""
    i_star = sel["i_star"]
    model = build_model(name, sel["point"].kwargs, derive_seed(cfg.seed, name, sel["point"].key, i_star))
    if model.max_steps <= 1:
        return []
    x, th = splits.train_x[i_star], splits.train_theta[i_star]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the grid sweep already recorded this cell's warnings
        return _run_steps(name, model, sel, x, th, splits)


def _run_steps(name: str, model, sel: dict, x: Tensor, th: Tensor, splits: Splits) -> list[tuple[float, float]]:
    i_star = sel["i_star"]
    model.start(x, th)
    curves = []
    for _ in range(model.max_steps):
        done = model.step(x, th)
        if sel["variant"]:
            apply_variant(name, model, sel["variant"], splits.val_x[i_star])
        with torch.no_grad():
            curves.append((float(metrics.mse(model(x), th)), float(metrics.mse(model(splits.val_x[i_star]), splits.val_theta[i_star]))))
        if done:
            break
    return curves


def run_study(cfg: StudyConfig) -> tuple[dict, StudyStats]:
    """Run the protocol for one robot, write its outputs under ``cfg.out/<robot>/`` and return them.

    Args:
        cfg: The study settings.

    Returns:
        ``(results, stats)``: the content of ``results.json`` and which fit points were fitted or cached.
    """
    from torchik.robots import load_robot
    from torchik.study import report

    # Imported here, not at the top: diagnostics imports this module's helpers.
    from torchik.study.diagnostics import diagnostics

    robot = load_robot(cfg.robot, end_link=cfg.end_link)
    dataset, fingerprint = make_dataset(robot, cfg)
    trajs = trajectories(robot, config_joint_ranges(robot, cfg))
    root = Path(cfg.out) / robot.name
    root.mkdir(parents=True, exist_ok=True)
    splits = make_splits(dataset, cfg.runs, cfg.seed, fingerprint)
    stats = StudyStats()
    total = sum(len(_points(n, cfg, splits.test_x.shape[-1])) * cfg.runs for n in cfg.models)
    bar = _Progress(total, cfg.progress, robot.name)
    selections, tests = {}, {}
    try:
        prefitted = _prefit_parallel(cfg, splits, root, bar) if cfg.jobs > 1 else {}
        for name in cfg.models:
            selections[name] = _run_model(name, splits, cfg, stats, bar, root, prefitted)
            tests[name] = _test_model(name, selections[name], robot, splits, trajs)
    finally:
        bar.close()

    ranking = sorted(cfg.models, key=lambda n: (not math.isfinite(tests[n]["ms"]), tests[n]["ms"]))
    results = {
        "robot": robot.name,
        "n_samples": splits.n_samples,
        "split": dict(splits.sizes),
        "data_set": data_set_info(robot, cfg, trajs),
        "protocol": {"quick": cfg.quick, "runs": cfg.runs, "seed": cfg.seed},
        "models": {},
        "ranking": ranking,
    }
    for name in cfg.models:
        sel, tst = selections[name], tests[name]
        results["models"][name] = {
            "grid": [hp for _, _, hp in sel["columns"]],
            "val_mse_mean": [_clean(v) for v in sel["mu"]],
            "val_mse_std": [_clean(v) for v in sel["sigma"]],
            "selected": sel["selected"],
            "best_run": sel["i_star"],
            "test_joint_mse": [float(v) for v in tst["joint_mse"]],
            "test_ms": _clean(tst["ms"]),
            "trajectories": tst["d"],
            "ms_traj": tst["ms_traj"],
            "fit_seconds": sel["fit_seconds"],
            "selected_val_mse": _clean(sel["xi"][sel["i_star"], sel["j_star"]]),
            "selected_index": sel["j_star"],
            "trajectory_in_domain": tst["in_domain"],
            "failed_points": sel["failed"],
            "trajectory_out_of_domain_points": {k: {"count": len(v), "n": int(trajs[k][0].shape[0]), "first": v[:10]}
                                                for k, v in tst["flagged"].items()},
            "shifted_trajectory_flagged": {"shift_m": FAR_SHIFT_M, "share": tst["far"]},
            "test_warnings": tst["warnings"],
        }
    if len(ranking) >= 2:
        a, b = ranking[:2]
        stat, p = metrics.ks_test(tests[a]["residuals"], tests[b]["residuals"])
        stat1, p1 = metrics.ks_test(tests[a]["residuals"][:, 0], tests[b]["residuals"][:, 0])
        results["ks"] = {"models": [a, b], "statistic": stat, "pvalue": p, "rejected": bool(p < KS_ALPHA),
                         "pooled": "all joints", "alpha": KS_ALPHA,
                         "theta1": {"statistic": stat1, "pvalue": p1, "rejected": bool(p1 < KS_ALPHA)}}
    else:
        results["ks"] = {"models": ranking, "statistic": None, "pvalue": None, "rejected": None}
    best = ranking[0]
    res1 = tests[best]["residuals"][:, 0]
    lag = min(ACF_MAX_LAG, res1.shape[0] - 1)
    values, bound = metrics.acf(res1, lag)
    results["acf"] = {"model": best, "lags": list(range(lag + 1)), "values": [float(v) for v in values], "bound": bound,
                      "series": "theta1 test residuals, test-set order"}
    if trajs:
        kind = next(iter(trajs))
        x, th = trajs[kind]
        if th is not None:
            r_traj = tests[best]["traj_pred"][kind][:, 0] - th[:, 0]
            v_traj, b_traj = metrics.acf(r_traj, min(ACF_MAX_LAG, r_traj.shape[0] - 1))
            results["acf_trajectory"] = {"kind": kind, "values": [float(v) for v in v_traj], "bound": b_traj}
    results["diagnostics"] = diagnostics(robot, selections, tests, splits, cfg)
    if cfg.input_noise:
        noisy = [noisy_training_inputs(splits, s, cfg.seed) for s in cfg.input_noise]
        results["noise"] = {"levels_m": list(cfg.input_noise),
                            "test_ms": {n: _noise_study(n, selections[n], noisy) for n in cfg.models},
                            "applied_to": "training inputs x only (validation and test clean)"}

    curves = {n: _step_curves(n, selections[n], splits, cfg) for n in cfg.models} if cfg.tensorboard else {}
    report.write_outputs(root, results, selections, tests, splits, trajs, robot, cfg, curves)
    return results, stats
