"""The LightningCLI over :class:`LocalModelTask` and :class:`IKDataModule`, which ``torchik fit | validate | test |
predict`` runs (:mod:`torchik.cli.lightning`).

The hyper-parameters live in YAML (``configs/<robot>/<model>.yaml``)::

    torchik fit --config configs/planar2r/rbfn.yaml
    torchik test --config configs/planar2r/rbfn.yaml --ckpt_path "$(ls lightning_logs/version_0/checkpoints/*.ckpt)"
    torchik fit --config configs/planar2r/rbfn.yaml --model.model.init_args.n_centers 30 --print_config

The model is given by class path and init args under ``model.model``. Every run logs to TensorBoard under
``lightning_logs/`` and records learning curves, a test figure and the fit time (see
:mod:`torchik.lightning.callbacks`).

The terminal shows the progress bar, Lightning's test table and, at the end, one ``torchik <subcommand>:``
line with the metrics; Lightning's informational banners (accelerator lines, product tips, the model
summary of a parameter-free model) and framework deprecation warnings are not shown. A missing or unreadable
``--ckpt_path`` is reported before anything runs.
"""

from __future__ import annotations

import contextlib
import logging
import warnings
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import torch
from lightning.pytorch.cli import LightningCLI

from torchik.lightning.callbacks import FigureCallback, MSECurveCallback, TimingCallback
from torchik.lightning.datamodule import IKDataModule
from torchik.lightning.task import LocalModelTask

__all__ = ["TorchikCLI", "check_checkpoint", "quiet_framework", "trainer_defaults"]


def trainer_defaults() -> dict[str, Any]:
    """Trainer settings for local models: one batch per epoch, no sanity validation, TensorBoard logs."""
    return {
        "logger": {
            "class_path": "lightning.pytorch.loggers.TensorBoardLogger",
            "init_args": {"save_dir": ".", "name": "lightning_logs"},
        },
        "num_sanity_val_steps": 0,
        "log_every_n_steps": 1,
        "enable_progress_bar": True,
        # A local model has no trainable parameters; the summary table is noise (and with ``rich`` installed,
        # Lightning prints it to the console past the logging levels that quiet_framework sets).
        "enable_model_summary": False,
        # Fresh instances per CLI: callbacks hold per-run state.
        "callbacks": [MSECurveCallback(), TimingCallback(), FigureCallback()],
    }


class TorchikCLI(LightningCLI):
    """LightningCLI with torchik's task, data module and defaults (no optimizer arguments, no global seed)."""

    def __init__(self, args: list[str] | None = None, *, run: bool = True, **kwargs: Any) -> None:
        options: dict[str, Any] = {
            "save_config_kwargs": {"overwrite": True},
            "trainer_defaults": trainer_defaults(),
            "seed_everything_default": False,
            "auto_configure_optimizers": False,
            "parser_kwargs": {"prog": "torchik"} if run else {},
        }
        options.update(kwargs)
        super().__init__(LocalModelTask, IKDataModule, args=args, run=run, **options)

    def parse_arguments(self, parser, args) -> None:
        # Our args always come from main(argv); Lightning's warning about sys.argv also holding arguments
        # (as it does under `torchik fit ...` or pytest) would be noise.
        self.config = parser.parse_object(args) if isinstance(args, dict) else parser.parse_args(args)
        # LightningCLI reads the checkpoint's hyper-parameters right after parsing, before any hook of ours.
        subcommand = self.config.get("subcommand")
        ckpt_path = self.config[subcommand].get("ckpt_path") if subcommand else None
        if ckpt_path is not None:
            check_checkpoint(str(ckpt_path))

    def after_fit(self) -> None:
        metrics = self.trainer.callback_metrics
        timing = next((c for c in self.trainer.callbacks if isinstance(c, TimingCallback)), None)
        parts = [f"{self.trainer.current_epoch} epochs"]
        parts += [f"{key} {float(metrics[key]):.3e}" for key in ("train/mse", "val/mse") if key in metrics]
        if timing is not None and timing.fit_seconds is not None:
            parts.append(f"fit {timing.fit_seconds:.2f} s")
        ckpt = self.trainer.checkpoint_callback
        if ckpt is not None and getattr(ckpt, "best_model_path", ""):
            parts.append(f"checkpoint {ckpt.best_model_path}")
        self._summary("fit", parts)

    def after_validate(self) -> None:
        metrics = self.trainer.callback_metrics
        self._summary("validate", [f"val/mse {float(metrics['val/mse']):.3e}"] if "val/mse" in metrics else [])

    def after_test(self) -> None:
        metrics = self.trainer.callback_metrics
        parts = [f"{key} {float(metrics[key]):.3e} rad² ({what})"
                 for key, what in (("test/mse", "summed over joints"), ("test/ms", "mean over joints"))
                 if key in metrics]
        self._summary("test", parts)

    def _summary(self, subcommand: str, parts: list[str]) -> None:
        name = type(self.model.model).__name__
        robot = getattr(self.datamodule, "robot_name", "")
        print(f"torchik {subcommand}: {name} on {robot}" + (": " + ", ".join(parts) if parts else ""))


def check_checkpoint(path: str) -> None:
    """Raise ``ValueError`` unless ``path`` is a readable torchik checkpoint (a weights-only Lightning file).

    Raises:
        ValueError: If the file is missing, not a file, unreadable, or not a Lightning checkpoint.
    """
    file = Path(path)
    if not file.is_file():
        raise ValueError(f"--ckpt_path {path}: no such checkpoint file")
    try:
        saved = torch.load(file, map_location="cpu", weights_only=True)
    except Exception as exc:  # noqa: BLE001 - any failure to read the file is the user's bad path
        raise ValueError(
            f"--ckpt_path {path}: not a readable checkpoint (torch.load(weights_only=True) failed: {type(exc).__name__})"
        ) from None
    if not isinstance(saved, dict) or "state_dict" not in saved:
        raise ValueError(f"--ckpt_path {path}: not a Lightning checkpoint (no state_dict)")


@contextlib.contextmanager
def quiet_framework() -> Iterator[None]:
    """Silence Lightning's info-level banners and the frameworks' deprecation warnings for one CLI run."""
    loggers = [logging.getLogger(name) for name in ("lightning.pytorch", "lightning.fabric")]
    levels = [logger.level for logger in loggers]
    with warnings.catch_warnings():
        for category in (DeprecationWarning, FutureWarning):
            warnings.filterwarnings("ignore", category=category, module=r"(lightning|torch|jsonargparse)(\.|$)")
        for logger in loggers:
            logger.setLevel(logging.WARNING)
        try:
            yield
        finally:
            for logger, level in zip(loggers, levels):
                logger.setLevel(level)
