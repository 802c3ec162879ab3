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
