"""``torchik fit | test | predict`` end to end through :func:`torchik.cli.lightning.main`, and its errors."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

from torchik.cli.lightning import main

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = ROOT / "configs"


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
    code = "import sys; from torchik.cli.lightning import main; sys.exit(main(sys.argv[1:]))"
    out = subprocess.run(
        [sys.executable, "-c", code, "fit", "--config", str(CONFIGS / "hp6" / "cp.yaml"), "--data.robot", "nope"],
        capture_output=True,
        text=True,
    )
    assert out.returncode == 2
    assert "Traceback" not in out.stderr
    assert out.stderr.strip().splitlines()[-1].startswith("torchik: error: IKDataModule: unknown robot 'nope'")


def _cli(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    code = "import sys; from torchik.cli import main; sys.exit(main(sys.argv[1:]))"
    # This checkout's torchik, not whichever one the environment has installed.
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    return subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True, cwd=cwd, env=env)


# What Lightning and the frameworks print that a torchik user should not see.
NOISE = ("Tip", "litlogger", "litmodels", "GPU available", "TPU available", "deprecated", "dirpath has changed",
         "Be aware", "Params", "Traceback")


def test_fit_and_test_print_no_banners_and_end_with_a_metric_summary(tmp_path):
    config = str(CONFIGS / "planar2r" / "lwr.yaml")
    quiet = ["--trainer.enable_progress_bar", "false"]
    fit = _cli("fit", "--config", config, *quiet, cwd=tmp_path)
    assert fit.returncode == 0, fit.stderr
    output = fit.stdout + fit.stderr
    assert not [word for word in NOISE if word in output], output
    last = fit.stdout.strip().splitlines()[-1]
    assert last.startswith("torchik fit: LWR on planar2r: 1 epochs, train/mse ") and "val/mse " in last

    (ckpt,) = (tmp_path / "lightning_logs" / "version_0" / "checkpoints").glob("*.ckpt")
    test = _cli("test", "--config", config, *quiet, "--ckpt_path", str(ckpt), cwd=tmp_path)
    assert test.returncode == 0, test.stderr
    output = test.stdout + test.stderr
    assert not [word for word in NOISE if word in output], output
    last = test.stdout.strip().splitlines()[-1]
    assert last.startswith("torchik test: LWR on planar2r: test/mse ")
    # test/mse is the sum of the per-joint MSE, test/ms their mean: with two joints, twice as large.
    mse, ms = (float(part.split()[1]) for part in last.split(": ", 2)[2].split(", "))
    assert mse == pytest.approx(2 * ms, rel=1e-3)


def _garbage(tmp_path: Path) -> str:
    path = tmp_path / "garbage.ckpt"
    path.write_bytes(bytes(range(256)) * 4)
    return str(path)


@pytest.mark.parametrize(
    "args, match",
    [
        (lambda p: ["fit", "--trainer.max_epochs", "-5"], "max_epochs"),
        (lambda p: ["fit", "--trainer.accelerator", "gpu"], "gpu"),
        (lambda p: ["test", "--ckpt_path", "/missing.ckpt"], "no such checkpoint file"),
        (lambda p: ["test", "--ckpt_path", _garbage(p)], "not a readable checkpoint"),
    ],
    ids=["negative-max-epochs", "gpu-without-one", "missing-ckpt", "garbage-ckpt"],
)
def test_trainer_and_checkpoint_mistakes_are_one_error_line(args, match, tmp_path, monkeypatch, capfd):
    argv = args(tmp_path)
    if "gpu" in argv and torch.cuda.is_available():
        pytest.skip("this machine has a GPU")
    monkeypatch.chdir(tmp_path)
    code = main([argv[0], "--config", str(CONFIGS / "planar2r" / "lwr.yaml"), *argv[1:],
                 "--trainer.enable_progress_bar", "false"])
    out, err = capfd.readouterr()
    assert code == 2
    assert "Traceback" not in out + err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("torchik: error: ") and match in lines[0]
