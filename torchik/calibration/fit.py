"""``calibrate`` and ``update``: identification of the arm as it is from measured joint readings and poses, and the
:class:`CalibratedRobot` they return.

The geometric identification (the corrections of every joint origin and zero offset) is
:mod:`torchik.calibration.identify`; the learned residual on top of it, :mod:`torchik.calibration.residual_fit`;
the file format, :mod:`torchik.calibration.files`.
"""

from __future__ import annotations

import math
import os
import time
import warnings
from pathlib import Path

import numpy as np
import torch
from torch import Tensor

from torchik._io import check_output_path, write_bytes, write_torch
from torchik.calibration.chain import ChainModel
from torchik.calibration.files import FORMAT, VERSION, digest, read_state, residual_from_state, residual_state
from torchik.calibration.identify import fit_geometric, Problem, structure
from torchik.calibration.report import CalibrationReport
from torchik.calibration.residual import JointResidual
from torchik.calibration.residual_fit import fit_residual, JointFit
from torchik.geometry import RIGID_TOL, is_rigid, rotation_log
from torchik.models.base import LocalModel
from torchik.robots import Robot, robot_from_urdf_text
from torchik.robots.urdf import set_joint_origins

__all__ = ["CalibratedRobot", "PLAUSIBLE_POSITION", "PLAUSIBLE_ROTATION", "calibrate", "load_calibration", "update"]

PLAUSIBLE_POSITION = 1e-3
"""Median position residual (m) after identification above which the poses cannot come from the arm calibrated."""
PLAUSIBLE_ROTATION = math.radians(1.0)
"""Median rotation residual (rad) after identification above which the poses cannot come from the arm."""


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

        Written atomically (a temporary file beside ``path``, then renamed over it): a reader sees the old file or
        the new one, never a part of one.

        Raises:
            ValueError: If ``path`` exists and ``overwrite`` is False, its folder does not exist, or the file cannot
                be written.
        """
        owner = "CalibratedRobot.export_urdf"
        return write_bytes(check_output_path(path, overwrite, owner), self.urdf_text, owner=owner)

    def save(self, path: str | os.PathLike, *, overwrite: bool = False) -> Path:
        """Write the calibration (corrected URDF, residual, identified parameters, the measurements used, the
        report's numbers) to one file, atomically; :func:`load_calibration` reads it without the nominal file.

        Raises:
            ValueError: If ``path`` exists and ``overwrite`` is False, its folder does not exist, or the file cannot
                be written.
        """
        from torchik.ik.files import chain_description

        owner = "CalibratedRobot.save"
        target = check_output_path(path, overwrite, owner)
        residual = None if self.residual is None else residual_state(self.residual, self._state["residual_options"])
        nominal = robot_from_urdf_text(self.nominal_urdf, self.urdf_path, base_link=self.base_link,
                                       end_link=self.end_link, task_dim=self.task_dim)
        state = {
            "format": FORMAT, "version": VERSION, "name": self.name, "label": str(self.urdf_path),
            "base_link": self.base_link, "end_link": self.end_link, "task_dim": self.task_dim,
            "nominal_urdf": self.nominal_urdf.decode("utf-8"), "urdf": self.urdf_text.decode("utf-8"),
            "nominal_chain": chain_description(nominal),
            "residual": residual,
            "state": {k: v for k, v in self._state.items() if k != "residual_options"},
            "report": None if self.report is None else self.report.to_dict(),
        }
        state = _compact(state)
        state["digest"] = digest(state)
        return write_torch(target, state, owner=owner)

    # ------------------------------------------------------------------ updates
    def update(self, theta: Tensor, poses: Tensor, **options) -> "CalibratedRobot":
        """Refine this calibration with new measurements (see :func:`torchik.calibration.update`)."""
        return update(self, theta, poses, **options)


def _compact(value):
    """``value`` with every tensor a contiguous CPU copy of its own (``torch.save`` writes a view's whole storage)."""
    if isinstance(value, dict):
        return {k: _compact(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return type(value)(_compact(v) for v in value)
    if isinstance(value, Tensor):
        return value.detach().cpu().contiguous().clone()
    return value


def load_calibration(path: str | os.PathLike, *, dtype: torch.dtype = torch.float64,
                     device: torch.device | str = "cpu") -> CalibratedRobot:
    """Read a calibration written by :meth:`CalibratedRobot.save` (``torch.load(weights_only=True)``: no code runs).

    Every part is checked (:mod:`torchik.calibration.files`): the format, version, fields and digest; that the nominal
    URDF is the chain recorded; that the corrected URDF reproduces the identified parameters; and that the loaded
    robot reproduces the stored errors on the stored measurements. A file loads as it was saved or not at all.

    Raises:
        ValueError: If the file is missing, not a torchik calibration, of another format version, corrupted or
            edited (the message says what does not match).
    """
    where = os.fspath(path)
    state = read_state(where)
    label = Path(state["label"])
    inner = dict(state["state"])
    try:
        nominal_text, urdf = state["nominal_urdf"].encode("utf-8"), state["urdf"].encode("utf-8")
        nominal = robot_from_urdf_text(nominal_text, label, base_link=state["base_link"], end_link=state["end_link"],
                                       task_dim=state["task_dim"])
        geometric = robot_from_urdf_text(urdf, label, base_link=state["base_link"], end_link=state["end_link"],
                                         task_dim=state["task_dim"])
    except (ValueError, TypeError, UnicodeError) as err:
        raise ValueError(f"load_calibration: {where!r} is corrupted: its URDF text does not load: {err}") from None
    _check_loaded(where, state, nominal, geometric, inner)
    geometric.name = nominal.name = state["name"]
    residual = None
    if state["residual"] is not None:
        residual = residual_from_state(state["residual"], geometric.joint_types, where)
        inner["residual_options"] = state["residual"]["options"]
    try:
        report = None if state["report"] is None else CalibrationReport.from_dict(state["report"])
    except (TypeError, KeyError, AttributeError) as err:
        raise ValueError(f"load_calibration: {where!r} is corrupted: its report does not load: {err}") from None
    out = CalibratedRobot(geometric, residual=residual, nominal_urdf=nominal_text, urdf_text=urdf, state=inner,
                          report=report)
    if report is not None and "train/calibrated" in report.errors:
        pos, rot = _errors(out, inner["theta"], inner["poses"], inner["full"])
        kept_pos, kept_rot = (np.asarray(a) for a in report.errors["train/calibrated"])
        same = pos.shape == kept_pos.shape and np.allclose(pos, kept_pos, rtol=1e-6, atol=1e-12)
        same = same and (not inner["full"] or np.allclose(rot, kept_rot, rtol=1e-6, atol=1e-12))
        if not same:
            raise ValueError(f"load_calibration: {where!r} is corrupted or was edited: the loaded robot does not "
                             "reproduce the errors it recorded on its stored measurements")
    if dtype != torch.float64 or torch.device(device) != torch.device("cpu"):
        out = CalibratedRobot(geometric.to(dtype=dtype, device=device), residual=residual, nominal_urdf=nominal_text,
                              urdf_text=urdf, state=inner, report=report)
    return out


def _check_loaded(where: str, state: dict, nominal: Robot, geometric: Robot, inner: dict) -> None:
    """The nominal chain, the corrected URDF and the fit's state of a file agree with one another."""
    from torchik.ik.files import chain_difference

    try:
        diff = chain_difference(state["nominal_chain"], nominal)
    except (KeyError, TypeError, RuntimeError) as err:
        diff = f"its nominal chain record is malformed ({err})"
    if diff is not None:
        raise ValueError(f"load_calibration: {where!r} is corrupted or was edited: its nominal URDF is not the chain "
                         f"it records ({diff})")
    if geometric.joint_names != nominal.joint_names or geometric.joint_types != nominal.joint_types:
        raise ValueError(f"load_calibration: {where!r} is corrupted or was edited: its corrected URDF has joints "
                         f"{geometric.joint_names}, its nominal URDF {nominal.joint_names}")
    model = ChainModel(nominal)
    n, dof = inner["theta"].shape[0] if inner["theta"].ndim == 2 else -1, nominal.dof
    shapes = {
        "p": (inner["p"], (model.n_params,)), "values": (inner["values"], (model.n_params,)),
        "identifiability": (inner["identifiability"], (model.n_params,)), "theta": (inner["theta"], (n, dof)),
        "poses": (inner["poses"], (n, 4, 4)),
    }
    wrong = [k for k, (t, shape) in shapes.items() if tuple(t.shape) != shape or t.dtype != torch.float64]
    basis = inner["basis"]
    if basis.ndim != 2 or basis.shape[0] != model.n_params or basis.dtype != torch.float64:
        wrong.append("basis")
    if len(inner["names"]) != model.n_params:
        wrong.append("names")
    if wrong or n < 1:
        raise ValueError(f"load_calibration: {where!r} is corrupted: fields {wrong or ['theta']} of its state do not "
                         f"fit its nominal chain ({model.n_params} parameters, {dof} joints)")
    if not all(bool(torch.isfinite(t).all()) for t, _ in shapes.values()):
        raise ValueError(f"load_calibration: {where!r} is corrupted: its state holds NaN or inf")
    th = inner["theta"][:64]
    gap = float((geometric.fk_pose(th) - model.forward(th, inner["p"][None])[0])[:, :3].abs().max())
    if not gap <= 1e-9 * max(1.0, float(nominal.reach)):
        raise ValueError(f"load_calibration: {where!r} is corrupted or was edited: its corrected URDF does not "
                         f"reproduce the identified parameters (poses differ by {gap:.3g} m)")


# ---------------------------------------------------------------------------------------------------- validation
def _check_robot(robot: object, owner: str) -> tuple[Robot, bytes]:
    if not isinstance(robot, Robot):
        raise TypeError(f"{owner}: robot must be a torchik Robot (load_robot), got {type(robot).__name__}")
    if isinstance(robot, CalibratedRobot):
        return robot.geometric, robot.urdf_text
    try:
        text = robot.urdf_path.read_bytes()
    except OSError as err:
        raise ValueError(f"{owner}: cannot read the robot's URDF file {str(robot.urdf_path)!r}: {err}") from None
    return robot, text


def _check_data(robot: Robot, theta: object, poses: object, owner: str) -> tuple[Tensor, Tensor, bool]:
    """Float64 CPU ``theta [N, dof]`` and poses ``[N, 4, 4]`` (positions embedded), and whether rotations count."""
    for name, value in (("theta", theta), ("poses", poses)):
        if not isinstance(value, Tensor):
            raise TypeError(f"{owner}: {name} must be a torch.Tensor, got {type(value).__name__}")
        if not value.is_floating_point():
            raise TypeError(f"{owner}: {name} must be a floating-point tensor, got {value.dtype}")
        if value.device.type == "meta":
            raise ValueError(f"{owner}: {name} is on the 'meta' device, which holds shapes but no values; pass the "
                             "measured values (a CPU or CUDA tensor)")
    try:
        theta = theta.detach().to(dtype=torch.float64, device="cpu")
        poses = poses.detach().to(dtype=torch.float64, device="cpu")
    except (RuntimeError, NotImplementedError) as err:
        raise ValueError(f"{owner}: theta and poses must be readable on the CPU (calibration runs there): "
                         f"{' '.join(str(err).split())}") from None
    if theta.ndim != 2 or theta.shape[1] != robot.dof:
        raise ValueError(f"{owner}: theta must have shape [N, {robot.dof}] (joint readings), got {tuple(theta.shape)}")
    full = poses.ndim == 3 and poses.shape[1:] == (4, 4)
    if not full and not (poses.ndim == 2 and poses.shape[1] == 3):
        raise ValueError(
            f"{owner}: poses must have shape [N, 4, 4] (measured end poses) or [N, 3] (measured positions), "
            f"got {tuple(poses.shape)}"
        )
    if poses.shape[0] != theta.shape[0]:
        raise ValueError(
            f"{owner}: theta has {theta.shape[0]} samples but poses has {poses.shape[0]}; one pose per reading"
        )
    if theta.shape[0] == 0:
        raise ValueError(f"{owner}: theta and poses hold no samples (0 rows); pass at least one measurement")
    for name, value in (("theta", theta), ("poses", poses)):
        bad = ~torch.isfinite(value.reshape(value.shape[0], -1)).all(-1)
        if bool(bad.any()):
            rows = torch.nonzero(bad)[:5, 0].tolist()
            raise ValueError(f"{owner}: {name} contains NaN or inf (samples {rows}...); remove those samples")
    _check_scale(robot, poses[:, :3, 3] if full else poses, owner)
    if full:
        bad = ~is_rigid(poses)
        if bool(bad.any()):
            rows = torch.nonzero(bad)[:5, 0].tolist()
            raise ValueError(
                f"{owner}: poses must be rigid transforms (orthonormal rotation with det +1, last row 0 0 0 1 within "
                f"{RIGID_TOL:g}); {int(bad.sum())} are not (samples {rows}...). Repair rounding with "
                "torchik.geometry.orthonormalize, or pass positions [N, 3] if the orientation was not measured"
            )
    lo, hi = robot.joint_limits.to(dtype=torch.float64, device="cpu").unbind(-1)
    limited = torch.tensor([t != "continuous" for t in robot.joint_types])
    slack = 1e-9 * (1.0 + torch.maximum(lo.abs(), hi.abs()))
    outside = ((theta < lo - slack) | (theta > hi + slack)) & limited
    if bool(outside.any()):
        i, j = (int(v) for v in torch.nonzero(outside)[0])
        raise ValueError(
            f"{owner}: {int(outside.any(-1).sum())} joint readings lie outside the joint limits, e.g. sample {i} "
            f"joint {robot.joint_names[j]!r} = {float(theta[i, j]):.6g} not in [{float(lo[j]):.6g}, "
            f"{float(hi[j]):.6g}]; readings must be the controller's, within the URDF's limits"
        )
    if not full:
        poses = _embed(poses)
    return theta, poses, full


def _check_scale(robot: Robot, positions: Tensor, owner: str) -> None:
    """Refuse positions ``[N, 3]`` farther from the base than the arm reaches (1.5 times the sum of its link
    lengths, plus 0.1 m for a tool), naming the unit they look like: the first of centimetres and millimetres that
    brings all within reach and their median above a fifth of the reach."""
    reach = float(robot.reach)
    limit = 1.5 * reach + 0.1
    dist = positions.norm(dim=-1)
    far = dist > limit
    if not bool(far.any()):
        return
    top, median = float(dist.max()), float(dist.median())
    for unit, scale in (("centimetres", 1e2), ("millimetres", 1e3)):
        if top / scale <= limit and median / scale >= 0.2 * reach:
            hint = f"they look like {unit} (divided by {scale:g} they lie within reach); convert them to metres"
            break
    else:
        hint = "measurements must be metres in the robot's base frame"
    raise ValueError(
        f"{owner}: {int(far.sum())} of {positions.shape[0]} measured positions lie farther from the base than the "
        f"arm {robot.name!r} can reach ({limit:.3g} m: 1.5 x its {reach:.3g} m of links + 0.1 m; up to {top:.4g} "
        f"found, median {median:.4g}): {hint}"
    )


def _embed(positions: Tensor) -> Tensor:
    out = torch.eye(4, dtype=positions.dtype).repeat(positions.shape[0], 1, 1)
    out[:, :3, 3] = positions
    return out


def _errors(robot: Robot, theta: Tensor, poses: Tensor, full: bool) -> tuple[np.ndarray, np.ndarray]:
    """Per-sample position (m) and rotation (rad) error of ``robot`` at the readings."""
    if theta.shape[0] == 0:
        return np.zeros(0), np.zeros(0)
    with torch.no_grad():
        pose = robot.fk_pose(theta)
    pos = (poses[:, :3, 3] - pose[:, :3, 3]).norm(dim=-1)
    if full:
        rot = rotation_log(poses[:, :3, :3] @ pose[:, :3, :3].transpose(-1, -2)).norm(dim=-1)
    else:
        rot = torch.full_like(pos, float("nan"))
    return pos.numpy(), rot.numpy()


def _geometric_robot(nominal: Robot, nominal_text: bytes, model: ChainModel, p: Tensor) -> tuple[Robot, bytes]:
    origins = model.corrected_origins(p)
    changed = {model.step_names[s]: origins[s] for s in model.corrected}
    text = set_joint_origins(nominal_text, nominal.urdf_path, changed)
    robot = robot_from_urdf_text(text, nominal.urdf_path, base_link=nominal.base_link, end_link=nominal.end_link,
                                 task_dim=nominal.task_dim)
    robot.name = nominal.name
    return robot, text


# ---------------------------------------------------------------------------------------------------- public
def calibrate(
    robot: Robot,
    theta: Tensor,
    poses: Tensor,
    *,
    residual: str | LocalModel | None = "auto",
    holdout: float = 0.0,
    rotation_weight: float | None = None,
    max_iter: int = 50,
    seed: int = 0,
    force: bool = False,
    progress: bool = False,
) -> CalibratedRobot:
    """Identify the arm from measured joint readings and end-effector poses.

    Args:
        robot: The nominal robot (:func:`torchik.robots.load_robot`); a :class:`CalibratedRobot` is recalibrated
            from its corrected URDF.
        theta: Joint readings ``[N, dof]``, within the joint limits.
        poses: Measured end-link poses ``[N, 4, 4]`` in the base frame, or measured positions ``[N, 3]`` (a tracker
            without orientation: the tool's orientation parameters are then left at minimum norm).
        residual: ``"auto"`` (an LMN chosen on a validation split, kept only if it helps), ``None`` (geometric
            only) or an unfitted affine :class:`~torchik.models.LMN` to fit as the joint correction.
        holdout: Fraction of the samples (seeded draw) kept out of the fit and reported as held-out error.
        rotation_weight: Metres one radian of orientation error weighs as (default: the reach; 0 ignores
            the measured orientations).
        max_iter: Most Levenberg-Marquardt iterations.
        seed: Seed of the held-out draw, the validation split and the residual model.
        force: Keep a calibration whose median residual on the fitted samples stays above
            :data:`PLAUSIBLE_POSITION` (1 mm) or :data:`PLAUSIBLE_ROTATION` (1 deg), poses that cannot come from
            this arm: with a ``RuntimeWarning`` and the report's ``warning`` (and its summary) saying so. Without
            it such a fit is refused.
        progress: Show the Levenberg-Marquardt iterations and the residual model search on stderr
            (:class:`torchik._progress.Progress`: a bar on a terminal, plain lines otherwise).

    Returns:
        The :class:`CalibratedRobot`, with its :class:`CalibrationReport` as ``.report``.

    Raises:
        TypeError: For arguments of the wrong type.
        ValueError: On NaN or inf, no samples, tensors on the ``meta`` device, positions beyond the arm's reach (the
            message names the unit they look like, e.g. millimetres), non-rigid poses, mismatched counts, readings
            outside the limits, fewer samples than the identifiable parameters need, configurations too much alike
            to identify them, or (without ``force``) a median residual after identification above 1 mm or 1 deg.
    """
    owner = "calibrate"
    start = time.perf_counter()
    nominal, text = _check_robot(robot, owner)
    theta, poses, full = _check_data(nominal, theta, poses, owner)
    if isinstance(holdout, bool) or not isinstance(holdout, (int, float)) or not 0.0 <= holdout < 1.0:
        raise ValueError(f"{owner}: holdout must be a fraction in [0, 1), got {holdout!r}")
    if isinstance(max_iter, bool) or not isinstance(max_iter, int) or max_iter < 1:
        raise ValueError(f"{owner}: max_iter must be an int >= 1, got {max_iter!r}")
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ValueError(f"{owner}: seed must be an int >= 0, got {seed!r}")
    for name, flag in (("force", force), ("progress", progress)):
        if not isinstance(flag, bool):
            raise TypeError(f"{owner}: {name} must be a bool, got {type(flag).__name__}")
    from torchik.models import LMN

    if isinstance(residual, LocalModel) and not (isinstance(residual, LMN) and residual.bias):
        raise ValueError(
            f"{owner}: the residual model must be an affine torchik LMN (bias=True): its local maps are fitted "
            f"jointly with the geometry, which needs a model linear in its coefficients; got {type(residual).__name__}"
        )
    if not (residual is None or (isinstance(residual, str) and residual == "auto") or isinstance(residual, LMN)):
        raise ValueError(f"{owner}: residual must be 'auto', None or an unfitted LMN, got {residual!r}")
    if isinstance(residual, LocalModel) and residual.is_fitted:
        raise ValueError(f"{owner}: the residual model is already fitted; pass an unfitted one")
    weight = _rotation_weight(rotation_weight, nominal, owner)
    n = theta.shape[0]
    order = torch.randperm(n, generator=torch.Generator().manual_seed(seed))
    n_hold = int(round(holdout * n))
    hold, train = order[:n_hold].sort().values, order[n_hold:].sort().values
    model = ChainModel(nominal)
    v, _ = structure(model, nominal, full, weight, seed)
    rows = 6 if full else 3
    if train.numel() * rows < 2 * v.shape[1]:
        need = math.ceil(2 * v.shape[1] / rows)
        raise ValueError(
            f"{owner}: {train.numel()} training samples give {train.numel() * rows} equations for "
            f"{v.shape[1]} identifiable parameters; at least {need} samples are needed (twice as many equations "
            "as parameters), more for accuracy (hundreds)"
        )
    state = fit_geometric(model, v, theta[train], poses[train], full, weight, max_iter, None, owner, progress)
    # A direction the nominal arm hides can show on the identified one (a tool point moved off the last axis makes
    # that joint's offset visible in positions): the subspace is taken again there, and the fit continues in it.
    for _ in range(2):
        v_new, _ = structure(model, nominal, full, weight, seed, state["p"])
        if v_new.shape[1] <= v.shape[1]:
            break
        v = v_new
        more = fit_geometric(model, v, theta[train], poses[train], full, weight, max_iter, state["p"], owner,
                             progress)
        more["iterations"] += state["iterations"]
        more["cost"] = state["cost"] + more["cost"][1:]
        state = more
    out = _finish(nominal, text, model, v, state, theta, poses, full, weight, train, hold, residual, seed, start,
                  owner, progress=progress)
    return _refuse_or_warn(out, _implausible(out.report, weight), force, owner)


def _implausible(report: CalibrationReport, weight: float) -> str | None:
    """What makes a fit's residual on its own samples too large for the poses to come from the arm, or None."""
    s = report.stats("train/calibrated")
    parts = []
    if s["median"] > PLAUSIBLE_POSITION:
        parts.append(f"{1e3 * s['median']:.4g} mm in position")
    if report.full_pose and weight > 0 and s["rot_median"] > PLAUSIBLE_ROTATION:
        parts.append(f"{math.degrees(s['rot_median']):.4g} deg in rotation")
    if not parts:
        return None
    return (
        f"after identification the median residual on the {report.n_train} samples fitted is {' and '.join(parts)}, "
        f"far above measurement noise (a calibration of the arm measured leaves less than "
        f"{1e3 * PLAUSIBLE_POSITION:g} mm and {math.degrees(PLAUSIBLE_ROTATION):g} deg): the poses do not come from "
        f"the arm {report.robot!r}, or its readings, units, base frame or end link are not the ones measured"
    )


def _worsened(before: tuple, after: tuple, n: int, full: bool, weight: float) -> str | None:
    """What an update worsens on the stored samples beyond their noise (3 times the error before, at least the
    plausible residual), or None."""
    parts = []
    checks = [("position", 0, PLAUSIBLE_POSITION, 1e3, "mm")]
    if full and weight > 0:
        checks.append(("rotation", 1, PLAUSIBLE_ROTATION, 180 / math.pi, "deg"))
    for what, k, floor, scale, unit in checks:
        b, a = float(np.median(before[k])), float(np.median(after[k]))
        if not a <= b + max(3 * b, floor):
            parts.append(f"{what} {scale * b:.4g} -> {scale * a:.4g} {unit}")
    if not parts:
        return None
    return (
        f"the new samples would worsen the median error on the {n} stored samples ({', '.join(parts)}), beyond what "
        f"their noise allows (3 x the error before, and at least {1e3 * PLAUSIBLE_POSITION:g} mm or "
        f"{math.degrees(PLAUSIBLE_ROTATION):g} deg): they do not come from the arm calibrated, or the arm changed "
        "(then calibrate it again from new measurements)"
    )


def _refuse_or_warn(out: CalibratedRobot, message: str | None, force: bool, owner: str) -> CalibratedRobot:
    if message is None:
        return out
    if not force:
        raise ValueError(f"{owner}: {message}. Nothing was changed; check the data, or pass force=True "
                         "(torchik calibrate --force) to keep the result anyway")
    warnings.warn(f"{owner}: {message}; kept because force=True", RuntimeWarning, stacklevel=3)
    out.report.warning = message
    return out


def _rotation_weight(value, nominal: Robot, owner: str) -> float:
    if value is None:
        return 1.0
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value < 0:
        raise ValueError(f"{owner}: rotation_weight must be a finite number >= 0 (m per rad), got {value!r}")
    return float(value) / float(nominal.reach)


def _finish(nominal, text, model, v, geo, theta, poses, full, weight, train, hold, residual, seed, start, owner,
            previous=None, progress=False) -> CalibratedRobot:
    p = geo["p"]
    th, ps = theta[train], poses[train]
    geometric, urdf = _geometric_robot(nominal, text, model, p)
    lower, upper = th.min(0).values, th.max(0).values
    if previous is not None and previous.get("model") is not None:
        from torchik import models

        residual = getattr(models, previous["model"])(**previous["options"])
    if residual is not None:
        joint = JointFit(Problem(model, th, ps, full, weight), v, p, geometric)
        res, dz, info = fit_residual(residual, joint, th, geometric.joint_types, lower, upper, seed, progress)
        if previous is not None and res is not None:
            info["reason"] = "refitted with the same hyper-parameters (update)"
        if dz is not None:
            p = p + v @ dz
            geometric, urdf = _geometric_robot(nominal, text, model, p)
            res._copies = {}
    else:
        res, info = None, {"model": None, "reason": "residual=None: geometric identification only"}
    check = model.forward(th[:64], p[None])[0]
    gap = float((geometric.fk_pose(th[:64]) - check)[:, :3].abs().max())
    if gap > 1e-9 * max(1.0, float(nominal.reach)):
        raise RuntimeError(f"{owner}: the corrected URDF reproduces the identified chain only to {gap:.3g}")
    physical = model.physical(p)
    identifiability = (v * v).sum(1).sqrt()
    state = {
        "names": list(model.names), "units": list(model.units), "values": physical.clone(), "p": p.clone(),
        "identifiability": identifiability, "basis": v.clone(), "weight": weight, "full": full, "seed": seed,
        "theta": theta[train].clone(), "poses": poses[train].clone(),
        "residual_info": {k: info[k] for k in ("model", "reason") if k in info},
    }
    if res is not None:
        state["residual_options"] = info["options"]
    out = CalibratedRobot(geometric, residual=res, nominal_urdf=text, urdf_text=urdf, state=state)
    errors = {}
    for split, idx in (("train", train), ("holdout", hold)):
        t, q = theta[idx], poses[idx]
        for name, r in (("nominal", nominal), ("geometric", geometric), ("calibrated", out)):
            errors[f"{split}/{name}"] = _errors(r, t, q, full)
    out.report = CalibrationReport(
        robot=nominal.name, n_train=int(train.numel()), n_holdout=int(hold.numel()), full_pose=full,
        names=list(model.names), units=list(model.units), values=physical.numpy(),
        identifiability=identifiability.numpy(), n_identifiable=int(v.shape[1]), condition=geo["condition"],
        iterations=geo["iterations"], cost=list(geo["cost"]), residual=info, errors=errors,
        positions={"train": poses[train][:, :3, 3].numpy(), "holdout": poses[hold][:, :3, 3].numpy()},
        seconds=time.perf_counter() - start,
    )
    return out


def update(robot: CalibratedRobot, theta: Tensor, poses: Tensor, *, max_iter: int = 10,
           force: bool = False, progress: bool = False) -> CalibratedRobot:
    """Refine a calibration with new measurements, without starting over.

    The new samples join the ones the calibration was fitted on (stored in it); Levenberg-Marquardt starts from
    the identified parameters in the same identifiable subspace (so it needs a step or two, where a fresh fit needs
    the structure analysis and the whole descent), and a residual model is refitted with the hyper-parameters
    already chosen (no new validation search). The report's held-out error is that of the new samples, measured
    before they were used.

    Args:
        robot: A :class:`CalibratedRobot` (from :func:`calibrate`, :meth:`CalibratedRobot.update` or a file).
        theta: New joint readings ``[M, dof]``.
        poses: Their measured poses ``[M, 4, 4]`` (or positions ``[M, 3]``, as the calibration was fitted).
        max_iter: Most Levenberg-Marquardt iterations.
        force: Keep an update that worsens the median error on the stored samples beyond their noise (more than 3
            times the error before and more than 1 mm or 1 deg), or whose residual is implausible (as
            :func:`calibrate`'s ``force``), with a ``RuntimeWarning`` and the report's ``warning``. Without it
            such an update is refused and nothing changes.
        progress: Show the Levenberg-Marquardt iterations on stderr (as :func:`calibrate`'s).

    Returns:
        A new :class:`CalibratedRobot`; ``robot`` is unchanged.

    Raises:
        TypeError: For arguments of the wrong type.
        ValueError: For no new samples, or the new samples' faults that :func:`calibrate` refuses; for new samples
            that worsen the fit of the stored ones beyond their noise (unless ``force``).
    """
    owner = "update"
    start = time.perf_counter()
    if not isinstance(robot, CalibratedRobot):
        raise TypeError(f"{owner}: robot must be a CalibratedRobot (from calibrate), got {type(robot).__name__}")
    for name, flag in (("force", force), ("progress", progress)):
        if not isinstance(flag, bool):
            raise TypeError(f"{owner}: {name} must be a bool, got {type(flag).__name__}")
    if robot.dtype != torch.float64 or robot.device != torch.device("cpu"):
        robot = robot.to(dtype=torch.float64, device="cpu")
    st = robot._state
    nominal_text = robot.nominal_urdf
    nominal = robot_from_urdf_text(nominal_text, robot.urdf_path, base_link=robot.base_link,
                                   end_link=robot.end_link, task_dim=robot.task_dim)
    nominal.name = robot.name
    theta, poses, full = _check_data(nominal, theta, poses, owner)
    if full != st["full"]:
        kind = "poses [N, 4, 4]" if st["full"] else "positions [N, 3]"
        raise ValueError(f"{owner}: the calibration was fitted on {kind}; pass the new measurements the same way")
    model = ChainModel(nominal)
    if model.n_params != len(st["names"]):
        raise ValueError(f"{owner}: the stored calibration does not match its nominal URDF")
    before = _errors(robot, theta, poses, full)
    all_theta = torch.cat([st["theta"], theta])
    all_poses = torch.cat([st["poses"], poses])
    v = st["basis"]
    geo = fit_geometric(model, v, all_theta, all_poses, full, st["weight"], max_iter, st["p"], owner, progress)
    train = torch.arange(all_theta.shape[0])
    previous = None
    if robot.residual is not None:
        previous = {"model": type(robot.residual.model).__name__, "options": st["residual_options"]}
    out = _finish(nominal, nominal_text, model, v, geo, all_theta, all_poses, full, st["weight"], train,
                  torch.zeros(0, dtype=torch.long), "auto" if previous else None, st["seed"], start, owner,
                  previous=previous)
    out.report.errors["holdout/calibrated"] = before
    out.report.errors["holdout/nominal"] = _errors(nominal, theta, poses, full)
    out.report.errors["holdout/geometric"] = _errors(robot.geometric, theta, poses, full)
    out.report.positions["holdout"] = poses[:, :3, 3].numpy()
    out.report.n_holdout = int(theta.shape[0])
    out.report.held_out_label = "new samples, before the update"
    stored = st["theta"].shape[0]
    worse = _worsened(_errors(robot, st["theta"], st["poses"], full), _errors(out, st["theta"], st["poses"], full),
                      stored, full, st["weight"])
    return _refuse_or_warn(out, worse or _implausible(out.report, st["weight"]), force, owner)
