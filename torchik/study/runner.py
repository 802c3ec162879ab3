"""The comparative study's protocol (§6 of the reference) for one robot.

For every model of :data:`~torchik.study.registry.REGISTRY` and every column j of its grid, nr runs are
trained (one :func:`~torchik.study.cells.fit_cell` per fit point, the runs batched), each on its own
re-split of the train+validation pool, giving the matrix ξ [J × nr] of validation MSE. The column
j* = argmin μj and its best run i* are selected (:func:`~torchik.study.selection.select`); that fitted model
is tested: per-joint test MSE, MS, trajectory distances through forward kinematics. The models are ranked
by test MS; the two best are compared with a two-sample KS test of their residuals, and the ACF of the
best model's θ1 residuals is computed.

Every fit point's runs are cached as one file ``cache/<model>/<key>.pt`` (validation MSE of every variant
and the fitted state of every run), written atomically, so a killed study resumes where it stopped and
the selected model is reloaded, not refitted. Seeds are derived from the study seed, the model's seed
family, the fit point and the run, so the same seed gives the same numbers. The cells are fitted on a
backend (:mod:`torchik.study.backends`: this process, local worker processes or Ray tasks), always with the
same torch thread count, and this process writes every cache entry, so the numbers and the cache do not
depend on the backend and a study resumes on another one.

Beyond the study: any URDF robot runs through the same protocol on joint-uniform samples and its
``joint_path`` trajectory; ``input_noise`` refits each selected model on noisy training inputs
(:func:`~torchik.study.splits.noisy_training_inputs`); every selected model's out-of-domain flag is checked
on the trajectories and on them shifted by ``FAR_SHIFT_M``; ``results["diagnostics"]`` holds the
measurements behind the report's discussion of gaps (:mod:`torchik.study.diagnostics`).
"""

from __future__ import annotations

import math
import sys
import time
import warnings
from pathlib import Path

import torch

from torchik import metrics
from torchik._progress import Progress
from torchik.robots import load_robot
from torchik.study import report
from torchik.study.cache import cell_meta, load_cell, save_cell
from torchik.study.backends import Backend, CellTask, fit_task, make_backend
from torchik.study.baselines import fit_baselines
from torchik.study.metric_variants import fit_metric_variants, load_selection
from torchik.study.cells import cell_seeds, fit_cell
from torchik.study.config import StudyConfig
from torchik.study.diagnostics import boundary_shares, finite_or_none, test_ms
from torchik.study.grids import FitPoint, columns
from torchik.study.outputs import claim, robot_folder, settings_of, study_root
from torchik.study.records import CellResult, ModelTest, Selection, Splits, StudyResult, StudyStats
from torchik.study.registry import REGISTRY, TUNED_OF, get, runs_of
from torchik.study.selection import column_stats, select
from torchik.study.splits import (
    config_joint_ranges,
    data_set_info,
    joint_structure,
    has_study_grid,
    make_dataset,
    make_splits,
    multi_valued_note,
    noisy_training_inputs,
    trajectories,
)

__all__ = ["StudyConfig", "run_study", "select_model", "test_model", "FAR_SHIFT_M", "KS_ALPHA", "ACF_MAX_LAG"]

#: Significance level of the KS test.
KS_ALPHA = 0.05
#: Largest lag of the residual ACF.
ACF_MAX_LAG = 20
#: Shift (metres, along the first task axis) of the trajectories used to check the out-of-domain flag: every
#: shifted point lies far outside the training region and should be flagged.
FAR_SHIFT_M = 1.0


def _status(cfg: StudyConfig, robot: str):
    """The study's status printer: ``say(line)`` writes ``torchik study: <robot>: <line>`` on stderr when
    ``cfg.status``."""

    def say(line: str) -> None:
        if cfg.status:
            print(f"torchik study: {robot}: {line}", file=sys.stderr, flush=True)

    return say


def _points(name: str, cfg: StudyConfig, task_dim: int) -> list[FitPoint]:
    return cfg.grid_override.get(name) or get(name).grid(task_dim, cfg.quick)


def _tuned_names(cfg: StudyConfig) -> list[str]:
    """The tuned records this study runs: those of ``cfg.models``, with ``cfg.tuned``."""
    return [TUNED_OF[n] for n in cfg.models if n in TUNED_OF] if cfg.tuned else []


def _runs(name: str, cfg: StudyConfig) -> int:
    return runs_of(name, cfg.runs)


def _meta(name: str, point: FitPoint, splits: Splits, cfg: StudyConfig) -> dict:
    # A study model's key is cell_meta(point, splits, cfg) exactly as before tuned records existed.
    return cell_meta(point, splits, cfg, _runs(name, cfg))


def _cell_path(root: Path, name: str, point: FitPoint) -> Path:
    return root / "cache" / name / f"{point.key}.pt"


def _load_valid(name: str, point: FitPoint, path: Path, meta: dict, cfg: StudyConfig) -> CellResult | None:
    """The cached cell if it is valid and every run's state loads into the model, else ``None``."""
    seeds = cell_seeds(name, point.key, cfg.seed, _runs(name, cfg))
    cell = load_cell(path, meta, seeds=seeds, n_variants=len(point.variants))
    if cell is None:
        return None
    spec = get(name)
    try:
        for seed, state in zip(seeds, cell.states):
            spec.build(point.kwargs, seed).load_state_dict(state)
    except Exception:  # any state that does not load, whatever the model raises, is refitted
        return None
    return cell


def _prefit(backend: Backend, cfg: StudyConfig, splits: Splits, root: Path,
            bar: Progress) -> dict[tuple[str, str], CellResult]:
    """Fit every uncached fit point of every model on ``backend`` at once; this process writes each cache
    entry as its cell comes back (a failed cell is returned, never cached).

    Returns ``(model, key) -> cell`` for the points fitted now.
    """
    todo, metas = [], {}
    for name in (*cfg.models, *_tuned_names(cfg)):
        for point in _points(name, cfg, splits.test_x.shape[-1]):
            path = _cell_path(root, name, point)
            meta = _meta(name, point, splits, cfg)
            if _load_valid(name, point, path, meta, cfg) is None:
                todo.append(CellTask(name, point, _runs(name, cfg)))
                metas[name, point.key] = (path, meta)
    if not todo:
        return {}
    # Big maps and many centres first, so that the last jobs to finish are short ones.
    todo.sort(key=lambda t: -(t.point.hp.get("units", 0) * 10 + t.point.hp.get("Q", 0)))
    done = {}
    for task, cell in backend.map(todo, splits, seed=cfg.seed, runs=cfg.runs):
        key = (task.name, task.point.key)
        if cell.error is None:
            save_cell(cell, metas[key][1], metas[key][0])
        done[key] = cell
        bar.update(_runs(task.name, cfg), " ".join(key))
    return done


def _model_cells(name: str, points: list[FitPoint], splits: Splits, cfg: StudyConfig, stats: StudyStats,
                 bar: Progress, root: Path, prefitted: dict[tuple[str, str], CellResult]) -> list[CellResult]:
    cells = []
    for point in points:
        path = _cell_path(root, name, point)
        meta = _meta(name, point, splits, cfg)
        was_prefitted = (name, point.key) in prefitted
        cell = prefitted.get((name, point.key)) or _load_valid(name, point, path, meta, cfg)
        cached = cell is not None and not was_prefitted
        if was_prefitted:
            stats.fitted.append((name, point.key))
        elif cached:
            stats.cached.append((name, point.key))
        else:
            cell = fit_task(CellTask(name, point, _runs(name, cfg)), splits, cfg.seed, cfg.runs)
            if cell.error is None:  # a failure is retried on the next run, never cached
                save_cell(cell, meta, path)
            stats.fitted.append((name, point.key))
        cells.append(cell)
        if not was_prefitted:
            bar.update(_runs(name, cfg), f"{name} {point.key}")
        if cfg.on_cell is not None:
            cfg.on_cell(name, point.key, cached)
    return cells


def _xi(cols: list[tuple[int, int, dict]], cells: list[CellResult]) -> torch.Tensor:
    return torch.stack([cells[i].val_mse[:, v] for i, v, _ in cols], dim=0)  # [J, R]


def select_model(name: str, points: list[FitPoint], cells: list[CellResult], splits: Splits) -> Selection:
    """Select one model's column and run from its fitted cells and rebuild the selected model.

    Args:
        name: The model's registry name.
        points: Its fit points, in grid order.
        cells: The fitted cell of every fit point, in the same order.
        splits: The study's data (the selected run's validation inputs apply the selected variant).

    Returns:
        The selection, with the selected model loaded from its cell's state.

    Raises:
        ValueError: If every grid point of the model failed to fit.
    """
    spec = get(name)
    cols = columns(points)
    xi = _xi(cols, cells)
    mu, sigma = column_stats(xi)
    try:
        j_star, i_star = select(xi)
    except ValueError:
        raise ValueError(f"study: every grid point of {name} failed to fit: {cells[0].error}") from None
    fi, vi, hp = cols[j_star]
    point, cell = points[fi], cells[fi]
    model = spec.build(point.kwargs, cell.seeds[i_star])
    model.load_state_dict(cell.states[i_star])
    shown = spec.apply_variant(model, point.variants[vi], splits.val_x[i_star])
    return Selection(points=points, columns=cols, xi=xi, mu=mu, sigma=sigma, j_star=j_star, i_star=i_star,
                     seed=cell.seeds[i_star], selected={**hp, **shown}, model=model, point=point,
                     variant=point.variants[vi], fit_seconds=float(sum(c.seconds for c in cells)),
                     selected_fit_seconds=cell.seconds / len(cell.seeds),
                     failed={p.key: c.error for p, c in zip(points, cells) if c.error is not None})


def _reproduces(sel: Selection, splits: Splits) -> bool:
    """Whether the rebuilt selected model gives the validation MSE its cell recorded (a cached state that loads
    but belongs to another model does not)."""
    i = sel.i_star
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the cell's fit recorded them
        with torch.no_grad():
            err = float(metrics.mse(sel.model(splits.val_x[i]), splits.val_theta[i]))
    want = float(sel.xi[sel.j_star, i])
    return math.isclose(err, want, rel_tol=1e-9, abs_tol=1e-300) or (not math.isfinite(err) and want == math.inf)


def _select_checked(name: str, points: list[FitPoint], cells: list[CellResult], splits: Splits, cfg: StudyConfig,
                    root: Path, stats: StudyStats) -> Selection:
    cols = columns(points)
    try:
        j_star, _ = select(_xi(cols, cells))
    except ValueError:
        return select_model(name, points, cells, splits)  # raises the study's message
    try:
        sel = select_model(name, points, cells, splits)
        if _reproduces(sel, splits):
            return sel
    except Exception:  # a cached state that loads but is no fitted model of this cell, whatever it raises
        pass
    # The selected cell came from the cache and does not reproduce its own score: refit it and select again.
    fi = cols[j_star][0]
    point = points[fi]
    cells = list(cells)
    cells[fi] = fit_cell(name, point, splits, seed=cfg.seed, runs=_runs(name, cfg))
    if cells[fi].error is None:
        save_cell(cells[fi], _meta(name, point, splits, cfg), _cell_path(root, name, point))
    if (name, point.key) in stats.cached:
        stats.cached.remove((name, point.key))
        stats.fitted.append((name, point.key))
    return select_model(name, points, cells, splits)


def test_model(model, robot, splits: Splits, trajs: dict) -> ModelTest:
    """The selected model on the test set and along the trajectories (warnings kept, not shown)."""
    with warnings.catch_warnings(record=True) as caught:
        # e.g. LWR's rank-deficient local fits at a few queries: kept in results.json, not on the terminal.
        warnings.simplefilter("always")
        with torch.no_grad():
            pred = model(splits.test_x)
        jm = metrics.joint_mse(pred, splits.test_theta)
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
    return ModelTest(pred=pred, residuals=pred - splits.test_theta, joint_mse=jm,
                     ms=float(metrics.selection_metric(jm)), d=d, in_domain=share, flagged=flagged, far=far,
                     traj_pred=traj_pred, traj_x=traj_x, ms_traj=sum(d.values()) / len(d) if d else None,
                     warnings=sorted({str(w.message) for w in caught})[:5])


def _noise_study(name: str, sel: Selection, noisy: list[Splits]) -> list[float | None]:
    """Test MS of the selected configuration (same hyper-parameters, same run and seed) refitted on each
    noisy training set; the hyper-parameters are not re-selected under noise."""
    spec = get(name)
    i = sel.i_star
    out = []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the rank warnings of the clean sweep and test repeat here
        for splits in noisy:
            model = spec.build(sel.point.kwargs, sel.seed)
            try:
                model = spec.cls.fit_ensemble([model], [splits.train_x[i]], [splits.train_theta[i]])[0]
            except (ValueError, RuntimeError):
                out.append(None)
                continue
            spec.apply_variant(model, sel.variant, splits.val_x[i])
            out.append(test_ms(model, splits))
    return out


def _step_curves(name: str, sel: Selection, splits: Splits) -> list[tuple[float, float]]:
    """Per-step train/validation MSE of the selected cell, refitted with start/step (iterative models)."""
    spec = get(name)
    i = sel.i_star
    model = spec.build(sel.point.kwargs, sel.seed)
    if model.max_steps <= 1:
        return []
    x, th, xv, thv = splits.train_x[i], splits.train_theta[i], splits.val_x[i], splits.val_theta[i]
    curves = []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the grid sweep already recorded this cell's warnings
        model.start(x, th)
        for _ in range(model.max_steps):
            done = model.step(x, th)
            spec.apply_variant(model, sel.variant, xv)
            with torch.no_grad():
                curves.append((float(metrics.mse(model(x), th)), float(metrics.mse(model(xv), thv))))
            if done:
                break
    return curves


def _diagnostics(robot, selections: dict[str, Selection], tests: dict[str, ModelTest], splits: Splits) -> dict:
    out: dict = {}
    if robot.name == "planar2r" and has_study_grid(robot):
        out["boundary"] = boundary_shares(tests, splits)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for name, spec in REGISTRY.items():
            if spec.diagnostic is not None and name in selections:
                out[name] = spec.diagnostic.measure(selections[name], splits)
    return out


def _summary(robot, cfg: StudyConfig, splits: Splits, trajs: dict, selections: dict[str, Selection],
             tests: dict[str, ModelTest]) -> dict:
    """The content of ``results.json``."""
    ranking = sorted(cfg.models, key=lambda n: (not math.isfinite(tests[n].ms), tests[n].ms))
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
            "grid": [hp for _, _, hp in sel.columns],
            "val_mse_mean": [finite_or_none(v) for v in sel.mu],
            "val_mse_std": [finite_or_none(v) for v in sel.sigma],
            "selected": sel.selected,
            "best_run": sel.i_star,
            "test_joint_mse": [float(v) for v in tst.joint_mse],
            "test_ms": finite_or_none(tst.ms),
            "trajectories": tst.d,
            "ms_traj": tst.ms_traj,
            "fit_seconds": sel.fit_seconds,
            "selected_fit_seconds": sel.selected_fit_seconds,
            "selected_val_mse": finite_or_none(sel.xi[sel.j_star, sel.i_star]),
            "selected_index": sel.j_star,
            "trajectory_in_domain": tst.in_domain,
            "failed_points": sel.failed,
            "trajectory_out_of_domain_points": {k: {"count": len(v), "n": int(trajs[k][0].shape[0]), "first": v[:10]}
                                                for k, v in tst.flagged.items()},
            "shifted_trajectory_flagged": {"shift_m": FAR_SHIFT_M, "share": tst.far},
            "test_warnings": tst.warnings,
        }
    if len(ranking) >= 2:
        a, b = ranking[:2]
        stat, p = metrics.ks_test(tests[a].residuals, tests[b].residuals)
        stat1, p1 = metrics.ks_test(tests[a].residuals[:, 0], tests[b].residuals[:, 0])
        results["ks"] = {"models": [a, b], "statistic": stat, "pvalue": p, "rejected": bool(p < KS_ALPHA),
                         "pooled": "all joints", "alpha": KS_ALPHA,
                         "theta1": {"statistic": stat1, "pvalue": p1, "rejected": bool(p1 < KS_ALPHA)}}
    else:
        results["ks"] = {"models": ranking, "statistic": None, "pvalue": None, "rejected": None}
    best = ranking[0]
    res1 = tests[best].residuals[:, 0]
    lag = min(ACF_MAX_LAG, res1.shape[0] - 1)
    values, bound = metrics.acf(res1, lag)
    results["acf"] = {"model": best, "lags": list(range(lag + 1)), "values": [float(v) for v in values], "bound": bound,
                      "series": "theta1 test residuals, test-set order"}
    note = multi_valued_note(robot, cfg)
    if note:
        results["data_set"]["warning"] = note
    if trajs:
        kind = next(iter(trajs))
        x, th = trajs[kind]
        if th is not None:
            r_traj = tests[best].traj_pred[kind][:, 0] - th[:, 0]
            v_traj, b_traj = metrics.acf(r_traj, min(ACF_MAX_LAG, r_traj.shape[0] - 1))
            results["acf_trajectory"] = {"kind": kind, "values": [float(v) for v in v_traj], "bound": b_traj}
    results["diagnostics"] = _diagnostics(robot, selections, tests, splits)
    if cfg.input_noise:
        noisy = [noisy_training_inputs(splits, s, cfg.seed) for s in cfg.input_noise]
        results["noise"] = {"levels_m": list(cfg.input_noise),
                            "test_ms": {n: _noise_study(n, selections[n], noisy) for n in cfg.models},
                            "applied_to": "training inputs x only (validation and test clean)"}
    return results


def _tuned_summary(cfg: StudyConfig, selections: dict[str, Selection], tests: dict[str, ModelTest]) -> dict:
    """``results["tuned"]``: per study model, its tuned variant's grid, selection and test."""
    out = {}
    for name, sel in selections.items():
        tst = tests[name]
        out[get(name).base] = {
            "name": name,
            "runs": _runs(name, cfg),
            "grid_size": len(sel.columns),
            "grid": [hp for _, _, hp in sel.columns],
            "val_mse_mean": [finite_or_none(v) for v in sel.mu],
            "val_mse_std": [finite_or_none(v) for v in sel.sigma],
            "selected": sel.selected,
            "best_run": sel.i_star,
            "selected_index": sel.j_star,
            "selected_val_mse": finite_or_none(sel.xi[sel.j_star, sel.i_star]),
            "test_joint_mse": [float(v) for v in tst.joint_mse],
            "test_ms": finite_or_none(tst.ms),
            "fit_seconds": sel.fit_seconds,
            "selected_fit_seconds": sel.selected_fit_seconds,
            "trajectories": tst.d,
            "ms_traj": tst.ms_traj,
            "failed_points": sel.failed,
            "test_warnings": tst.warnings,
        }
    return out


def run_study(cfg: StudyConfig, backend: Backend | None = None) -> StudyResult:
    """Run the protocol for one robot, write its outputs under ``cfg.out/<folder>/`` and return them.

    The folder is :func:`~torchik.study.outputs.robot_folder`: the name of a built-in robot, a slug of the
    URDF's robot name plus a digest of its content otherwise. A folder that holds the results of other
    settings is refused unless ``cfg.overwrite`` (:func:`~torchik.study.outputs.claim`).

    Args:
        cfg: The study settings.
        backend: Where the cells are fitted (:mod:`torchik.study.backends`); ``None`` makes the one that
            ``cfg.backend``, ``cfg.jobs`` and ``cfg.address`` name and closes it before returning. Pass one to
            reuse it over several studies (e.g. one Ray instance for every robot); it is left open.

    Returns:
        The study's result; its ``summary`` is the content of ``results.json``, its ``stats`` says which fit
        points were fitted and which were read from the cache, its ``root`` is the folder written.

    Raises:
        ValueError: For a robot that cannot be loaded, settings the data cannot support (e.g. every grid point
            of a model fails to fit), or a folder of other settings
            (:class:`~torchik.study.outputs.SettingsConflict`).
        OSError: If the output folder cannot be written.
    """
    robot = load_robot(cfg.robot, end_link=cfg.end_link)
    if cfg.metric_variants:
        load_selection(cfg.metric_selection)  # a bad selection file is refused before the grids are fitted
    folder = robot_folder(robot, builtin=cfg.robot == robot.name and cfg.end_link is None, end_link=cfg.end_link)
    root = study_root(cfg.out, folder)
    claim(root, settings_of(cfg, folder), overwrite=cfg.overwrite)
    dataset, fingerprint = make_dataset(robot, cfg)
    trajs = trajectories(robot, config_joint_ranges(cfg))
    splits = make_splits(dataset, cfg.runs, cfg.seed, fingerprint)
    stats = StudyStats()
    task_dim = splits.test_x.shape[-1]
    tuned_names = _tuned_names(cfg)
    total = sum(len(_points(n, cfg, task_dim)) * _runs(n, cfg) for n in (*cfg.models, *tuned_names))
    bar = Progress(total, robot.name, enabled=cfg.progress, unit="run", every_s=30.0)
    selections, tests, tuned_sel, tuned_tests = {}, {}, {}, {}
    owned = backend is None
    if owned:
        backend = make_backend(cfg.backend, jobs=cfg.jobs, address=cfg.address)
    say = _status(cfg, robot.name)
    start = time.perf_counter()
    n_points = sum(len(_points(n, cfg, task_dim)) for n in tuned_names)
    try:
        prefitted = _prefit(backend, cfg, splits, root, bar) if backend.remote else {}
        for name in cfg.models:
            points = _points(name, cfg, task_dim)
            cells = _model_cells(name, points, splits, cfg, stats, bar, root, prefitted)
            selections[name] = _select_checked(name, points, cells, splits, cfg, root, stats)
            tests[name] = test_model(selections[name].model, robot, splits, trajs)
        if tuned_names:
            say(f"the study's {len(cfg.models)} models fitted, selected and tested in "
                f"{time.perf_counter() - start:.0f} s; tuned variants ({n_points} fit points, up to "
                f"{max(_runs(n, cfg) for n in tuned_names)} runs each)" + (" from the fits above" if prefitted else ""))
        for name in tuned_names:  # the same protocol, after and apart from the study's models
            points = _points(name, cfg, task_dim)
            cells = _model_cells(name, points, splits, cfg, stats, bar, root, prefitted)
            tuned_sel[name] = _select_checked(name, points, cells, splits, cfg, root, stats)
            tuned_tests[name] = test_model(tuned_sel[name].model, robot, splits, trajs)
    finally:
        bar.close()
        if owned:
            backend.close()
    say(f"{len(cfg.models)} models{f' and {len(tuned_names)} tuned variants' if tuned_names else ''} fitted, "
        f"selected and tested in {time.perf_counter() - start:.0f} s ({len(stats.fitted)} fit points fitted, "
        f"{len(stats.cached)} from the cache)")
    say("KS test, residual ACF and the report's diagnostics" + (", input noise refits" if cfg.input_noise else ""))
    start = time.perf_counter()
    summary = _summary(robot, cfg, splits, trajs, selections, tests)
    say(f"diagnostics done in {time.perf_counter() - start:.1f} s")
    summary["joint_structure"] = joint_structure(torch.cat([splits.train_theta[0], splits.val_theta[0],
                                                            splits.test_theta]))
    if cfg.baselines:
        summary["baselines"] = fit_baselines(splits, quick=cfg.quick, seed=cfg.seed, status=say)
    if cfg.metric_variants:
        if summary["data_set"]["sampling"] == "grid":
            summary["metric_variants"] = fit_metric_variants(robot, robot.name, splits, cfg.models, seed=cfg.seed,
                                                             path=cfg.metric_selection, status=say)
        else:
            summary["metric_variants"] = {"source": str(cfg.metric_selection or "configs/tuned_ard.yaml"), "variants": {},
                                          "note": "the weights were selected on the study's own data sets, not "
                                                  "on this sampled one"}
    if tuned_names:
        summary["tuned"] = _tuned_summary(cfg, tuned_sel, tuned_tests)
    curves = {}
    if cfg.tensorboard:
        say("refitting the selected cells step by step for their TensorBoard learning curves")
        curves = {n: _step_curves(n, selections[n], splits) for n in cfg.models}
    result = StudyResult(summary=summary, selections=selections, tests=tests, splits=splits, trajs=trajs,
                         robot=robot, curves=curves, stats=stats, root=root, figures=cfg.figures,
                         tensorboard=cfg.tensorboard, tuned_selections=tuned_sel, tuned_tests=tuned_tests)
    report.write_outputs(root, result, status=say)
    return result
