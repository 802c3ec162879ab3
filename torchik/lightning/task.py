"""``LocalModelTask``: a thin LightningModule around any :class:`~torchik.models.base.LocalModel`.

The model stays pure torch; the task maps Lightning's loop onto the model's own training protocol. Each
training epoch sees the whole training split as one batch and runs exactly one ``model.step`` (one K-means
iteration or SOM epoch followed by the closed-form refit; the first epoch calls ``model.start`` before it).
Training stops when the model reports convergence or at ``max_epochs``. No gradient is involved: the task
uses manual optimization, and its one "optimizer" is a parameter-free adapter whose ``step`` runs the model's
step, so that Lightning counts model steps as optimizer steps (``global_step``, ``max_steps`` and
``ModelCheckpoint``, which saves only after a step, all behave as for gradient training).

Logged: ``train/mse`` and ``val/mse`` every epoch (the study's ξ, the squared norm of the joint error vector
averaged over samples, §6.2), ``hp_metric`` (= ``val/mse``, the TensorBoard hyper-parameter metric),
``train/converged``; at test ``test/mse``, the per-joint MSE ``test/mse_joint{k}`` (k from 1) and the
selection metric ``test/ms`` (the mean of the per-joint MSE, §6.3).

Checkpoints hold only tensors and plain Python values: the model is recorded as
``{"class_path": ..., "init_args": {...}}`` and rebuilt unfitted on load, and the base class resizes its
buffers to the saved shapes, so ``torch.load(path, weights_only=True)`` and
``LocalModelTask.load_from_checkpoint(path)`` both work. Resuming ``fit`` from a checkpoint restarts the
model's training (``start`` runs again on the first epoch of every ``fit``): the quantizers' random state is
not a buffer, and the models train in seconds.
"""

from __future__ import annotations

import dataclasses
import importlib
import inspect
import warnings
from collections.abc import Mapping
from typing import Any

import lightning.pytorch as pl
import torch
from torch import Tensor

from torchik.metrics import joint_mse, selection_metric
from torchik.models.base import LocalModel

__all__ = ["LocalModelTask", "ModelStep", "model_spec", "build_model"]

_PLAIN = (bool, int, float, str, type(None))


def _is_plain(value: Any) -> bool:
    if isinstance(value, _PLAIN):
        return True
    if isinstance(value, (list, tuple)):
        return all(_is_plain(v) for v in value)
    if isinstance(value, dict):
        return all(isinstance(k, str) and _is_plain(v) for k, v in value.items())
    return False


def _as_yaml(value: Any) -> Any:
    # Tuples become lists, as in a YAML config, so the logged hparams.yaml loads with yaml.safe_load.
    if isinstance(value, (list, tuple)):
        return [_as_yaml(v) for v in value]
    if isinstance(value, dict):
        return {k: _as_yaml(v) for k, v in value.items()}
    return value


def model_spec(model: LocalModel) -> dict[str, Any]:
    """The ``{"class_path", "init_args"}`` record that rebuilds an unfitted copy of ``model``.

    Following the scikit-learn convention, every ``__init__`` argument of a local model is stored under
    its own name, so the hyper-parameters are read back from the instance: from the model itself or, for
    models that delegate them to a sub-module, from its direct children. Tuples are recorded as lists and
    dataclass records (``SOMSchedule``) as dicts of their fields (the models accept either, as from YAML).

    Raises:
        TypeError: If ``model`` is not a ``LocalModel``, or a hyper-parameter is not a plain value
            (bool, int, float, str, None, or lists/tuples/dicts of them).
        ValueError: If an ``__init__`` argument is not stored as an attribute of the same name.
    """
    if not isinstance(model, LocalModel):
        raise TypeError(f"LocalModelTask: model must be a torchik LocalModel, got {type(model).__name__}")
    cls = type(model)
    init_args: dict[str, Any] = {}
    for name, param in inspect.signature(cls.__init__).parameters.items():
        if name == "self" or param.kind in (param.VAR_POSITIONAL, param.VAR_KEYWORD):
            continue
        owner = next((m for m in (model, *model.children()) if hasattr(m, name)), None)
        if owner is None:
            raise ValueError(
                f"LocalModelTask: {cls.__name__} does not store its __init__ argument {name!r} as an attribute, "
                "so the model cannot be rebuilt from a checkpoint"
            )
        value = getattr(owner, name)
        if dataclasses.is_dataclass(value) and not isinstance(value, type):
            value = dataclasses.asdict(value)  # a record of options (the SOM schedule), rebuilt from its fields
        if not _is_plain(value):
            raise TypeError(
                f"LocalModelTask: {cls.__name__}.{name} = {value!r} is not a plain value "
                "(bool, int, float, str, None or lists of them) and cannot go into a weights-only checkpoint"
            )
        init_args[name] = _as_yaml(value)
    return {"class_path": f"{cls.__module__}.{cls.__qualname__}", "init_args": init_args}


def build_model(spec: Mapping[str, Any]) -> LocalModel:
    """Instantiate an unfitted model from a ``{"class_path", "init_args"}`` record.

    Only subclasses of ``LocalModel`` are built, so a checkpoint cannot name arbitrary callables.

    Raises:
        ValueError: If the class path does not name a ``LocalModel`` subclass.
    """
    path = spec.get("class_path")
    if not isinstance(path, str) or "." not in path:
        raise ValueError(f"LocalModelTask: model record needs a dotted class_path, got {path!r}")
    module_name, _, class_name = path.rpartition(".")
    try:
        cls = getattr(importlib.import_module(module_name), class_name)
    except (ImportError, AttributeError) as exc:
        raise ValueError(f"LocalModelTask: cannot import model class {path!r}: {exc}") from None
    if not (isinstance(cls, type) and issubclass(cls, LocalModel)):
        raise ValueError(f"LocalModelTask: {path!r} is not a torchik LocalModel subclass")
    return cls(**dict(spec.get("init_args") or {}))


class ModelStep(torch.optim.Optimizer):
    """The optimizer interface over one local-model training step.

    It holds no parameters; ``step(closure)`` runs the closure (which performs ``model.step``) and returns
    its result, the model's convergence flag.
    """

    def __init__(self) -> None:
        super().__init__([{"params": []}], {})

    def step(self, closure):  # type: ignore[override]
        return closure()


class LocalModelTask(pl.LightningModule):
    """Train, validate, test and run a local model under Lightning.

    Args:
        model: The local model (RBFN, LMN, LLM, KSOM, LWR or CP), typically unfitted. From YAML it is given
            as ``class_path`` and ``init_args``; a checkpoint passes the same record as a mapping.

    Raises:
        TypeError: If ``model`` is neither a ``LocalModel`` nor a ``{"class_path", "init_args"}`` mapping.

    Example:
        >>> from torchik.models.rbfn import RBFN
        >>> task = LocalModelTask(RBFN(25, seed=0))
        >>> trainer = pl.Trainer(max_epochs=100, logger=False)
        >>> trainer.fit(task, datamodule=IKDataModule("planar2r"))  # doctest: +SKIP
    """

    def __init__(self, model: LocalModel) -> None:
        super().__init__()
        if isinstance(model, Mapping):
            model = build_model(model)
        spec = model_spec(model)
        self.model = model
        self.automatic_optimization = False
        self._started = False
        # An explicit dict keeps the module object itself out of the checkpoint's hyper-parameters.
        self.save_hyperparameters({"model": spec})

    def on_load_checkpoint(self, checkpoint: dict[str, Any]) -> None:
        # The callbacks' states (checkpoint folder, learning curves) belong to the training run. Evaluation
        # runs log to a folder of their own, so restoring them would only make ModelCheckpoint warn that
        # its dirpath changed; resuming fit keeps them.
        if self._trainer is not None and self.trainer.state.fn != "fit":
            checkpoint.pop("callbacks", None)

    # ------------------------------------------------------------------ inference
    def forward(self, x: Tensor) -> Tensor:
        """Predict joint angles. Shape ``[..., m] -> [..., n]``."""
        return self.model(x)

    def configure_optimizers(self) -> ModelStep:
        return ModelStep()

    # ------------------------------------------------------------------ training: one model step per epoch
    def on_train_start(self) -> None:
        self._started = False
        max_epochs = self.trainer.max_epochs
        if max_epochs is not None and max_epochs >= 0 and max_epochs < self.model.max_steps:
            warnings.warn(
                f"LocalModelTask: trainer max_epochs={max_epochs} is below {type(self.model).__name__}.max_steps="
                f"{self.model.max_steps}: training may stop before the model converges (for the SOM models, "
                "before their learning-rate and neighbourhood schedule ends)",
                UserWarning,
                stacklevel=2,
            )

    def training_step(self, batch: tuple[Tensor, Tensor], batch_idx: int) -> None:
        x, theta = batch
        if not self._started:
            self.model.start(x, theta)
            self._started = True
        converged = bool(self.optimizers().step(closure=lambda: self.model.step(x, theta)))
        with torch.no_grad():
            err = joint_mse(self.model(x), theta)
        n = x.shape[0]
        self.log("train/mse", err.sum(), on_step=False, on_epoch=True, batch_size=n)
        self.log("train/converged", float(converged), on_step=False, on_epoch=True, batch_size=n)
        if converged:
            self.trainer.should_stop = True

    # ------------------------------------------------------------------ evaluation
    def validation_step(self, batch: tuple[Tensor, Tensor], batch_idx: int) -> None:
        if self.trainer.sanity_checking and not self.model.is_fitted:
            return
        x, theta = batch
        mse = joint_mse(self.model(x), theta).sum()
        self.log("val/mse", mse, on_step=False, on_epoch=True, batch_size=x.shape[0], prog_bar=True)
        self.log("hp_metric", mse, on_step=False, on_epoch=True, batch_size=x.shape[0])

    def test_step(self, batch: tuple[Tensor, Tensor], batch_idx: int) -> dict[str, Tensor]:
        x, theta = batch
        pred = self.model(x)
        per_joint = joint_mse(pred, theta)
        n = x.shape[0]
        self.log("test/mse", per_joint.sum(), batch_size=n)
        self.log("test/ms", selection_metric(per_joint), batch_size=n)
        for k, value in enumerate(per_joint, start=1):
            self.log(f"test/mse_joint{k}", value, batch_size=n)
        return {"x": x, "theta": theta, "pred": pred}

    def predict_step(self, batch: Tensor | tuple[Tensor, ...], batch_idx: int, dataloader_idx: int = 0) -> Tensor:
        """Joint angles ``[B, n]`` for the positions of a batch (``x`` or ``(x, theta)``)."""
        x = batch[0] if isinstance(batch, (tuple, list)) else batch
        return self.model(x)
