"""The local models with the ARD input metric in a study: the shipped selection, its checks, the fits on run 0's
split, and their table in report.md against the MLP."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
import torch

from torchik.models import CP, KSOM, LLM, LMN, LWR, RBFN
from torchik.models.metric import InputMetric
from torchik.robots import load_robot
from torchik.study import config, registry, runner
from torchik.study.compare import measured_rows
from torchik.study.metric_variants import SELECTION, build_variant, fit_metric_variants, load_selection, near_singular
from torchik.study.report import render_markdown

ROOT = Path(__file__).resolve().parents[1]
CLASSES = {"RBFN": RBFN, "LMN": LMN, "LWR": LWR, "LLM": LLM, "KSOM": KSOM, "CP": CP}


def test_the_shipped_selection_is_the_configs_file_and_builds_every_entry():
    assert (ROOT / "configs" / "tuned_ard.yaml").resolve().samefile(SELECTION)
    selection = load_selection()
    assert sorted(selection) == ["hp6", "planar2r", "puma560"]
    for robot, models in selection.items():
        m = 2 if robot == "planar2r" else 3
        assert sorted(models) == sorted(CLASSES)
        for name, entry in models.items():
            model = build_variant(name, entry, seed=0)
            if entry["scale"] is None and not entry["standardize"]:
                assert type(model) is CLASSES[name]  # the tuned model itself, on the raw positions
            else:
                assert isinstance(model, InputMetric) and isinstance(model.model, CLASSES[name])
                assert entry["scale"] is None or len(model.scale) == m
            assert entry["kept_tuned"] == (entry["scale"] is None)


@pytest.mark.parametrize("text, match", [
    (None, "cannot read it"),
    ("- a\n- b\n", "expected a mapping"),
    ("puma560: {MLPX: {settings: {}, scale: null, standardize: false, kept_tuned: true}}", "unknown model"),
    ("puma560: {RBFN: {settings: {}, scale: null}}", "expected the keys"),
    ("puma560: {RBFN: {settings: {}, scale: [1.0, 0.0], standardize: true, kept_tuned: false}}", "positive numbers"),
    ("puma560: {RBFN: {settings: 3, scale: null, standardize: false, kept_tuned: true}}", "settings should be"),
    ("puma560: [oops", "cannot read it"),
])
def test_a_bad_selection_file_is_refused_with_what_is_wrong(tmp_path, text, match):
    path = tmp_path / "sel.yaml"
    if text is not None:
        path.write_text(text)
    with pytest.raises(ValueError, match=match):
        load_selection(path)


def test_near_singular_holds_the_planar_arms_stretched_and_folded_points():
    # The planar 2R arm's position Jacobian has det = l1 l2 sin θ2: its least singular value vanishes exactly
    # where sin θ2 = 0, so the points of smallest |sin θ2| are in the near-singular fifth.
    robot = load_robot("planar2r")
    g = torch.Generator().manual_seed(0)
    lo, hi = robot.joint_limits.unbind(-1)
    theta = lo + (hi - lo) * torch.rand(500, 2, generator=g, dtype=torch.float64)
    mask = near_singular(robot, theta, 2)
    assert abs(int(mask.sum()) - 100) <= 1
    s = theta[:, 1].sin().abs()
    assert mask[s <= torch.quantile(s, 0.05)].all()
    assert not mask[s >= torch.quantile(s, 0.5)].any()


def test_variants_fit_on_run_0_and_score_on_the_test_set():
    from torchik.study.splits import make_dataset, make_splits

    robot = load_robot("planar2r")
    cfg = config.StudyConfig(robot="planar2r")
    dataset, fingerprint = make_dataset(robot, cfg)
    splits = make_splits(dataset, 1, cfg.seed, fingerprint)
    out = fit_metric_variants(robot, "planar2r", splits, ("LWR", "LMN"), seed=0)
    assert set(out["variants"]) == {"LWR", "LMN"}
    entries = load_selection()["planar2r"]
    for name, v in out["variants"].items():
        model = build_variant(name, entries[name], 0).fit(splits.train_x[0], splits.train_theta[0])
        with torch.no_grad():
            err = (model(splits.test_x) - splits.test_theta) ** 2
        # the study's selection metric: the mean over the joints of each joint's mean squared error
        assert v["test_ms"] == pytest.approx(float(err.mean(0).mean()), rel=1e-9)
        assert 0.0 <= v["near_singular_share"] <= 1.0 and v["fit_seconds"] > 0
        assert v["kept_tuned"] == entries[name]["kept_tuned"]
    none = fit_metric_variants(robot, "ur5", splits, ("LWR",), seed=0)
    assert none["variants"] == {} and "no entry for ur5" in none["note"]


def _results(variants: dict, mlp: float) -> dict:
    return {"robot": "puma560", "models": {}, "baselines": {"MLP": {"settings": {}, "test_ms": mlp,
                                                                   "test_joint_mse": [mlp] * 3, "fit_seconds": 1.0}},
            "metric_variants": {"source": "configs/tuned_ard.yaml (shipped)", "variants": variants}}


def _variant(ms: float, kept: bool, share: float = 0.9) -> dict:
    return {"settings": {"n_centers": 10}, "scale": None if kept else [1.0, 0.5, 1.0], "standardize": not kept,
            "kept_tuned": kept, "test_ms": ms, "test_joint_mse": [ms] * 3, "val_ms": ms, "fit_seconds": 0.2,
            "near_singular_share": share, "warnings": []}


def test_the_report_says_whether_the_best_is_within_3x_of_the_mlp_and_where_its_error_lies():
    from torchik.study.report import _metric_lines

    far = "\n".join(_metric_lines(_results({"RBFN": _variant(8e-6, False), "LWR": _variant(5e-5, True)}, 1e-6)))
    assert "| RBFN | 1, 0.5, 1 |" in far and "| LWR | kept tuned |" in far
    assert "Best of them: RBFN, 8× the MLP's" in far and "not within 3×" in far and "90% of its squared" in far
    near = "\n".join(_metric_lines(_results({"RBFN": _variant(2.5e-6, False)}, 1e-6)))
    assert "2.5× the MLP's" in near and "within 3× of it." in near and "not within" not in near
    # only the variants that differ from the tuned model are rows of their own beside the tuned ones
    rows = measured_rows(_results({"RBFN": _variant(8e-6, False), "LWR": _variant(5e-5, True)}, 1e-6))
    assert [(r["model"], r["kind"]) for r in rows] == [("RBFN", "tuned+ARD"), ("MLP", "baseline")]


def test_a_study_reports_the_variants_and_no_ard_leaves_them_out(tmp_path):
    tiny = {"RBFN": registry.get("RBFN").grid(2, True)[:1]}
    common = dict(robot="planar2r", models=("RBFN", "LWR"), runs=1, quick=True, seed=3, progress=False,
                  figures=False, tensorboard=False, grid_override=tiny)
    result = runner.run_study(config.StudyConfig(out=tmp_path / "a", metric_variants=True, **common))
    saved = json.loads((result.root / "results.json").read_text())
    assert set(saved["metric_variants"]["variants"]) == {"RBFN", "LWR"}
    assert all(math.isfinite(v["test_ms"]) for v in saved["metric_variants"]["variants"].values())
    report = (result.root / "report.md").read_text()
    assert "## Local models with a per-dimension input metric" in report and "| LWR | kept tuned |" in report
    plain = runner.run_study(config.StudyConfig(out=tmp_path / "b", **common))
    assert "metric_variants" not in plain.summary
    assert "per-dimension input metric" not in render_markdown(plain.summary)


def test_the_cli_refuses_a_bad_selection_file_before_fitting(tmp_path):
    from torchik.cli import study

    bad = tmp_path / "sel.yaml"
    bad.write_text("puma560: {RBFN: {settings: {}, scale: [-1], standardize: true, kept_tuned: false}}")
    args = ["--robot", "planar2r", "--quick", "--runs", "1", "--quiet", "--no-baselines", "--no-tuned",
            "--out", str(tmp_path / "out"), "--ard-selection", str(bad)]
    assert study.main(args) == 2
    assert not (tmp_path / "out").exists() or not any((tmp_path / "out").rglob("results.json"))
