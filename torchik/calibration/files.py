"""The format of a calibration file (:meth:`torchik.calibration.CalibratedRobot.save`).

A calibration file is one ``torch.save`` dictionary of plain types and tensors (``torch.load(weights_only=True)``
reads it: no code runs): ``format`` (:data:`FORMAT`), ``version`` (:data:`VERSION`), the robot's name, label, base
and end links and task dimension, the nominal and the corrected URDF's text, the nominal chain
(:func:`torchik.ik.files.chain_description` of the nominal URDF), the learned residual (:func:`residual_state`) or
None, the fit's state (parameters, identifiable subspace, the measurements fitted on), the report's numbers, and
``digest``: the SHA-256 of everything else (:func:`digest`).

:func:`read_state` checks the format, the version, every field's presence and type (one ``ValueError`` naming all
that are missing or malformed) and the digest; :func:`torchik.calibration.load_calibration` then checks that the
nominal URDF is the chain recorded, that the corrected URDF reproduces the identified parameters, and that the
loaded robot reproduces the stored errors on the stored measurements.

Versions: 2 (written and read) adds the nominal chain and the digest. Version 1 files (no integrity check) are
refused; their measurements remain readable with ``torch.load(path, weights_only=True)["state"]`` for a new
:func:`~torchik.calibration.calibrate`.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

import torch
from torch import Tensor

from torchik.calibration.residual import JointResidual

__all__ = ["FORMAT", "VERSION", "digest", "read_state", "residual_from_state", "residual_state"]

FORMAT = "torchik.calibration"
VERSION = 2

#: The top-level fields of a version-2 file besides ``format`` and ``version``, with their types.
FIELDS = {
    "name": str, "label": str, "base_link": (str, type(None)), "end_link": str, "task_dim": int,
    "nominal_urdf": str, "urdf": str, "nominal_chain": dict, "residual": (dict, type(None)), "state": dict,
    "report": (dict, type(None)), "digest": str,
}
#: The fields of ``state`` (the fit's state), with their types.
STATE_FIELDS = {
    "names": list, "units": list, "values": Tensor, "p": Tensor, "identifiability": Tensor, "basis": Tensor,
    "weight": float, "full": bool, "seed": int, "theta": Tensor, "poses": Tensor, "residual_info": dict,
}
#: The fields of ``residual``, with their types.
RESIDUAL_FIELDS = {"class": str, "options": dict, "model": dict, "lower": Tensor, "upper": Tensor, "scale": Tensor}
#: The fields of ``nominal_chain``, with their types.
CHAIN_FIELDS = {"joint_names": list, "joint_types": list, "origins": Tensor, "steps": Tensor, "axes": Tensor,
                "limits": Tensor}


def _feed(h, value) -> None:
    if isinstance(value, dict):
        h.update(b"{%d" % len(value))
        for key in sorted(value, key=str):
            _feed(h, key)
            _feed(h, value[key])
        h.update(b"}")
    elif isinstance(value, (list, tuple)):
        h.update(b"[%d" % len(value))
        for v in value:
            _feed(h, v)
        h.update(b"]")
    elif isinstance(value, Tensor):
        t = value.detach().cpu().contiguous()
        h.update(f"T{t.dtype}{tuple(t.shape)}".encode())
        h.update(t.reshape(-1).view(torch.uint8).numpy().tobytes() if t.numel() else b"")
    elif isinstance(value, str):
        data = value.encode("utf-8", "surrogatepass")
        h.update(b"s%d:" % len(data) + data)
    elif value is None or isinstance(value, (bool, int, float)):
        h.update(f"{type(value).__name__}:{value!r};".encode())
    else:
        raise ValueError(f"a calibration file holds only dicts, lists, tensors, str, numbers and None, "
                         f"not {type(value).__name__}")


def digest(state: dict) -> str:
    """SHA-256 of a file's dictionary without its ``digest`` field: every key, string, number, and every tensor's
    dtype, shape and bytes, nested dictionaries in key order."""
    h = hashlib.sha256()
    _feed(h, {k: v for k, v in state.items() if k != "digest"})
    return h.hexdigest()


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


def residual_from_state(state: dict, joint_types: tuple[str, ...], where: str) -> JointResidual:
    """The :class:`JointResidual` of :func:`residual_state`'s dictionary.

    Raises:
        ValueError: If the model class is unknown or its options or state do not build it.
    """
    from torchik import models

    cls = getattr(models, state["class"], None)
    if not (isinstance(cls, type) and issubclass(cls, models.LMN)):
        raise ValueError(f"load_calibration: {where!r} names an unknown residual model {state['class']!r}")
    try:
        model = cls(**state["options"])
        model.load_state_dict(state["model"])
        return JointResidual(model, joint_types, state["lower"], state["upper"], state["scale"])
    except (TypeError, ValueError, RuntimeError, KeyError) as err:
        raise ValueError(f"load_calibration: {where!r} is corrupted: its residual model does not load: {err}") from None


def _malformed(state: dict, fields: dict, prefix: str) -> list[str]:
    bad = []
    for key, kind in fields.items():
        value = state.get(key)
        if kind is float:
            kind = (int, float)
        ok = key in state and isinstance(value, kind) and not (isinstance(value, bool) and kind is not bool)
        if not ok:
            what = "missing" if key not in state else f"a {type(value).__name__}"
            bad.append(f"{prefix}{key} ({what})")
    return bad


def read_state(path: str | os.PathLike) -> dict:
    """The dictionary of a calibration file, its format, version, fields and digest checked.

    Raises:
        ValueError: If the file is missing, not a torchik calibration, of another version, has missing or malformed
            fields (one message naming them all), or its digest does not match its contents.
    """
    where = os.fspath(path)
    if not Path(where).is_file():
        raise ValueError(f"load_calibration: no such file {where!r}")
    try:
        state = torch.load(where, map_location="cpu", weights_only=True)
    except Exception as err:  # not a torch file, a pickle that needs code, a truncated or corrupted archive
        raise ValueError(f"load_calibration: {where!r} is not a readable torchik calibration file: {err}") from None
    if not isinstance(state, dict) or state.get("format") != FORMAT:
        raise ValueError(f"load_calibration: {where!r} is not a torchik calibration file (written by CalibratedRobot.save)")
    version = state.get("version")
    if isinstance(version, bool) or not isinstance(version, int):
        raise ValueError(f"load_calibration: {where!r} is corrupted: its format version is {version!r}, not an int")
    if version > VERSION:
        raise ValueError(
            f"load_calibration: {where!r} has format version {version}, newer than this torchik reads "
            f"({VERSION}); upgrade torchik"
        )
    if version < VERSION:
        raise ValueError(
            f"load_calibration: {where!r} has format version {version}, which holds no integrity check; this torchik "
            f"reads version {VERSION}. Calibrate again: the measurements it was fitted on are "
            "torch.load(path, weights_only=True)['state']['theta'] and ['poses']"
        )
    bad = _malformed(state, FIELDS, "")
    for key, fields in (("state", STATE_FIELDS), ("residual", RESIDUAL_FIELDS), ("nominal_chain", CHAIN_FIELDS)):
        if isinstance(state.get(key), dict):
            bad += _malformed(state[key], fields, f"{key}.")
    if bad:
        raise ValueError(f"load_calibration: {where!r} is corrupted: fields {', '.join(bad)} are missing or malformed")
    try:
        actual = digest(state)
    except ValueError as err:
        raise ValueError(f"load_calibration: {where!r} is corrupted: {err}") from None
    if actual != state["digest"]:
        raise ValueError(
            f"load_calibration: {where!r} is corrupted or was edited: its SHA-256 digest does not match its contents "
            "(URDF texts, parameters, residual, stored measurements, report)"
        )
    return state
