"""The tuned variants of the study's models (accuracy issue #11): registry records run through the same
protocol, results.json ``tuned``, the report's table and gap paragraph, the test-MS vs fit-time figure, the
cache and resume of tuned cells, and ``--no-tuned``."""

from __future__ import annotations

import json
import math

import pytest
import torch

from torchik.cli import study
from torchik.study import compare, config, figures, registry, report, runner, tuned
from torchik.study.backends import CellTask, fit_task
from torchik.study.grids import FitPoint
from torchik.study.splits import make_dataset, make_splits
from study_helpers import strip_timings

MODELS = ("RBFN", "LWR", "KSOM")


def _tiny(models=MODELS) -> dict:
    """One or two fit points per model, protocol and tuned: seconds, not minutes."""
    over = {
        "RBFN": registry.get("RBFN").grid(2, True)[:1],
        "KSOM": registry.get("KSOM").grid(2, True)[:1],
        "RBFN-tuned": [FitPoint(key="Q020_w2", kwargs={"n_centers": 20, "width_factor": 2.0},
                                hp={"Q": 20, "width_factor": 2.0}),
                       FitPoint(key="Q030_w1", kwargs={"n_centers": 30}, hp={"Q": 30, "width_factor": 1.0})],
        "LWR-tuned": registry.get("LWR-tuned").grid(2, True)[:1],
        "KSOM-tuned": registry.get("KSOM-tuned").grid(2, True)[:1],
    }
    return {k: v for k, v in over.items() if k.split("-")[0] in models}


def _cfg(out, **kw):
    return config.StudyConfig(robot="planar2r", models=MODELS, runs=4, quick=True, seed=2, out=out, progress=False,
                              figures=False, tensorboard=False, grid_override=_tiny(), **kw)


@pytest.fixture(scope="module")
def tuned_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("tuned")
    return runner.run_study(_cfg(out, tuned=True))


# ------------------------------------------------------------------------------------------------ registry
def test_every_study_model_has_a_tuned_record_of_its_own():
    assert list(registry.TUNED) == [f"{n}-tuned" for n in registry.MODEL_NAMES]
    assert registry.TUNED_OF == {n: f"{n}-tuned" for n in registry.MODEL_NAMES}
    for name, spec in registry.TUNED.items():
        base = registry.REGISTRY[spec.base]
        assert registry.get(name) is spec and spec.cls is base.cls
        assert spec.seed_family != base.seed_family  # no tuned cell draws a protocol seed
        assert registry.runs_of(name, 10) == tuned.TUNED_RUNS == 3 and registry.runs_of(name, 2) == 2
        assert registry.runs_of(spec.base, 10) == 10
    assert set(registry.MODEL_NAMES).isdisjoint(registry.TUNED)  # the study's own columns are the six alone
    with pytest.raises(ValueError, match="unknown model"):
        registry.get("RBFN-tunedx")


@pytest.mark.parametrize("quick", [False, True])
def test_tuned_grids(quick):
    for m in (2, 3):
        for name, spec in registry.TUNED.items():
            points = spec.grid(m, quick)
            keys = [p.key for p in points]
            assert len(set(keys)) == len(keys), name
            if quick:
                assert len(points) <= 4, name
    # The grids hold the settings they say they do, against the study's own rules.
    rbfn = registry.get("RBFN-tuned").grid(3, False)
    assert {p.kwargs["n_centers"] for p in rbfn} == {200, 640}
    assert {p.kwargs["width_factor"] for p in rbfn} == {2, 4, 8}
    assert {p.kwargs["ridge"] for p in rbfn} == {1e-12, 1e-10}
    # Normalized units (the study's form) and plain Gaussians with a polynomial tail of degree 2 or 4.
    assert {(p.kwargs.get("normalized", True), p.kwargs.get("trend")) for p in rbfn} == {(True, None), (False, 2), (False, 4)}
    assert len(rbfn) == 2 * 3 * 2 + 2 * 3 * 2
    assert all(p.kwargs["fitting"] == "global" for p in registry.get("LMN-tuned").grid(3, False))
    lwr = registry.get("LWR-tuned").grid(3, False)
    assert all(len(p.variants) == 4 for p in lwr) and {v["degree"] for v in lwr[0].variants} == {1, 2}
    # KSOM: a quadratic local map in m inputs has 1 + m + m(m+1)/2 coefficients; its smallest K is that.
    for m, need in ((2, 6), (3, 10)):
        assert tuned.quadratic_terms(m) == need
        for p in registry.get("KSOM-tuned").grid(m, False):
            ks2 = [v["K"] for v in p.variants if v["degree"] == 2]
            assert ks2[0] == need and ks2[-1] == p.hp["units"] and all(k <= p.hp["units"] for k in ks2)
            ks1 = [v["K"] for v in p.variants if v["degree"] == 1]
            if ks1:  # the batch-trained large maps are quadratic only
                assert ks1[0] == m + 1


def test_a_cell_task_carries_its_own_runs():
    robot_cfg = config.StudyConfig(robot="planar2r")
    from torchik.robots import load_robot

    data, fp = make_dataset(load_robot("planar2r"), robot_cfg)
    splits = make_splits(data, 3, 0, fp)
    point = FitPoint(key="Q010", kwargs={"n_centers": 10}, hp={"Q": 10})
    cell = fit_task(CellTask("RBFN-tuned", point, runs=2), splits, 0, 3)
    assert tuple(cell.val_mse.shape) == (2, 1) and len(cell.states) == 2
    assert fit_task(CellTask("RBFN-tuned", point), splits, 0, 3).val_mse.shape[0] == 3


# ------------------------------------------------------------------------------------------------ results
def test_tuned_records_in_results_json(tuned_run):
    saved = json.loads((tuned_run.root / "results.json").read_text())
    assert list(saved["tuned"]) == list(MODELS)
    n_joints = len(saved["models"]["RBFN"]["test_joint_mse"])
    for base, t in saved["tuned"].items():
        points = _tiny()[f"{base}-tuned"]
        assert t["name"] == f"{base}-tuned"
        assert t["runs"] == 3  # the tuned grids' runs, below the study's 4
        assert t["grid_size"] == sum(len(p.variants) for p in points) == len(t["grid"]) == len(t["val_mse_mean"])
        assert len(t["test_joint_mse"]) == n_joints
        assert t["test_ms"] == pytest.approx(sum(t["test_joint_mse"]) / n_joints)
        assert 0 <= t["best_run"] < 3 and math.isfinite(t["selected_val_mse"])
        assert t["fit_seconds"] > 0 and 0 < t["selected_fit_seconds"] <= t["fit_seconds"]
        # The selected settings are the decoded hyper-parameters of the selected column.
        j = t["selected_index"]
        assert all(t["selected"][k] == v for k, v in t["grid"][j].items())
        assert t["selected_val_mse"] <= t["val_mse_mean"][j]  # i* is the column's best run
        # j* is the column of least mean validation MSE.
        finite = [v if v is not None else math.inf for v in t["val_mse_mean"]]
        assert j == finite.index(min(finite))
    assert set(saved["tuned"]["RBFN"]["selected"]) >= {"Q", "width_factor"}
    assert set(saved["tuned"]["LWR"]["selected"]) >= {"degree", "cutoff", "bandwidth_factor"}
    assert set(saved["tuned"]["KSOM"]["selected"]) >= {"degree", "K", "grid", "epochs"}
    # Tuned cells live in folders of their own, never beside a protocol cell.
    cache = tuned_run.root / "cache"
    assert {p.name for p in cache.iterdir()} == {*MODELS, *(f"{m}-tuned" for m in MODELS)}
    assert len(list((cache / "RBFN-tuned").glob("*.pt"))) == 2


def test_the_selected_tuned_model_reproduces_its_test_ms(tuned_run):
    sel = tuned_run.tuned_selections["RBFN-tuned"]
    splits = tuned_run.splits
    with torch.no_grad():
        per_joint = ((sel.model(splits.test_x) - splits.test_theta) ** 2).mean(0)
    assert float(per_joint.mean()) == pytest.approx(tuned_run.summary["tuned"]["RBFN"]["test_ms"], rel=1e-12)
    assert sel.model.n_centers == sel.selected["Q"]


def test_protocol_numbers_do_not_change_with_tuned_variants(tuned_run, tmp_path):
    plain = runner.run_study(_cfg(tmp_path, tuned=False)).summary
    assert "tuned" not in plain
    with_tuned = strip_timings(tuned_run.summary)
    with_tuned.pop("tuned")
    assert with_tuned == strip_timings(plain)
    # And the protocol cells' cache files are the same bits under both runs' keys.
    for name in MODELS:
        for f in (tmp_path / "planar2r" / "cache" / name).glob("*.pt"):
            a = torch.load(f, weights_only=True)
            b = torch.load(tuned_run.root / "cache" / name / f.name, weights_only=True)
            assert a["meta"] == b["meta"] and torch.equal(a["val_mse"], b["val_mse"])


class _Interrupt(Exception):
    pass


def test_tuned_cells_are_cached_and_resumed(tuned_run, tmp_path):
    seen = []

    def stop_in_the_tuned_grid(model, key, cached):
        seen.append((model, key))
        if model == "RBFN-tuned":  # the first tuned cell: the protocol cells and one tuned cell are done
            raise _Interrupt

    with pytest.raises(_Interrupt):
        runner.run_study(_cfg(tmp_path, tuned=True, on_cell=stop_in_the_tuned_grid))
    resumed = runner.run_study(_cfg(tmp_path, tuned=True))
    assert resumed.stats.cached == seen
    assert ("RBFN-tuned", "Q020_w2") in resumed.stats.cached and ("RBFN-tuned", "Q030_w1") in resumed.stats.fitted
    assert strip_timings(resumed.summary) == strip_timings(tuned_run.summary)
    again = runner.run_study(_cfg(tmp_path, tuned=True))
    assert again.stats.fitted == [] and strip_timings(again.summary) == strip_timings(tuned_run.summary)


def test_a_tuned_cell_of_other_runs_is_refitted(tmp_path):
    # The tuned cell's key names its own runs: a study of 2 runs (tuned: 2) does not read a 3-run tuned cell.
    runner.run_study(_cfg(tmp_path, tuned=True))
    cfg = config.StudyConfig(**{**first_kwargs(tmp_path), "runs": 2, "overwrite": True})
    second = runner.run_study(cfg)
    assert ("RBFN-tuned", "Q020_w2") in second.stats.fitted
    assert second.summary["tuned"]["RBFN"]["runs"] == 2


def first_kwargs(out) -> dict:
    return {"robot": "planar2r", "models": MODELS, "runs": 4, "quick": True, "seed": 2, "out": out,
            "progress": False, "figures": False, "tensorboard": False, "grid_override": _tiny(), "tuned": True}


# ------------------------------------------------------------------------------------------------ report
def test_report_shows_tuned_beside_protocol_and_baselines(tuned_run):
    text = (tuned_run.root / "report.md").read_text()
    assert "## Tuned variants" in text
    for name in MODELS:
        assert f"| {name} | protocol |" in text and f"| {name} | tuned |" in text
    assert "## The study's best figure against everything measured here" in text


def _synthetic(robot: str, protocol: dict, tuned_ms: dict, baselines: dict) -> dict:
    models = {n: {"selected": {"Q": 10}, "test_ms": v, "selected_val_mse": v, "selected_fit_seconds": 0.1,
                  "fit_seconds": 2.0, "grid": [{"Q": 10}]} for n, v in protocol.items()}
    tuned_ = {n: {"name": f"{n}-tuned", "selected": {"Q": 100}, "test_ms": v, "selected_val_mse": v,
                  "selected_fit_seconds": 0.3, "fit_seconds": 9.0, "grid_size": 4, "runs": 3, "selected_index": 1}
              for n, v in tuned_ms.items()}
    base = {n: {"settings": {}, "test_ms": v, "test_joint_mse": [v], "fit_seconds": 5.0} for n, v in baselines.items()}
    return {"robot": robot, "split": {"train": 764}, "protocol": {"runs": 10, "quick": False}, "models": models,
            "tuned": tuned_, "baselines": base, "ranking": sorted(protocol, key=protocol.get)}


def test_gap_paragraph_is_computed_from_the_numbers():
    ref = {"RBFN": 1.0e-8, "LMN": 1.0e-7}
    results = _synthetic("hp6", {"RBFN": 3e-4, "LMN": 2e-4}, {"RBFN": 2e-5, "LMN": 4e-5}, {"GP": 1e-5, "MLP": 2e-6})
    text = "\n".join(report.measured_gap_lines(results, ref))
    # The lowest measured is the MLP's 2e-6 against the study's 1e-8: 200×, log10(200) = 2.3 orders.
    assert "MLP (baseline) at 2.00e-06" in text and "200× the study's" in text and "2.3 orders of magnitude" in text
    assert "best protocol LMN 2e+04×" in text and "best tuned RBFN 2e+03×" in text
    assert "764 training samples" in text and "Even the general-purpose regressors (GP, MLP)" in text
    # Within a factor of 10: no claim that the figure is out of reach.
    near = _synthetic("hp6", {"RBFN": 3e-8}, {}, {"MLP": 5e-8})
    near_text = "\n".join(report.measured_gap_lines(near, ref))
    assert "within a factor of 10" in near_text and "not reached" not in near_text
    # Far below the study's (the PUMA case).
    below = _synthetic("puma560", {"RBFN": 3e-4}, {}, {"MLP": 1e-6})
    below_text = "\n".join(report.measured_gap_lines(below, {"RBFN": 3e-2}))
    assert "3e+04× below the study's" in below_text or "3e+04× below" in below_text
    assert report.measured_gap_lines(results, {}) == []


def test_tuned_table_ratios_to_the_mlp():
    results = _synthetic("hp6", {"RBFN": 3e-4}, {"RBFN": 2e-5}, {"GP": 1e-5, "MLP": 2e-6})
    text = "\n".join(report._tuned_lines(results))
    assert "| RBFN | protocol | Q=10 | 1 × 10 |" in text and "| 150 |" in text  # 3e-4 / 2e-6
    assert "| RBFN | tuned | Q=100 | 4 × 3 |" in text and "| 10 |" in text  # 2e-5 / 2e-6
    assert "Best local model: RBFN (tuned), test MS 2.00e-05, 10× the MLP's 2.00e-06." in text


# ------------------------------------------------------------------------------------------------ figure
def test_ms_vs_fit_time_figure_axes():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    results = _synthetic("hp6", {"RBFN": 3e-4, "LMN": 2e-4}, {"RBFN": 2e-5, "LMN": 4e-5}, {"GP": 1e-5, "MLP": 2e-6})
    fig = figures.ms_vs_fit_time(results, plt)
    try:
        left, right = fig.axes[:2]
        for ax in (left, right):
            assert ax.get_xscale() == "log" and ax.get_yscale() == "log"
            assert ax.get_xlabel().endswith("(s)")
        assert left.get_ylabel() == "test MS (rad²)"
        # Every model is drawn: 2 protocol + 2 tuned + 2 baselines markers per panel, at their (time, MS).
        pts = {(float(ln.get_xdata()[0]), float(ln.get_ydata()[0])) for ln in left.lines if len(ln.get_xdata()) == 1}
        assert pts == {(0.1, 3e-4), (0.1, 2e-4), (0.3, 2e-5), (0.3, 4e-5), (5.0, 1e-5), (5.0, 2e-6)}
        # The study's best published HP6 figure (RBFN 1.389e-8) as a horizontal line.
        flat = [ln for ln in left.lines if len(ln.get_xdata()) == 2 and ln.get_ydata()[0] == ln.get_ydata()[1]]
        assert [float(ln.get_ydata()[0]) for ln in flat] == [1.3890e-08]
        rows = compare.measured_rows(results)
        assert sorted(r["kind"] for r in rows) == ["baseline"] * 2 + ["protocol"] * 2 + ["tuned"] * 2
    finally:
        plt.close(fig)


def test_ms_vs_fit_time_png_written(tmp_path):
    pytest.importorskip("PIL")
    from PIL import Image

    cfg = config.StudyConfig(**{**first_kwargs(tmp_path), "figures": True, "models": ("RBFN",),
                                "grid_override": _tiny(("RBFN",))})
    result = runner.run_study(cfg)
    png = result.root / "figures" / "ms_vs_fit_time.png"
    assert png.is_file()
    dpi = Image.open(png).info["dpi"]
    assert min(dpi) >= figures.DPI - 1 >= 149
    assert (result.root / "figures" / "val_mse_RBFN-tuned.png").is_file()


# ------------------------------------------------------------------------------------------------ CLI
def test_no_tuned_flag(tmp_path, monkeypatch):
    seen = []
    real = runner.run_study

    def spy(cfg, backend=None):
        seen.append(cfg.tuned)
        # The CLI's settings with the tiny grids of this file and without figures and TensorBoard (their own tests
        # cover them), so the run takes seconds.
        return real(config.StudyConfig(**{**cfg.__dict__, "grid_override": _tiny(), "models": MODELS,
                                          "figures": False, "tensorboard": False}), backend)

    monkeypatch.setattr(runner, "run_study", spy)
    args = ["--robot", "planar2r", "--quick", "--runs", "2", "--no-progress", "--no-baselines", "--models",
            ",".join(MODELS)]
    assert study.main([*args, "--out", str(tmp_path / "a"), "--no-tuned"]) == 0
    assert study.main([*args, "--out", str(tmp_path / "b")]) == 0
    assert seen == [False, True]
    assert "tuned" not in json.loads((tmp_path / "a" / "planar2r" / "results.json").read_text())
    assert list(json.loads((tmp_path / "b" / "planar2r" / "results.json").read_text())["tuned"]) == list(MODELS)
