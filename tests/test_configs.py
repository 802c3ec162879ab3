"""Every shipped config parses and instantiates (no fitting) and holds the study's selected hyper-parameters."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from torchik.cli.lightning import main
from torchik.lightning import IKDataModule, LocalModelTask
from torchik.lightning.cli import TorchikCLI

CONFIGS = Path(__file__).resolve().parents[1] / "configs"
ROBOTS = ("planar2r", "puma560", "hp6")
MODELS = ("rbfn", "lmn", "llm", "ksom", "lwr", "cp")
CLASSES = {"rbfn": "RBFN", "lmn": "LMN", "llm": "LLM", "ksom": "KSOM", "lwr": "LWR", "cp": "CP"}

# study.md §7, "Selected hyper-parameters" (written out here, not read from the package).
SELECTED = {
    ("planar2r", "rbfn"): {"n_centers": 25},
    ("planar2r", "lmn"): {"n_centers": 23},
    ("planar2r", "llm"): {"grid": (11, 11)},
    ("planar2r", "cp"): {"grid": (11, 11)},
    ("planar2r", "ksom"): {"grid": (23, 23), "k": 100},
    ("puma560", "rbfn"): {"n_centers": 88},
    ("puma560", "lmn"): {"n_centers": 100},
    ("puma560", "llm"): {"grid": (8, 8)},
    ("puma560", "cp"): {"grid": (16, 16)},
    ("puma560", "ksom"): {"grid": (11, 11), "k": 4},
    ("hp6", "rbfn"): {"n_centers": 97},
    ("hp6", "lmn"): {"n_centers": 91},
    ("hp6", "llm"): {"grid": (8, 8)},
    ("hp6", "cp"): {"grid": (13, 13)},
    ("hp6", "ksom"): {"grid": (6, 6), "k": 16},
}
ALL = [(r, m) for r in ROBOTS for m in MODELS]


def test_exactly_the_eighteen_configs_ship():
    shipped = sorted(p.relative_to(CONFIGS).as_posix() for p in CONFIGS.glob("*/*.yaml"))
    assert shipped == sorted(f"{r}/{m}.yaml" for r, m in ALL)


@pytest.mark.parametrize("robot, model", ALL, ids=[f"{r}-{m}" for r, m in ALL])
def test_config_instantiates(robot, model):
    path = CONFIGS / robot / f"{model}.yaml"
    cli = TorchikCLI(["--config", str(path), "--trainer.logger", "false"], run=False)
    assert isinstance(cli.model, LocalModelTask) and isinstance(cli.datamodule, IKDataModule)
    assert type(cli.model.model).__name__ == CLASSES[model]
    assert cli.datamodule.robot_name == robot and not cli.datamodule.splits  # nothing loaded or fitted
    assert not cli.model.model.is_fitted
    for name, value in SELECTED.get((robot, model), {}).items():
        got = getattr(cli.model.model, name)
        assert (tuple(got) if isinstance(value, tuple) else got) == value, name
    if model == "lwr":
        assert cli.model.model.cutoff == 0.0
    # The trainer must allow the model's whole schedule (SOM epochs, K-means iterations up to convergence).
    assert cli.trainer.max_epochs >= min(cli.model.model.max_steps, 100)


def test_print_config_round_trips(capsys):
    path = CONFIGS / "puma560" / "ksom.yaml"
    with pytest.raises(SystemExit) as exit_info:
        TorchikCLI(["fit", "--config", str(path), "--print_config"])
    assert exit_info.value.code in (0, None)
    printed = yaml.safe_load(capsys.readouterr().out)
    assert printed["model"]["model"]["class_path"] == "torchik.models.ksom.KSOM"
    assert printed["model"]["model"]["init_args"]["k"] == 4
    assert printed["data"]["robot"] == "puma560"
    assert main(["fit", "--config", str(path), "--print_config"]) == 0
