"""``calibrate`` and ``update``: identification of the arm as it is from measured joint readings and poses.

**Geometric identification.** The corrections of :mod:`torchik.calibration.chain` (six per actuated joint and six
for the tool) are fitted by Levenberg-Marquardt to the measured poses. The residual of sample ``i`` is
``[(p_i − p(θ_i)) / L; w · log(R_i R(θ_i)ᵀ)]`` (positions over the reach ``L``; ``w = rotation_weight / L``), the
Jacobian is taken by central differences. Combinations of parameters that no data can tell apart (the chain's
structural redundancy, found from well-spread configurations of the nominal arm) are removed: the fit runs in the
identifiable subspace, the top right-singular vectors of that Jacobian, so those combinations stay at minimum
norm (zero). Data that cannot determine the identifiable subspace (configurations too much alike) is refused.

**Learned residual.** What remains is learned as a joint correction ``Δq(θ)`` (:mod:`torchik.calibration.residual`):
each sample's remaining pose error is mapped to joints by damped least squares through the geometric Jacobian,
and a local model is fitted to those corrections. With ``residual="auto"`` the model is an
:class:`~torchik.models.LMN` whose size and width are chosen on a validation split of the training samples, and
it is kept only if it lowers the validation error.
"""

from __future__ import annotations

import inspect
import math
import os
import time
from pathlib import Path

import numpy as np
import torch
from torch import Tensor

from torchik.calibration.chain import ChainModel, rotation_vector, rpy_from_matrix
from torchik.calibration.report import CalibrationReport
from torchik.calibration.residual import JointResidual, lmn_basis
from torchik.models.base import LocalModel
from torchik.robots import Robot, parse_urdf_xml, robot_from_urdf_text

__all__ = ["CalibratedRobot", "calibrate", "corrected_urdf", "load_calibration", "update"]

_FD_STEP = 1e-7          # central-difference step of the identification Jacobian (parameters in reaches and rad)
_RANK_RTOL = 1e-9        # singular values below this fraction of the largest are structural null directions
_MAX_CONDITION = 1e6     # the data's condition number on the identifiable subspace above which it is refused
_STRUCTURE_SAMPLES = 256
_CHUNK = 2048
_AUTO_GRID = ((4, 2.0), (8, 2.0), (8, 4.0), (16, 2.0), (16, 4.0))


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
    geometric = robot_from_urdf_text(urdf, label, base_link=state["base_link"], end_link=state["end_link"],
                                     task_dim=state["task_dim"], dtype=dtype, device=device)
    geometric.name = state["name"]
    inner = dict(state["state"])
    residual = None
    if state["residual"] is not None:
        residual = _residual_from_state(state["residual"], geometric.joint_types)
        inner["residual_options"] = state["residual"]["options"]
    report = None if state["report"] is None else CalibrationReport.from_dict(state["report"])
    return CalibratedRobot(geometric, residual=residual, nominal_urdf=state["nominal_urdf"].encode("utf-8"),
                           urdf_text=urdf, state=inner, report=report)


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
    theta = theta.detach().to(dtype=torch.float64, device="cpu")
    poses = poses.detach().to(dtype=torch.float64, device="cpu")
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
    for name, value in (("theta", theta), ("poses", poses)):
        bad = ~torch.isfinite(value.reshape(value.shape[0], -1)).all(-1)
        if bool(bad.any()):
            rows = torch.nonzero(bad)[:5, 0].tolist()
            raise ValueError(f"{owner}: {name} contains NaN or inf (samples {rows}...); remove those samples")
    if full:
        rot = poses[:, :3, :3]
        dev = (rot.transpose(-1, -2) @ rot - torch.eye(3, dtype=rot.dtype)).abs().amax((-2, -1))
        last = (poses[:, 3] - torch.tensor([0.0, 0.0, 0.0, 1.0], dtype=poses.dtype)).abs().amax(-1)
        bad = (dev > 1e-6) | (torch.linalg.det(rot) <= 0) | (last > 1e-6)
        if bool(bad.any()):
            rows = torch.nonzero(bad)[:5, 0].tolist()
            raise ValueError(
                f"{owner}: poses must be rigid transforms (orthonormal rotation with det +1, last row 0 0 0 1 within "
                f"1e-6); {int(bad.sum())} are not (samples {rows}...). Repair rounding with "
                "torchik.robots.orthonormalize, or pass positions [N, 3] if the orientation was not measured"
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


def _embed(positions: Tensor) -> Tensor:
    out = torch.eye(4, dtype=positions.dtype).repeat(positions.shape[0], 1, 1)
    out[:, :3, 3] = positions
    return out


# ---------------------------------------------------------------------------------------------------- residuals
class _Problem:
    """The weighted residuals of one data set under the chain model."""

    def __init__(self, model: ChainModel, theta: Tensor, poses: Tensor, full: bool, weight: float) -> None:
        self.model, self.theta, self.poses, self.full = model, theta, poses, full
        self.weight = weight  # rotation rows times this (dimensionless)
        self.rows = 6 if full else 3
        self.chunks = [
            (theta[lo : lo + _CHUNK], poses[lo : lo + _CHUNK], model.motions(theta[lo : lo + _CHUNK]))
            for lo in range(0, theta.shape[0], _CHUNK)
        ]

    def residuals(self, p: Tensor) -> Tensor:
        """``[K, N * rows]`` for parameter sets ``p [K, P]``."""
        out = []
        for th, meas, motions in self.chunks:
            out.append(self._rows(self.model.forward(th, p, motions), meas))
        return torch.cat(out, 1).reshape(p.shape[0], -1)

    def _rows(self, pose: Tensor, meas: Tensor) -> Tensor:
        pos = (meas[None, :, :3, 3] - pose[..., :3, 3]) / self.model.length
        if not self.full:
            return pos
        rot = rotation_vector(meas[None, :, :3, :3] @ pose[..., :3, :3].transpose(-1, -2)) * self.weight
        return torch.cat([pos, rot], -1)

    def jacobian(self, p: Tensor) -> Tensor:
        """``[N * rows, P]`` by central differences."""
        n_params = p.shape[0]
        eye = torch.eye(n_params, dtype=p.dtype) * _FD_STEP
        probes = torch.cat([p + eye, p - eye])
        cols = []
        for lo in range(0, probes.shape[0], 32):
            cols.append(self.residuals(probes[lo : lo + 32]))
        r = torch.cat(cols)
        return ((r[:n_params] - r[n_params:]) / (2 * _FD_STEP)).T


def _errors(robot: Robot, theta: Tensor, poses: Tensor, full: bool) -> tuple[np.ndarray, np.ndarray]:
    """Per-sample position (m) and rotation (rad) error of ``robot`` at the readings."""
    if theta.shape[0] == 0:
        return np.zeros(0), np.zeros(0)
    with torch.no_grad():
        pose = robot.fk_pose(theta)
    pos = (poses[:, :3, 3] - pose[:, :3, 3]).norm(dim=-1)
    if full:
        rot = rotation_vector(poses[:, :3, :3] @ pose[:, :3, :3].transpose(-1, -2)).norm(dim=-1)
    else:
        rot = torch.full_like(pos, float("nan"))
    return pos.numpy(), rot.numpy()


# ---------------------------------------------------------------------------------------------------- geometric
def _structure(model: ChainModel, robot: Robot, full: bool, weight: float, seed: int,
               p: Tensor | None = None) -> tuple[Tensor, Tensor]:
    """The identifiable subspace ``V [P, r]`` of the chain corrected by ``p`` (default none), from well-spread
    configurations, and its singular values."""
    g = torch.Generator().manual_seed(seed + 7919)
    lo, hi = robot.joint_limits.to(torch.float64).unbind(-1)
    theta = lo + (hi - lo) * torch.rand(_STRUCTURE_SAMPLES, robot.dof, generator=g, dtype=torch.float64)
    p = torch.zeros(model.n_params, dtype=torch.float64) if p is None else p
    poses = model.forward(theta, p[None])[0]
    jac = _Problem(model, theta, poses, full, weight).jacobian(p)
    _, s, vh = torch.linalg.svd(jac, full_matrices=False)
    rank = int((s > _RANK_RTOL * s[0]).sum())
    return vh[:rank].T.contiguous(), s[:rank]


def _least_determined(model: ChainModel, v: Tensor, jac: Tensor) -> str:
    _, s, vh = torch.linalg.svd(jac @ v, full_matrices=False)
    direction = v @ vh[-1]
    top = torch.argsort(direction.abs(), descending=True)[:3].tolist()
    return ", ".join(model.names[i] for i in top)


def _levenberg_marquardt(problem: _Problem, v: Tensor, p0: Tensor, max_iter: int) -> tuple[Tensor, int, list[float]]:
    """Minimise ``|r(p0 + V z)|²`` over z; returns the parameters, the iterations and the cost history."""
    z = torch.zeros(v.shape[1], dtype=torch.float64)
    p = p0.clone()
    r = problem.residuals(p[None])[0]
    cost = float(r @ r)
    history = [cost]
    lam = 1e-6
    it = 0
    for it in range(1, max_iter + 1):
        jz = problem.jacobian(p) @ v
        a = jz.T @ jz
        g = jz.T @ r
        improved = False
        for _ in range(12):
            step = torch.linalg.solve(a + lam * torch.diag(a.diagonal()).clamp_min(1e-30), -g)
            p_new = p0 + v @ (z + step)
            r_new = problem.residuals(p_new[None])[0]
            cost_new = float(r_new @ r_new)
            if cost_new < cost:
                improved = True
                break
            lam *= 10.0
        if not improved:
            break
        z, p, r = z + step, p_new, r_new
        gain = (cost - cost_new) / max(cost, 1e-300)
        cost = cost_new
        history.append(cost)
        lam = max(lam / 10.0, 1e-12)
        if gain < 1e-12 or float(step.norm()) < 1e-13 * (1.0 + float(z.norm())):
            break
    return p, it, history


def _geometric_robot(nominal: Robot, nominal_text: bytes, model: ChainModel, p: Tensor) -> tuple[Robot, bytes]:
    origins = model.corrected_origins(p)
    changed = {model.step_names[s]: origins[s] for s in model.corrected}
    text = corrected_urdf(nominal_text, nominal.urdf_path, changed)
    robot = robot_from_urdf_text(text, nominal.urdf_path, base_link=nominal.base_link, end_link=nominal.end_link,
                                 task_dim=nominal.task_dim)
    robot.name = nominal.name
    return robot, text


# ---------------------------------------------------------------------------------------------------- residual
class _Joint:
    """The linearised joint problem at the identified geometry: geometric increments ``Δz`` and the residual
    model's weights ``W`` explain the remaining errors, ``res0 + A Δz − J_i Wᵀ φ_i ≈ 0`` per sample."""

    def __init__(self, problem: _Problem, v: Tensor, p: Tensor, geometric: Robot) -> None:
        n, rows = problem.theta.shape[0], problem.rows
        self.res0 = problem.residuals(p[None])[0].reshape(n, rows)
        self.a = (problem.jacobian(p) @ v).reshape(n, rows, -1)
        length = float(geometric.reach)
        with torch.no_grad():
            _, jac = geometric.pose_and_jacobian(problem.theta)
        jl = jac[:, :3] / length
        self.j = torch.cat([jl, jac[:, 3:] * problem.weight], 1) if problem.full else jl  # [N, rows, dof]
        self.length = length

    def solve(self, phi: Tensor, idx: Tensor, ridge: float) -> tuple[Tensor, Tensor]:
        """``(Δz [r], W [B, dof])`` from the samples ``idx``."""
        a, j, r0, ph = self.a[idx], self.j[idx], self.res0[idx], phi[idx]
        nb, dof, nr = ph.shape[1], j.shape[2], a.shape[2]
        jj = j.transpose(1, 2) @ j  # [N, dof, dof]
        bb = torch.zeros(nb, dof, nb, dof, dtype=ph.dtype)
        for lo in range(0, ph.shape[0], 256):
            pp = ph[lo : lo + 256, :, None] * ph[lo : lo + 256, None, :]  # [n, B, B]
            bb += torch.einsum("nbc,nde->bdce", pp, jj[lo : lo + 256])
        bb = bb.reshape(nb * dof, nb * dof)
        aj = torch.einsum("nkr,nkd->nrd", a, j)  # [N, r, dof]
        ab = torch.einsum("nrd,nb->rbd", aj, ph).reshape(nr, nb * dof)
        aa = torch.einsum("nkr,nks->rs", a, a)
        br = torch.einsum("nkd,nk,nb->bd", j, r0, ph).reshape(-1)
        ar = torch.einsum("nkr,nk->r", a, r0)
        gram = torch.cat([torch.cat([aa, -ab], 1), torch.cat([-ab.T, bb], 1)])
        rhs = torch.cat([-ar, br])
        scale = float(bb.diagonal().mean()) if nb else 1.0
        reg = torch.cat([torch.full((nr,), 1e-14 * float(aa.diagonal().mean())), torch.full((nb * dof,), ridge * scale)])
        x = torch.linalg.solve(gram + torch.diag(reg), rhs)
        return x[:nr], x[nr:].reshape(nb, dof)

    def left(self, phi: Tensor, idx: Tensor, dz: Tensor | None, w: Tensor | None) -> Tensor:
        """Position error (m) per sample ``idx`` after the increments (linearised)."""
        r = self.res0[idx]
        if dz is not None:
            r = r + self.a[idx] @ dz - (self.j[idx] @ (phi[idx] @ w)[..., None])[..., 0]
        return r[:, :3].norm(dim=-1) * self.length


def _model_options(model: LocalModel) -> dict:
    """The constructor arguments that rebuild ``model`` (read from its attributes of the same names)."""
    options = {}
    for name, par in inspect.signature(type(model)).parameters.items():
        if par.kind in (par.VAR_POSITIONAL, par.VAR_KEYWORD):
            continue
        if hasattr(model, name):
            value = getattr(model, name)
            if value is None or isinstance(value, (bool, int, float, str)):
                options[name] = value
                continue
        if par.default is inspect.Parameter.empty:
            raise ValueError(f"calibrate: cannot record the residual's required argument {name!r}")
    return options


def _prepared(model, theta: Tensor, joint_types, lower, upper) -> tuple[JointResidual, Tensor]:
    """The residual with ``model``'s centres and width placed on the samples' features, and its basis."""
    res = JointResidual(model, joint_types, lower, upper, torch.ones(len(joint_types), dtype=theta.dtype))
    feats = res.features(theta)
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        model.fit(feats, torch.zeros(feats.shape[0], len(joint_types), dtype=theta.dtype))
    return res, lmn_basis(model, feats)


_RIDGE = 1e-6


def _fit_residual(residual, joint: _Joint, theta, joint_types, lower, upper, seed: int):
    """``(JointResidual or None, geometric increment Δz or None, info)``."""
    from torchik.models import LMN

    n = theta.shape[0]
    everyone = torch.arange(n)
    if residual is None:
        return None, None, {"model": None, "reason": "residual=None: geometric identification only"}
    if isinstance(residual, LMN):
        res, phi = _prepared(residual, theta, joint_types, lower, upper)
        dz, w = joint.solve(phi, everyone, _RIDGE)
        residual.coef_ = w.reshape(residual.coef_.shape[0], -1, len(joint_types)).contiguous()
        return res, dz, {"model": type(residual).__name__, "options": _model_options(residual), "reason": "given"}
    width = JointResidual.feature_width(joint_types)
    order = torch.randperm(n, generator=torch.Generator().manual_seed(seed + 104729))
    n_val = max(1, n // 5)
    val, fit = order[:n_val], order[n_val:]
    scores = {"none": float(joint.left(None, val, None, None).median())}
    best, best_score = None, scores["none"]
    for q, factor in _AUTO_GRID:
        if 2 * q * (1 + width) * len(joint_types) > fit.numel() * joint.res0.shape[1]:
            continue
        cand = LMN(q, width_factor=factor, seed=seed)
        res, phi = _prepared(cand, theta[fit], joint_types, lower, upper)
        dz, w = joint.solve(lmn_basis(cand, res.features(theta)), fit, _RIDGE)
        score = float(joint.left(lmn_basis(cand, res.features(theta)), val, dz, w).median())
        scores[f"LMN({q}, width_factor={factor:g})"] = score
        if score < 0.9 * best_score:
            best, best_score = (q, factor), score
    info = {"validation_median_m": scores}
    if best is None:
        reason = "no residual model lowered the validation error" if len(scores) > 1 else (
            f"too few samples ({n}) for a residual model on {width} joint features")
        return None, None, {"model": None, "reason": reason, **info}
    cand = LMN(best[0], width_factor=best[1], seed=seed)
    res, dz, _ = _fit_residual(cand, joint, theta, joint_types, lower, upper, seed)
    return res, dz, {"model": type(cand).__name__, "options": _model_options(cand),
                     "reason": "chosen on a validation split", **info}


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

    Returns:
        The :class:`CalibratedRobot`, with its :class:`CalibrationReport` as ``.report``.

    Raises:
        TypeError: For arguments of the wrong type.
        ValueError: On NaN or inf, non-rigid poses, mismatched counts, readings outside the limits, fewer samples
            than the identifiable parameters need, or configurations too much alike to identify them.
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
    v, _ = _structure(model, nominal, full, weight, seed)
    rows = 6 if full else 3
    if train.numel() * rows < 2 * v.shape[1]:
        need = math.ceil(2 * v.shape[1] / rows)
        raise ValueError(
            f"{owner}: {train.numel()} training samples give {train.numel() * rows} equations for "
            f"{v.shape[1]} identifiable parameters; at least {need} samples are needed (twice as many equations "
            "as parameters), more for accuracy (hundreds)"
        )
    state = _fit_geometric(nominal, model, v, theta[train], poses[train], full, weight, max_iter, None, owner)
    # A direction the nominal arm hides can show on the identified one (a tool point moved off the last axis makes
    # that joint's offset visible in positions): the subspace is taken again there, and the fit continues in it.
    for _ in range(2):
        v_new, _ = _structure(model, nominal, full, weight, seed, state["p"])
        if v_new.shape[1] <= v.shape[1]:
            break
        v = v_new
        more = _fit_geometric(nominal, model, v, theta[train], poses[train], full, weight, max_iter, state["p"], owner)
        more["iterations"] += state["iterations"]
        more["cost"] = state["cost"] + more["cost"][1:]
        state = more
    return _finish(nominal, text, model, v, state, theta, poses, full, weight, train, hold, residual, seed, start,
                   owner)


def _rotation_weight(value, nominal: Robot, owner: str) -> float:
    if value is None:
        return 1.0
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value < 0:
        raise ValueError(f"{owner}: rotation_weight must be a finite number >= 0 (m per rad), got {value!r}")
    return float(value) / float(nominal.reach)


def _fit_geometric(nominal, model, v, theta, poses, full, weight, max_iter, p0, owner) -> dict:
    problem = _Problem(model, theta, poses, full, weight)
    p_start = torch.zeros(model.n_params, dtype=torch.float64) if p0 is None else p0
    jac = problem.jacobian(p_start)
    s = torch.linalg.svdvals(jac @ v)
    condition = float(s[0] / s[-1]) if float(s[-1]) > 0 else math.inf
    if condition > _MAX_CONDITION:
        raise ValueError(
            f"{owner}: the measured configurations are too much alike to identify the arm's parameters "
            f"(condition number {condition:.3g} on the {v.shape[1]} identifiable parameters; at most "
            f"{_MAX_CONDITION:g}); least determined: {_least_determined(model, v, jac)}. Measure configurations "
            "spread over each joint's range"
        )
    p, iterations, history = _levenberg_marquardt(problem, v, p_start, max_iter)
    return {"p": p, "iterations": iterations, "cost": history, "condition": condition}


def _finish(nominal, text, model, v, geo, theta, poses, full, weight, train, hold, residual, seed, start, owner,
            previous=None) -> CalibratedRobot:
    p = geo["p"]
    th, ps = theta[train], poses[train]
    geometric, urdf = _geometric_robot(nominal, text, model, p)
    lower, upper = th.min(0).values, th.max(0).values
    if previous is not None and previous.get("model") is not None:
        from torchik import models

        residual = getattr(models, previous["model"])(**previous["options"])
    if residual is not None:
        joint = _Joint(_Problem(model, th, ps, full, weight), v, p, geometric)
        res, dz, info = _fit_residual(residual, joint, th, geometric.joint_types, lower, upper, seed)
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


def update(robot: CalibratedRobot, theta: Tensor, poses: Tensor, *, max_iter: int = 10) -> CalibratedRobot:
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

    Returns:
        A new :class:`CalibratedRobot`; ``robot`` is unchanged.
    """
    owner = "update"
    start = time.perf_counter()
    if not isinstance(robot, CalibratedRobot):
        raise TypeError(f"{owner}: robot must be a CalibratedRobot (from calibrate), got {type(robot).__name__}")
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
    geo = _fit_geometric(nominal, model, v, all_theta, all_poses, full, st["weight"], max_iter, st["p"], owner)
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
    return out
