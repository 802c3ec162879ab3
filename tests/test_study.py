"""End-to-end tests of ``torchik study``: outputs, resume after an interruption, determinism, CLI errors."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
import torch

from torchik.cli import study
from dataclasses import replace

from torchik.study import config, registry, runner, splits
from study_helpers import strip_timings

RESULT_KEYS = {"robot", "n_samples", "split", "models", "ranking", "ks", "acf"}
MODEL_KEYS = {"grid", "val_mse_mean", "val_mse_std", "selected", "best_run", "test_joint_mse", "test_ms",
              "trajectories", "ms_traj", "fit_seconds"}


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("study")
    code = study.main(["--robot", "planar2r", "--quick", "--runs", "2", "--seed", "3", "--out", str(out),
                       "--input-noise", "0.001", "--no-progress"])
    return code, out / "planar2r"


def test_quick_study_outputs(quick_run):
    code, root = quick_run
    assert code == 0
    results = json.loads((root / "results.json").read_text())
    assert RESULT_KEYS <= set(results)
    assert set(results["split"]) == {"train", "val", "test"}
    assert results["n_samples"] == 2016 and results["split"]["test"] == 403
    assert set(results["models"]) == set(registry.MODEL_NAMES)
    for name, m in results["models"].items():
        assert MODEL_KEYS <= set(m), name
        assert len(m["grid"]) == len(m["val_mse_mean"]) == len(m["val_mse_std"])
        assert len(m["test_joint_mse"]) == 2 and m["test_ms"] > 0
        assert set(m["trajectories"]) == {"circle", "spiral"}
        assert 0 <= m["best_run"] < 2
    assert sorted(results["ranking"]) == sorted(registry.MODEL_NAMES)
    ms = [results["models"][n]["test_ms"] for n in results["ranking"]]
    assert ms == sorted(ms)
    assert set(results["ks"]) >= {"models", "statistic", "pvalue", "rejected"}
    assert results["ks"]["models"] == results["ranking"][:2]
    acf = results["acf"]
    assert set(acf) >= {"model", "lags", "values", "bound"} and acf["values"][0] == pytest.approx(1.0)
    assert len(results["noise"]["test_ms"]["RBFN"]) == 1
    report = (root / "report.md").read_text()
    for heading in ("Selected hyper-parameters", "Test errors and ranking", "Trajectory distances", "Kolmogorov"):
        assert heading in report
    # Every ratio column says what it divides; the test table has a verdict per model.
    assert "| ratio |" not in report and "ratio |" not in report
    assert "| MS ours / study | verdict |" in report
    figures = {p.name for p in (root / "figures").glob("*.png")}
    best = results["ranking"][0]
    assert {"ecdf.png", "acf.png", f"joints_{best}.png", f"scatter_{best}.png", f"cartesian_{best}.png"} <= figures
    assert {f"val_mse_{n}.png" for n in registry.MODEL_NAMES} <= figures
    assert list((root / "tensorboard" / "run_000").glob("events.out.tfevents.*"))


def test_tensorboard_has_run_curves_and_figures(quick_run):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    _, root = quick_run
    acc = EventAccumulator(str(root / "tensorboard" / "run_000"), size_guidance={"images": 0, "scalars": 0})
    acc.Reload()
    tags = acc.Tags()
    assert "RBFN/val_mse/run00" in tags["scalars"] and "RBFN/val_mse/run01" in tags["scalars"]
    assert any(t.endswith("selected/val/mse") for t in tags["scalars"])
    assert "figures/ecdf" in tags["images"]


def _tiny_cfg(out, **kw):
    tiny = {
        "RBFN": registry.get("RBFN").grid(2, True)[:2],
        "LLM": registry.get("LLM").grid(2, True)[:1],
        "KSOM": registry.get("KSOM").grid(2, True)[:1],
    }
    return config.StudyConfig(robot="planar2r", models=("RBFN", "LWR", "LLM", "KSOM"), runs=2, quick=True, seed=5,
                              out=out, progress=False, figures=False, tensorboard=False, grid_override=tiny, **kw)


class _Interrupt(Exception):
    pass


def test_resume_after_interruption_and_determinism(tmp_path):
    fresh = runner.run_study(_tiny_cfg(tmp_path / "a")).summary

    seen = []

    def stop_after_two(model, key, cached):
        seen.append((model, key))
        if len(seen) == 2:
            raise _Interrupt

    with pytest.raises(_Interrupt):
        runner.run_study(_tiny_cfg(tmp_path / "b", on_cell=stop_after_two))
    cache = tmp_path / "b" / "planar2r" / "cache"
    assert len(list(cache.rglob("*.pt"))) == 2
    assert not list(cache.rglob("*.tmp"))

    resumed = runner.run_study(_tiny_cfg(tmp_path / "b"))
    resumed, stats = resumed.summary, resumed.stats
    assert stats.cached == seen  # the two finished cells were read, not refitted
    assert set(stats.fitted).isdisjoint(seen) and len(stats.fitted) == 5 - 2
    assert strip_timings(resumed) == strip_timings(fresh)

    again = runner.run_study(_tiny_cfg(tmp_path / "b"))
    again, stats = again.summary, again.stats
    assert stats.fitted == [] and strip_timings(again) == strip_timings(fresh)


def test_corrupt_cache_entry_is_refitted(tmp_path):
    cfg = _tiny_cfg(tmp_path)
    first = runner.run_study(cfg).summary
    entry = next((tmp_path / "planar2r" / "cache" / "RBFN").glob("*.pt"))
    entry.write_bytes(b"not a torch file")
    second = runner.run_study(cfg)
    second, stats = second.summary, second.stats
    assert ("RBFN", entry.stem) in stats.fitted
    assert strip_timings(second) == strip_timings(first)


def test_other_seed_other_numbers(tmp_path):
    a = runner.run_study(_tiny_cfg(tmp_path / "a")).summary
    b = runner.run_study(replace(_tiny_cfg(tmp_path / "b"), seed=6)).summary
    assert a["models"]["RBFN"]["val_mse_mean"] != b["models"]["RBFN"]["val_mse_mean"]


def test_derive_seed_fixed_values():
    # Literal values: a changed hash, separator, reduction or part order would silently re-seed every cached
    # study, so the seeds are pinned.
    assert config.derive_seed(0, "KMEANS", "Q025", 3) == 755489319
    assert config.derive_seed(7, "KSOM", "P04x04", 0) == 1086379576
    assert config.derive_seed(0, "noise", 0.001, 2) == 1072183088
    assert config.derive_seed(2**40, "LWR", "lwr", 9) == 2018486270
    assert config.derive_seed(0, "KMEANS", "Q025", 4) != 755489319


def test_rbfn_and_lmn_share_their_centres_seeds():
    from torchik.study.cells import cell_seeds

    assert cell_seeds("RBFN", "Q025", 0, 4) == cell_seeds("LMN", "Q025", 0, 4)
    assert cell_seeds("RBFN", "Q025", 0, 4)[3] == 755489319
    assert cell_seeds("LLM", "Q025", 0, 4) != cell_seeds("RBFN", "Q025", 0, 4)


@pytest.mark.parametrize(
    "argv, needle",
    [
        (["--robot", "kuka"], "unknown robot"),
        (["--models", "RBFN,MLP"], "unknown model"),
        (["--runs", "0"], "--runs"),
        (["--input-noise", "abc"], "--input-noise"),
        (["--bogus"], "unrecognized"),
    ],
)
def test_cli_errors(argv, needle, capsys, tmp_path):
    assert study.main([*argv, "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert needle in err and len(err.splitlines()) == 1
    assert not any(tmp_path.iterdir())


def test_grids():
    grid = {name: spec.grid for name, spec in registry.REGISTRY.items()}
    assert [p.hp["Q"] for p in grid["RBFN"](2, False)] == list(range(2, 101))
    assert [p.hp["units"] for p in grid["LLM"](3, False)] == [p * p for p in range(4, 12)]
    ksom = grid["KSOM"](3, False)
    assert all(p.variants[0]["K"] == 4 and p.variants[-1]["K"] == p.hp["units"] for p in ksom)
    assert [v["K"] for v in grid["LWR"](2, False)[0].variants] == list(range(-5, 6))
    with pytest.raises(ValueError, match="unknown model"):
        registry.get("MLP")


# ---------------------------------------------------------------------------------------------- any URDF
UR5 = str(Path(__file__).resolve().parents[1] / "urdf" / "ur5.urdf")
UR5_RANGES = "-0.8:0.8,-1.3:-0.3,0.5:2.0,-pi/2:-pi/2,pi/2:pi/2,0:0"


def test_urdf_quick_study(tmp_path):
    code = study.main(["--robot", UR5, "--quick", "--runs", "2", "--samples", "400", "--joint-ranges", UR5_RANGES,
                       "--models", "RBFN,LMN,LWR,LLM", "--input-noise", "0.001,0.01", "--out", str(tmp_path),
                       "--no-progress"])
    assert code == 0
    (root,) = tmp_path.glob("ur5-*")  # a URDF's folder: slug of its name + digest of its content
    results = json.loads((root / "results.json").read_text())
    assert RESULT_KEYS <= set(results) and results["robot"] == "ur5"
    assert results["n_samples"] == 400 and results["split"] == {"train": 240, "val": 80, "test": 80}
    assert results["data_set"]["sampling"] == "joint"
    assert results["data_set"]["joint_ranges"][3] == pytest.approx([-math.pi / 2, -math.pi / 2])
    for name, m in results["models"].items():
        assert MODEL_KEYS <= set(m), name
        assert set(m["trajectories"]) == {"joint_path"} and len(m["test_joint_mse"]) == 6
        assert m["shifted_trajectory_flagged"]["share"]["joint_path"] == 1.0
    assert len(results["noise"]["test_ms"]["LLM"]) == 2
    report = (root / "report.md").read_text()
    assert "did not cover ur5" in report and "| — |" in report and "Study ranking: — (not covered)" in report
    assert {"noise.png", "ecdf.png"} <= {p.name for p in (root / "figures").glob("*.png")}


@pytest.mark.parametrize(
    "argv, needle",
    [
        (["--robot", "missing/robot.urdf"], "--robot"),
        (["--robot", UR5, "--joint-ranges", "0:1,0:1"], "6 joints"),
        (["--robot", UR5, "--joint-ranges", "1:0,0:1,0:1,0:1,0:1,0:1"], "lo <= hi"),
        (["--robot", UR5, "--joint-ranges", "a:1,0:1,0:1,0:1,0:1,0:1"], "multiple of pi"),
        (["--robot", UR5, "--joint-ranges", "0-1,0:1,0:1,0:1,0:1,0:1"], "lo:hi"),
        (["--robot", "planar2r", "--joint-ranges", "0:1,0:1"], "URDF robots only"),
    ],
)
def test_urdf_cli_errors(argv, needle, capsys, tmp_path):
    assert study.main([*argv, "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert needle in err and len(err.splitlines()) == 1
    assert not any(tmp_path.iterdir())


def test_joint_range_angles():
    ranges = study._joint_ranges("-pi/2:pi, 0:2*pi/3 ,-1.5:.5")
    assert [v for r in ranges for v in r] == pytest.approx([-math.pi / 2, math.pi, 0.0, 2 * math.pi / 3, -1.5, 0.5])


# ---------------------------------------------------------------------------------------------- noise
def test_noise_changes_the_training_inputs_only():
    from torchik.robots import load_robot

    dataset, _ = splits.make_dataset(load_robot("planar2r"), config.StudyConfig(robot="planar2r"))
    clean = splits.make_splits(dataset, runs=3, seed=0)
    sigma = 0.005
    noisy = splits.noisy_training_inputs(clean, sigma, seed=0)
    assert torch.equal(noisy.test_x, clean.test_x) and torch.equal(noisy.test_theta, clean.test_theta)
    for r in range(3):
        assert torch.equal(noisy.val_x[r], clean.val_x[r]) and torch.equal(noisy.val_theta[r], clean.val_theta[r])
        assert torch.equal(noisy.train_theta[r], clean.train_theta[r])
        delta = noisy.train_x[r] - clean.train_x[r]
        assert delta.shape == clean.train_x[r].shape
        assert float(delta.std()) == pytest.approx(sigma, rel=0.05) and abs(float(delta.mean())) < sigma / 10
    again = splits.noisy_training_inputs(clean, sigma, seed=0)
    assert all(torch.equal(a, b) for a, b in zip(again.train_x, noisy.train_x))
    assert not torch.equal(splits.noisy_training_inputs(clean, sigma, seed=1).train_x[0], noisy.train_x[0])


def test_report_shows_noise_domain_and_boundary(quick_run):
    from torchik.study import report

    _, root = quick_run
    results = json.loads((root / "results.json").read_text())
    text = (root / "report.md").read_text()
    assert "Input noise" in text and "validation set" in text and (root / "figures" / "noise.png").is_file()
    assert "Out-of-domain flags" in text and "No trajectory point is flagged inside the training region" in text
    for m in results["models"].values():
        assert m["trajectory_out_of_domain_points"]["circle"]["count"] == 0
        assert m["shifted_trajectory_flagged"]["share"] == {"circle": 1.0, "spiral": 1.0}
    b = results["diagnostics"]["boundary"]
    assert 0 < b["sample_share"] < 1 and set(b["error_share"]) == set(registry.MODEL_NAMES)
    assert "Where the test error is" in text and "winner's map alone" in text
    results["models"]["LLM"]["trajectory_out_of_domain_points"]["circle"] = {"count": 2, "n": 1001, "first": [7, 8]}
    assert "**LLM** flags 2 of 1001 circle points" in report.render_markdown(results)
