"""The study's baselines (GP, MLP) in results.json and report.md, and one TensorBoard run per invocation."""

from __future__ import annotations

import json
import math

import pytest
import torch

from torchik.study import config, registry, runner


def _cfg(out, **kw):
    tiny = {"RBFN": registry.get("RBFN").grid(2, True)[:1]}
    return config.StudyConfig(robot="planar2r", models=("RBFN", "LWR"), runs=2, quick=True, seed=3, out=out,
                              progress=False, figures=False, grid_override=tiny, **kw)


def test_baselines_are_reported_beside_the_study_models(tmp_path):
    pytest.importorskip("gpytorch")
    result = runner.run_study(_cfg(tmp_path, baselines=True, tensorboard=False))
    saved = json.loads((result.root / "results.json").read_text())
    assert set(saved["baselines"]) == set(registry.BASELINES) == {"GP", "MLP"}
    n_joints = len(saved["models"]["RBFN"]["test_joint_mse"])
    for name, b in saved["baselines"].items():
        assert b["settings"] == registry.BASELINES[name].settings(True) | (
            {"hidden": [32, 32]} if name == "MLP" else {})
        assert len(b["test_joint_mse"]) == n_joints
        assert b["test_ms"] == pytest.approx(sum(b["test_joint_mse"]) / n_joints)
        assert math.isfinite(b["fit_seconds"]) and b["fit_seconds"] > 0
    report = (result.root / "report.md").read_text()
    assert "## Baselines" in report
    for name in ("GP", "MLP"):
        assert f"| {name} | " in report


def test_no_baselines_by_default_in_the_library(tmp_path):
    result = runner.run_study(_cfg(tmp_path, tensorboard=False))
    assert "baselines" not in result.summary
    assert "## Baselines" not in (result.root / "report.md").read_text()


def test_every_invocation_writes_a_new_tensorboard_run(tmp_path):
    first = runner.run_study(_cfg(tmp_path))
    second = runner.run_study(_cfg(tmp_path))  # the same settings: read from the cache, written again
    runs = sorted(p.name for p in (first.root / "tensorboard").iterdir())
    assert runs == ["run_000", "run_001"] and second.root == first.root
    for run in runs:
        assert len(list((first.root / "tensorboard" / run).glob("events.out.tfevents.*"))) == 1


def test_joint_structure_finds_constant_and_tracking_joints():
    from torchik.study.report import joint_structure_lines
    from torchik.study.splits import joint_structure

    g = torch.Generator().manual_seed(0)
    a, b = torch.rand(50, dtype=torch.float64, generator=g), torch.rand(50, dtype=torch.float64, generator=g)
    theta = torch.stack([a, b, torch.full_like(a, 0.3), 2.0 - 0.5 * a], dim=-1)  # θ3 constant, θ4 = affine(θ1)
    js = joint_structure(theta)
    assert js["constant_joints"] == [3] and js["distinct_joints"] == 2
    assert [j[:2] for j in js["tracking_joints"]] == [[4, 1]] and js["tracking_joints"][0][2] == pytest.approx(-1.0)
    (line, _) = joint_structure_lines({"joint_structure": js})
    assert "θ3 is constant" in line and "θ4 tracks θ1" in line and "4 joints" in line and "2 distinct" in line
    assert joint_structure_lines({"joint_structure": joint_structure(theta[:, :2])}) == []


def _scalars(run_dir) -> dict[str, list[tuple[int, float]]]:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    acc = EventAccumulator(str(run_dir), size_guidance={"scalars": 0})
    acc.Reload()
    return {tag: [(e.step, e.value) for e in acc.Scalars(tag)] for tag in acc.Tags()["scalars"]}


def test_baselines_and_tuned_variants_are_logged_to_tensorboard(tmp_path, capsys):
    pytest.importorskip("gpytorch")
    pytest.importorskip("tensorboard")
    tiny = {"RBFN": registry.get("RBFN").grid(2, True)[:2], "RBFN-tuned": registry.get("RBFN-tuned").grid(2, True)[:2]}
    cfg = config.StudyConfig(robot="planar2r", models=("RBFN",), runs=2, quick=True, seed=3, out=tmp_path,
                             progress=False, figures=False, grid_override=tiny, baselines=True, tuned=True,
                             status=True)
    result = runner.run_study(cfg)
    saved = result.summary
    scalars = _scalars(next((result.root / "tensorboard").iterdir()))
    for name, b in saved["baselines"].items():
        assert scalars[f"{name}/test/ms"] == [(0, pytest.approx(b["test_ms"], rel=1e-6))]
        assert scalars[f"{name}/test/mse_theta2"] == [(0, pytest.approx(b["test_joint_mse"][1], rel=1e-6))]
        assert f"{name}/fit_seconds" in scalars
    t = saved["tuned"]["RBFN"]
    assert t["name"] == "RBFN-tuned"
    assert scalars["RBFN-tuned/test/ms"] == [(0, pytest.approx(t["test_ms"], rel=1e-6))]
    # The tuned grid's columns, as the study models' (float32 in the event file).
    assert [s for s, _ in scalars["RBFN-tuned/val_mse_mean"]] == list(range(len(t["grid"])))
    assert [v for _, v in scalars["RBFN-tuned/val_mse_mean"]] == pytest.approx(t["val_mse_mean"], rel=1e-6)
    assert scalars["RBFN-tuned/selected/j"] == [(0, t["selected_index"])]
    assert "RBFN/val_mse/run01" in scalars
    # Status lines on stderr for every stage after the progress bar.
    err = capsys.readouterr().err
    for needle in ("tuned variants", "baseline GP", "baseline MLP: test MS", "TensorBoard events written"):
        assert needle in err, err
    assert all(line.startswith("torchik study: planar2r: ") for line in err.strip().splitlines())


def test_the_library_prints_no_status_lines_by_default(tmp_path, capsys):
    runner.run_study(_cfg(tmp_path, tensorboard=False))
    assert capsys.readouterr().err == ""
