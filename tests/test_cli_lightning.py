"""``torchik fit | test | predict`` end to end through :func:`torchik.lightning.cli.main`, and its errors."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
import torch
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

from torchik.lightning.cli import main

CONFIGS = Path(__file__).resolve().parents[1] / "configs"


def _events(log_dir: Path) -> EventAccumulator:
    acc = EventAccumulator(str(log_dir), size_guidance={"scalars": 0, "images": 0})
    acc.Reload()
    return acc


def test_fit_test_predict_end_to_end(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    config = str(CONFIGS / "planar2r" / "llm.yaml")
    small = ["--model.model.init_args.grid", "[4, 4]", "--model.model.init_args.schedule.epochs", "3"]
    quiet = ["--trainer.enable_progress_bar", "false", "--trainer.enable_model_summary", "false"]
    assert main(["fit", "--config", config, *small, "--trainer.max_epochs", "3", *quiet]) == 0

    run = tmp_path / "lightning_logs" / "version_0"
    tags = _events(run).Tags()["scalars"]
    assert {"train/mse", "val/mse", "hp_metric", "time/fit_s"} <= set(tags)
    acc = _events(run)
    assert [e.step for e in acc.Scalars("train/mse")] == [0, 1, 2]
    assert len(acc.Scalars("val/mse")) == 3
    assert (run / "config.yaml").is_file()

    (ckpt,) = (run / "checkpoints").glob("*.ckpt")
    torch.load(ckpt, weights_only=True)
    assert main(["test", "--config", config, *small, *quiet, "--ckpt_path", str(ckpt)]) == 0
    test_run = tmp_path / "lightning_logs" / "version_1"
    acc = _events(test_run)
    assert {"test/mse", "test/ms", "test/mse_joint1", "test/mse_joint2"} <= set(acc.Tags()["scalars"])
    assert acc.Tags()["images"] == ["test/desired_vs_estimated"]

    assert main(["predict", "--config", config, *small, *quiet, "--ckpt_path", str(ckpt)]) == 0


def test_unknown_robot_is_one_error_line(capsys):
    code = main(["fit", "--config", str(CONFIGS / "planar2r" / "llm.yaml"), "--data.robot", "r2d2"])
    err = capsys.readouterr().err
    assert code == 2
    assert err.strip().splitlines() == [
        "torchik: error: IKDataModule: unknown robot 'r2d2'; expected one of ['planar2r', 'puma560', 'hp6'] "
        "or the path of a URDF file"
    ]


@pytest.mark.parametrize(
    "args, match",
    [
        (["--data.dtype", "float16"], "float16"),
        (["--trainer.max_epochs", "many"], "max_epochs"),
        (["--model.model.init_args.no_such_option", "1"], "no_such_option"),
    ],
)
def test_bad_values_exit_2_without_traceback(args, match, capsys):
    code = main(["fit", "--config", str(CONFIGS / "planar2r" / "llm.yaml"), *args])
    err = capsys.readouterr().err
    assert code == 2 and "error" in err and match in err and "Traceback" not in err


def test_validate_without_checkpoint_says_not_fitted(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    code = main(["validate", "--config", str(CONFIGS / "planar2r" / "lwr.yaml"), "--trainer.logger", "false"])
    err = capsys.readouterr().err
    assert code == 2 and "torchik: error: LWR is not fitted" in err


def test_error_from_a_subprocess_has_no_traceback():
    code = "import sys; from torchik.lightning.cli import main; sys.exit(main(sys.argv[1:]))"
    out = subprocess.run(
        [sys.executable, "-c", code, "fit", "--config", str(CONFIGS / "hp6" / "cp.yaml"), "--data.robot", "nope"],
        capture_output=True,
        text=True,
    )
    assert out.returncode == 2
    assert "Traceback" not in out.stderr
    assert out.stderr.strip().splitlines()[-1].startswith("torchik: error: IKDataModule: unknown robot 'nope'")
