"""Small callbacks around :class:`~torchik.lightning.task.LocalModelTask`: error curves, figures, timing.

Each does one thing and keeps only plain values as state, so checkpoints stay loadable with
``weights_only=True``. matplotlib is imported only when a figure is drawn, and pyplot never (figures render through Agg).
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import lightning.pytorch as pl
import torch
from torch import Tensor

from torchik._io import atomic_write

__all__ = ["MSECurveCallback", "FigureCallback", "TimingCallback"]


class MSECurveCallback(pl.Callback):
    """Record the per-epoch learning curves ``train/mse`` and ``val/mse`` as lists of floats.

    Attributes:
        curves: ``{"train/mse": [...], "val/mse": [...]}``, one value per epoch that logged it.
    """

    keys = ("train/mse", "val/mse")

    def __init__(self) -> None:
        self.curves: dict[str, list[float]] = {k: [] for k in self.keys}

    def on_fit_start(self, trainer: pl.Trainer, pl_module: pl.LightningModule) -> None:
        self.curves = {k: [] for k in self.keys}

    def _record(self, trainer: pl.Trainer, key: str) -> None:
        value = trainer.callback_metrics.get(key)
        if value is not None:
            self.curves[key].append(float(value))

    def on_train_epoch_end(self, trainer: pl.Trainer, pl_module: pl.LightningModule) -> None:
        self._record(trainer, "train/mse")

    def on_validation_epoch_end(self, trainer: pl.Trainer, pl_module: pl.LightningModule) -> None:
        if not trainer.sanity_checking and trainer.state.fn == "fit":
            self._record(trainer, "val/mse")

    def state_dict(self) -> dict[str, Any]:
        return {"curves": {k: list(v) for k, v in self.curves.items()}}

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        self.curves = {k: list(v) for k, v in state_dict["curves"].items()}


class TimingCallback(pl.Callback):
    """Measure the wall-clock time of ``fit`` and log it as ``time/fit_s``.

    Attributes:
        fit_seconds: Duration of the last ``fit`` in seconds (None before one ends).
    """

    def __init__(self) -> None:
        self.fit_seconds: float | None = None
        self._t0 = 0.0

    def on_fit_start(self, trainer: pl.Trainer, pl_module: pl.LightningModule) -> None:
        self._t0 = time.perf_counter()

    def on_fit_end(self, trainer: pl.Trainer, pl_module: pl.LightningModule) -> None:
        self.fit_seconds = time.perf_counter() - self._t0
        for logger in trainer.loggers:
            logger.log_metrics({"time/fit_s": self.fit_seconds}, step=trainer.global_step)
            logger.save()


class FigureCallback(pl.Callback):
    """At the end of ``test``, draw the desired versus estimated joint angles of the test split.

    One scatter panel per joint (estimate against target, with the identity line). The figure goes to
    TensorBoard (``add_figure``) when the logger is a TensorBoard logger, otherwise to a PNG file in the
    trainer's log directory.

    Args:
        tag: Name of the figure in TensorBoard and stem of the PNG file.
    """

    def __init__(self, tag: str = "test/desired_vs_estimated") -> None:
        self.tag = tag
        self._outputs: list[tuple[Tensor, Tensor]] = []
        self.path: Path | None = None

    def on_test_start(self, trainer: pl.Trainer, pl_module: pl.LightningModule) -> None:
        self._outputs = []

    def on_test_batch_end(
        self, trainer: pl.Trainer, pl_module: pl.LightningModule, outputs: Any, batch: Any, batch_idx: int,
        dataloader_idx: int = 0,
    ) -> None:
        if isinstance(outputs, dict) and "pred" in outputs:
            self._outputs.append((outputs["theta"].detach().cpu(), outputs["pred"].detach().cpu()))

    def on_test_end(self, trainer: pl.Trainer, pl_module: pl.LightningModule) -> None:
        if not self._outputs or not trainer.is_global_zero:
            return
        theta = torch.cat([t for t, _ in self._outputs]).double().numpy()
        pred = torch.cat([p for _, p in self._outputs]).double().numpy()
        self._outputs = []
        figure = _scatter_figure(theta, pred)
        step = trainer.global_step
        logged = False
        for logger in trainer.loggers:
            add_figure = getattr(getattr(logger, "experiment", None), "add_figure", None)
            if callable(add_figure):
                add_figure(self.tag, figure, global_step=step, close=False)
                logger.experiment.flush()
                logged = True
        if not logged and trainer.log_dir is not None:
            self.path = Path(trainer.log_dir) / (self.tag.replace("/", "_") + ".png")
            self.path.parent.mkdir(parents=True, exist_ok=True)
            atomic_write(self.path, lambda f: figure.savefig(f, format="png", dpi=100))


def _scatter_figure(theta, pred):
    # A bare Figure renders through Agg without touching pyplot's global backend or figure registry.
    from matplotlib.figure import Figure

    n = theta.shape[1]
    cols = min(n, 3)
    rows = -(-n // cols)
    fig = Figure(figsize=(3.2 * cols, 3.0 * rows))
    axes = fig.subplots(rows, cols, squeeze=False)
    for k, ax in enumerate(axes.flat):
        if k >= n:
            ax.set_visible(False)
            continue
        lo, hi = float(min(theta[:, k].min(), pred[:, k].min())), float(max(theta[:, k].max(), pred[:, k].max()))
        ax.plot([lo, hi], [lo, hi], color="0.6", lw=1)
        ax.scatter(theta[:, k], pred[:, k], s=4)
        ax.set_xlabel(f"desired θ{k + 1} (rad)")
        ax.set_ylabel(f"estimated θ{k + 1} (rad)")
    fig.tight_layout()
    return fig
