"""``CalibratedRobot``: the arm as measured, usable wherever torchik takes a :class:`~torchik.robots.Robot`."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import torch
from torch import Tensor

from torchik.calibration.chain import rpy_from_matrix
from torchik.calibration.residual import JointResidual
from torchik.robots import Robot, _read_urdf, _robot_from_urdf, parse_urdf_xml

__all__ = ["CalibratedRobot", "corrected_urdf", "load_calibration"]

FORMAT = "torchik.calibration"
VERSION = 1


def corrected_urdf(urdf_text: bytes, path: Path, origins: dict[str, np.ndarray]) -> bytes:
    """The URDF text with the ``<origin>`` of each named joint replaced (``origins``: joint name -> 4x4)."""
    from lxml import etree

    root = parse_urdf_xml(urdf_text, path)
    found = set()
    for joint in root.iter("joint"):
        name = joint.get("name")
        if name not in origins:
            continue
        found.add(name)
        m = origins[name]
        origin = joint.find("origin")
        if origin is None:
            origin = etree.SubElement(joint, "origin")
        origin.set("xyz", " ".join(repr(float(v)) for v in m[:3, 3]))
        origin.set("rpy", " ".join(repr(float(v)) for v in rpy_from_matrix(m[:3, :3])))
    missing = set(origins) - found
    if missing:
        raise ValueError(f"calibration: joints {sorted(missing)} are not in URDF file {str(path)!r}")
    return etree.tostring(root, xml_declaration=True, encoding="utf-8")


class CalibratedRobot(Robot):
    """A robot whose kinematics were identified from measured poses (:func:`torchik.calibration.calibrate`).

    Its chain is the corrected URDF (joint origins and zero offsets identified; :attr:`geometric`, the part a
    URDF can hold, :meth:`export_urdf`), and, when a residual was learned, its poses are those of the geometric
    chain at ``θ + Δq(θ)`` (:class:`~torchik.calibration.residual.JointResidual`). Every method of
    :class:`~torchik.robots.Robot` includes the residual (``fk_pose``, ``pose_and_jacobian`` with the chain rule
    through ``Δq``, gradients through autograd), and :class:`~torchik.ik.PoseIK` solves it on every backend.
    Joint limits and readings are the controller's: the nominal robot's.

    Attributes:
        residual: The learned :class:`~torchik.calibration.residual.JointResidual`, or None (geometric only).
        report: The :class:`~torchik.calibration.report.CalibrationReport` of the fit.
        parameters: The identified corrections, ``{name: value}`` in metres and radians (joint frame).
        nominal_urdf: The nominal URDF's text (the one calibrated).
        urdf_text: The corrected URDF's text.
    """

    def __init__(
        self,
        geometric: Robot,
        *,
        residual: JointResidual | None,
        nominal_urdf: bytes,
        urdf_text: bytes,
        state: dict,
        report=None,
    ) -> None:
        self.__dict__.update(geometric.__dict__)
        self._ik_solver = None
        self.orientation = None
        self._geometric = geometric
        self.residual = residual
        self.nominal_urdf = nominal_urdf
        self.urdf_text = urdf_text
        self._state = state
        self.report = report

    def __repr__(self) -> str:
        kind = "geometric + learned residual" if self.residual is not None else "geometric"
        return f"CalibratedRobot(name={self.name!r}, dof={self.dof}, {kind}, end_link={self.end_link!r})"

    # ------------------------------------------------------------------ kinematics
    @property
    def geometric(self) -> Robot:
        """The corrected chain alone, a plain :class:`~torchik.robots.Robot` (what :meth:`export_urdf` writes)."""
        return self._geometric

    @property
    def joint_map(self) -> JointResidual | None:
        return self.residual

    @property
    def parameters(self) -> dict[str, float]:
        return dict(zip(self._state["names"], self._state["values"].tolist()))

    def to(self, dtype: torch.dtype | None = None, device: torch.device | str | None = None) -> "CalibratedRobot":
        new = super().to(dtype=dtype, device=device)
        new._geometric = self._geometric.to(dtype=dtype, device=device)
        return new

    def _run(self, theta: Tensor, jacobian: bool) -> tuple[Tensor, Tensor | None]:
        if self.residual is None:
            return super()._run(theta, jacobian)
        phi = self.residual.joint_map(theta)
        pose, jac = super()._run(phi, jacobian)
        if jacobian:
            eye = torch.eye(self.dof, dtype=theta.dtype, device=theta.device)
            jac = jac @ (eye + self.residual.derivative(theta.detach()))
        return pose, jac

    def in_region(self, theta: Tensor) -> Tensor:
        """Whether readings ``[..., dof]`` lie where the calibration was measured (``[...]`` bool): the learned
        residual extrapolates elsewhere (held at its value on the measured box). All True without a residual."""
        if self.residual is None:
            return torch.ones(theta.shape[:-1], dtype=torch.bool, device=theta.device)
        return self.residual.in_region(theta)

    # ------------------------------------------------------------------ files
    def export_urdf(self, path: str | os.PathLike, *, overwrite: bool = False) -> Path:
        """Write the corrected URDF (the nominal file with the identified joint origins, zero offsets folded into
        them; visuals and everything else kept). The learned residual cannot be written into a URDF.

        Raises:
            ValueError: If ``path`` exists and ``overwrite`` is False, or its folder does not exist.
        """
        from torchik.ik.pose import check_output_path

        target = check_output_path(path, overwrite, "CalibratedRobot.export_urdf")
        tmp = target.with_name(target.name + ".tmp")
        tmp.write_bytes(self.urdf_text)
        os.replace(tmp, target)
        return target

    def save(self, path: str | os.PathLike, *, overwrite: bool = False) -> Path:
        """Write the calibration (corrected URDF, residual, identified parameters, the measurements used, the
        report's numbers) to one file, atomically; :func:`load_calibration` reads it without the nominal file.

        Raises:
            ValueError: If ``path`` exists and ``overwrite`` is False, or its folder does not exist.
        """
        from torchik.ik.pose import atomic_torch_save, check_output_path

        target = check_output_path(path, overwrite, "CalibratedRobot.save")
        residual = None
        if self.residual is not None:
            model = self.residual.model
            residual = {
                "class": type(model).__name__,
                "options": self._state["residual_options"],
                "model": {k: v.detach().cpu() if isinstance(v, Tensor) else v for k, v in model.state_dict().items()},
                "lower": self.residual.lower.cpu(), "upper": self.residual.upper.cpu(),
                "scale": self.residual.scale.cpu(),
            }
        state = {
            "format": FORMAT, "version": VERSION, "name": self.name, "label": str(self.urdf_path),
            "base_link": self.base_link, "end_link": self.end_link, "task_dim": self.task_dim,
            "nominal_urdf": self.nominal_urdf.decode("utf-8"), "urdf": self.urdf_text.decode("utf-8"),
            "residual": residual,
            "state": {k: v for k, v in self._state.items() if k != "residual_options"},
            "report": None if self.report is None else self.report.to_dict(),
        }
        atomic_torch_save(state, target, "CalibratedRobot.save")
        return target

    # ------------------------------------------------------------------ updates
    def update(self, theta: Tensor, poses: Tensor, **options) -> "CalibratedRobot":
        """Refine this calibration with new measurements (see :func:`torchik.calibration.update`)."""
        from torchik.calibration.fit import update

        return update(self, theta, poses, **options)


def _residual_from_state(state: dict, joint_types: tuple[str, ...]) -> JointResidual:
    from torchik import models

    cls = getattr(models, state["class"], None)
    if cls is None:
        raise ValueError(f"load_calibration: unknown residual model {state['class']!r}")
    model = cls(**state["options"])
    model.load_state_dict(state["model"])
    return JointResidual(model, joint_types, state["lower"], state["upper"], state["scale"])


def load_calibration(path: str | os.PathLike, *, dtype: torch.dtype = torch.float64,
                     device: torch.device | str = "cpu") -> CalibratedRobot:
    """Read a calibration written by :meth:`CalibratedRobot.save` (``torch.load(weights_only=True)``: no code runs).

    Raises:
        ValueError: If the file is missing, not a torchik calibration, or of a newer format.
    """
    from torchik.calibration.report import CalibrationReport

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
    label = Path(state["label"])
    urdf = state["urdf"].encode("utf-8")
    geometric = _robot_from_urdf(
        _read_urdf(label, urdf), label, builtin_name=None, base_link=state["base_link"], end_link=state["end_link"],
        dtype=dtype, device=torch.device(device), task_dim=state["task_dim"],
    )
    geometric.name = state["name"]
    inner = dict(state["state"])
    residual = None
    if state["residual"] is not None:
        residual = _residual_from_state(state["residual"], geometric.joint_types)
        inner["residual_options"] = state["residual"]["options"]
    report = None if state["report"] is None else CalibrationReport.from_dict(state["report"])
    return CalibratedRobot(geometric, residual=residual, nominal_urdf=state["nominal_urdf"].encode("utf-8"),
                           urdf_text=urdf, state=inner, report=report)

