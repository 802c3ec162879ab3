"""The Lightning layer: data module, task, callbacks and CLI around torchik's pure-torch local models.

Nothing below ``torchik.lightning`` imports it; ``import torchik.models`` stays free of Lightning.
"""

from torchik.lightning.callbacks import FigureCallback, MSECurveCallback, TimingCallback
from torchik.lightning.datamodule import IKDataModule
from torchik.lightning.task import LocalModelTask, build_model, model_spec

__all__ = [
    "IKDataModule",
    "LocalModelTask",
    "MSECurveCallback",
    "FigureCallback",
    "TimingCallback",
    "build_model",
    "model_spec",
]
