"""The learned residual's fit: a joint correction ``Δq(θ)`` (:mod:`torchik.calibration.residual`) for what the
identified geometry leaves.

Each sample's remaining pose error is mapped to joints through the geometric Jacobian, and the affine local maps
of an :class:`~torchik.models.LMN` are fitted to it jointly with a last geometric increment (a linear least-squares
problem, :class:`JointFit`). With ``residual="auto"`` the LMN's size and width are chosen on a validation split of the
training samples: a candidate is kept only if it lowers the validation error by at least 10 % (against no residual,
then against the best candidate so far), so noise alone never buys a residual.
"""

from __future__ import annotations

import inspect
import warnings

import torch
from torch import Tensor

from torchik._progress import Progress
from torchik.calibration.identify import Problem
from torchik.calibration.residual import JointResidual, lmn_basis
from torchik.models.base import LocalModel
from torchik.robots import Robot

_AUTO_GRID = ((4, 2.0), (8, 2.0), (8, 4.0), (16, 2.0), (16, 4.0))
_RIDGE = 1e-6
_MIN_GAIN = 0.9
"""A residual candidate is kept only if its validation error is below this fraction of the best so far."""


class JointFit:
    """The linearised joint problem at the identified geometry: geometric increments ``Δz`` and the residual
    model's weights ``W`` explain the remaining errors, ``res0 + A Δz − J_i Wᵀ φ_i ≈ 0`` per sample."""

    def __init__(self, problem: Problem, v: Tensor, p: Tensor, geometric: Robot) -> None:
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
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        model.fit(feats, torch.zeros(feats.shape[0], len(joint_types), dtype=theta.dtype))
    return res, lmn_basis(model, feats)


def fit_residual(residual, joint: JointFit, theta, joint_types, lower, upper, seed: int, progress: bool = False):
    """``(JointResidual or None, geometric increment Δz or None, info)``; the ``"auto"`` search's candidates shown
    when ``progress`` (:class:`torchik._progress.Progress`)."""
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
    with Progress(len(_AUTO_GRID), "calibrate: residual model search", enabled=progress, unit="candidate") as bar:
        for q, factor in _AUTO_GRID:
            bar.update(1, f"LMN({q}, width_factor={factor:g})")
            if 2 * q * (1 + width) * len(joint_types) > fit.numel() * joint.res0.shape[1]:
                continue
            cand = LMN(q, width_factor=factor, seed=seed)
            res, phi = _prepared(cand, theta[fit], joint_types, lower, upper)
            dz, w = joint.solve(lmn_basis(cand, res.features(theta)), fit, _RIDGE)
            score = float(joint.left(lmn_basis(cand, res.features(theta)), val, dz, w).median())
            scores[f"LMN({q}, width_factor={factor:g})"] = score
            if score < _MIN_GAIN * best_score:
                best, best_score = (q, factor), score
    info = {"validation_median_m": scores}
    if best is None:
        reason = "no residual model lowered the validation error" if len(scores) > 1 else (
            f"too few samples ({n}) for a residual model on {width} joint features")
        return None, None, {"model": None, "reason": reason, **info}
    cand = LMN(best[0], width_factor=best[1], seed=seed)
    res, dz, _ = fit_residual(cand, joint, theta, joint_types, lower, upper, seed)
    return res, dz, {"model": type(cand).__name__, "options": _model_options(cand),
                     "reason": "chosen on a validation split", **info}
