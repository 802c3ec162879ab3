"""``torchik fit | validate | test | predict``: the LightningCLI over :class:`LocalModelTask` and
:class:`IKDataModule`.

The hyper-parameters live in YAML (``configs/<robot>/<model>.yaml``)::

    torchik fit --config configs/planar2r/rbfn.yaml
    torchik test --config configs/planar2r/rbfn.yaml --ckpt_path "$(ls lightning_logs/version_0/checkpoints/*.ckpt)"
    torchik fit --config configs/planar2r/rbfn.yaml --model.model.init_args.n_centers 30 --print_config

The model is given by class path and init args under ``model.model``. Every run logs to TensorBoard under
``lightning_logs/`` and records learning curves, a test figure and the fit time (see
:mod:`torchik.lightning.callbacks`).
"""

from __future__ import annotations

import sys
from typing import Any

from lightning.pytorch.cli import LightningCLI

from torchik.lightning.callbacks import FigureCallback, MSECurveCallback, TimingCallback
from torchik.lightning.datamodule import IKDataModule
from torchik.lightning.task import LocalModelTask

__all__ = ["TorchikCLI", "main", "SUBCOMMANDS"]

SUBCOMMANDS: tuple[str, ...] = ("fit", "validate", "test", "predict")
"""The subcommands :func:`main` runs."""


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


def main(argv: list[str]) -> int:
    """Run ``fit``, ``validate``, ``test`` or ``predict`` with the LightningCLI.

    Args:
        argv: Command-line arguments starting with the subcommand, e.g.
            ``["fit", "--config", "configs/planar2r/rbfn.yaml"]``.

    Returns:
        The exit status: 0 on success, 2 on a bad argument or value (one ``torchik: error: ...`` line on
        stderr, no traceback; jsonargparse's own errors print the usage first).
    """
    try:
        TorchikCLI(list(argv))
    except SystemExit as exc:
        if exc.code is None or isinstance(exc.code, int):
            return int(exc.code or 0)
        print(exc.code, file=sys.stderr)
        return 1
    except (ValueError, TypeError) as exc:
        # torchik raises ValueError/TypeError only for user mistakes (unknown robot, bad hyper-parameter).
        print(f"torchik: error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
