"""The Lightning layer: data module, task, callbacks and the LightningCLI around torchik's pure-torch local models.

Nothing below ``torchik.lightning`` imports it; ``import torchik.models`` stays free of Lightning. The names
below are loaded on first use (PEP 562), so that ``import torchik.lightning`` does not import Lightning.
"""

from __future__ import annotations

import importlib

_WHERE = {
    "FigureCallback": "callbacks",
    "MSECurveCallback": "callbacks",
    "TimingCallback": "callbacks",
    "IKDataModule": "datamodule",
    "LocalModelTask": "task",
    "build_model": "task",
    "model_spec": "task",
}

__all__ = [
    "IKDataModule",
    "LocalModelTask",
    "MSECurveCallback",
    "FigureCallback",
    "TimingCallback",
    "build_model",
    "model_spec",
]


def __getattr__(name: str):
    if name in _WHERE:
        return getattr(importlib.import_module(f"torchik.lightning.{_WHERE[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted([*globals(), *__all__])
