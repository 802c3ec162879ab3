"""The format of a calibration file (:meth:`torchik.calibration.CalibratedRobot.save`).

A calibration file is one ``torch.save`` dictionary of plain types and tensors (``torch.load(weights_only=True)``
reads it: no code runs): ``format`` (:data:`FORMAT`), ``version`` (:data:`VERSION`), the robot's name, label, base
and end links and task dimension, the nominal and the corrected URDF's text, the learned residual
(:func:`residual_state`) or None, the fit's state (parameters, identifiable subspace, the measurements fitted on)
and the report's numbers.
"""

from __future__ import annotations

import os
from pathlib import Path

import torch
from torch import Tensor

from torchik.calibration.residual import JointResidual

__all__ = ["FORMAT", "VERSION", "read_state", "residual_from_state", "residual_state"]

FORMAT = "torchik.calibration"
VERSION = 1


def residual_state(residual: JointResidual, options: dict) -> dict:
    """The learned residual as plain types and CPU tensors: its model's class, constructor ``options`` and state
    dict, and the measured box and output scale."""
    model = residual.model
    return {
        "class": type(model).__name__,
        "options": options,
        "model": {k: v.detach().cpu() if isinstance(v, Tensor) else v for k, v in model.state_dict().items()},
        "lower": residual.lower.cpu(), "upper": residual.upper.cpu(),
        "scale": residual.scale.cpu(),
    }


def residual_from_state(state: dict, joint_types: tuple[str, ...]) -> JointResidual:
    """The :class:`JointResidual` of :func:`residual_state`'s dictionary."""
    from torchik import models

    cls = getattr(models, state["class"], None)
    if cls is None:
        raise ValueError(f"load_calibration: unknown residual model {state['class']!r}")
    model = cls(**state["options"])
    model.load_state_dict(state["model"])
    return JointResidual(model, joint_types, state["lower"], state["upper"], state["scale"])


def read_state(path: str | os.PathLike) -> dict:
    """The dictionary of a calibration file, its format and version checked.

    Raises:
        ValueError: If the file is missing, not a torchik calibration, or of a newer format.
    """
    where = os.fspath(path)
    if not Path(where).is_file():
        raise ValueError(f"load_calibration: no such file {where!r}")
    try:
        state = torch.load(where, map_location="cpu", weights_only=True)
    except Exception as err:
        raise ValueError(f"load_calibration: {where!r} is not a torchik calibration file: {err}") from None
    if not isinstance(state, dict) or state.get("format") != FORMAT:
        raise ValueError(f"load_calibration: {where!r} is not a torchik calibration file (written by CalibratedRobot.save)")
    if state.get("version", 0) > VERSION:
        raise ValueError(
            f"load_calibration: {where!r} has format version {state['version']}, newer than this torchik reads "
            f"({VERSION}); upgrade torchik"
        )
    return state
