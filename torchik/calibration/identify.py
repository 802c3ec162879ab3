"""Geometric identification: the corrections of :mod:`torchik.calibration.chain` fitted to the measured poses.

The corrections (six per actuated joint and six for the tool) are fitted by Levenberg-Marquardt. The residual of
sample ``i`` is ``[(p_i − p(θ_i)) / L; w · log(R_i R(θ_i)ᵀ)]`` (positions over the reach ``L``;
``w = rotation_weight / L``), the Jacobian is taken by central differences. Combinations of parameters that no data
can tell apart (the chain's structural redundancy, found from well-spread configurations of the nominal arm) are
removed: the fit runs in the identifiable subspace, the top right-singular vectors of that Jacobian, so those
combinations stay at minimum norm (zero). Data that cannot determine the identifiable subspace (configurations too
much alike) is refused.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

from torchik._progress import Progress
from torchik.calibration.chain import ChainModel
from torchik.geometry import rotation_log
from torchik.robots import Robot

_FD_STEP = 1e-7          # central-difference step of the identification Jacobian (parameters in reaches and rad)
_RANK_RTOL = 1e-9        # singular values below this fraction of the largest are structural null directions
_MAX_CONDITION = 1e6     # the data's condition number on the identifiable subspace above which it is refused
_STRUCTURE_SAMPLES = 256
CHUNK = 2048


class Problem:
    """The weighted residuals of one data set under the chain model."""

    def __init__(self, model: ChainModel, theta: Tensor, poses: Tensor, full: bool, weight: float) -> None:
        self.model, self.theta, self.poses, self.full = model, theta, poses, full
        self.weight = weight  # rotation rows times this (dimensionless)
        self.rows = 6 if full else 3
        self.chunks = [(theta[lo : lo + CHUNK], poses[lo : lo + CHUNK]) for lo in range(0, theta.shape[0], CHUNK)]

    def residuals(self, p: Tensor) -> Tensor:
        """``[K, N * rows]`` for parameter sets ``p [K, P]``."""
        out = []
        for th, meas in self.chunks:
            out.append(self._rows(self.model.forward(th, p), meas))
        return torch.cat(out, 1).reshape(p.shape[0], -1)

    def _rows(self, pose: Tensor, meas: Tensor) -> Tensor:
        pos = (meas[None, :, :3, 3] - pose[..., :3, 3]) / self.model.length
        if not self.full:
            return pos
        rot = rotation_log(meas[None, :, :3, :3] @ pose[..., :3, :3].transpose(-1, -2)) * self.weight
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


def structure(model: ChainModel, robot: Robot, full: bool, weight: float, seed: int,
               p: Tensor | None = None) -> tuple[Tensor, Tensor]:
    """The identifiable subspace ``V [P, r]`` of the chain corrected by ``p`` (default none), from well-spread
    configurations, and its singular values."""
    g = torch.Generator().manual_seed(seed + 7919)
    lo, hi = robot.joint_limits.to(torch.float64).unbind(-1)
    theta = lo + (hi - lo) * torch.rand(_STRUCTURE_SAMPLES, robot.dof, generator=g, dtype=torch.float64)
    p = torch.zeros(model.n_params, dtype=torch.float64) if p is None else p
    poses = model.forward(theta, p[None])[0]
    jac = Problem(model, theta, poses, full, weight).jacobian(p)
    _, s, vh = torch.linalg.svd(jac, full_matrices=False)
    rank = int((s > _RANK_RTOL * s[0]).sum())
    return vh[:rank].T.contiguous(), s[:rank]


def _least_determined(model: ChainModel, v: Tensor, jac: Tensor) -> str:
    _, s, vh = torch.linalg.svd(jac @ v, full_matrices=False)
    direction = v @ vh[-1]
    top = torch.argsort(direction.abs(), descending=True)[:3].tolist()
    return ", ".join(model.names[i] for i in top)


def _levenberg_marquardt(problem: Problem, v: Tensor, p0: Tensor, max_iter: int,
                         bar: Progress) -> tuple[Tensor, int, list[float]]:
    """Minimise ``|r(p0 + V z)|²`` over z; returns the parameters, the iterations and the cost history (each
    iteration reported to ``bar``)."""
    z = torch.zeros(v.shape[1], dtype=torch.float64)
    p = p0.clone()
    r = problem.residuals(p[None])[0]
    cost = float(r @ r)
    history = [cost]
    lam = 1e-6
    it = 0
    for it in range(1, max_iter + 1):
        bar.update(1, f"cost {cost:.3g}")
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


def fit_geometric(model: ChainModel, v: Tensor, theta: Tensor, poses: Tensor, full: bool, weight: float,
                   max_iter: int, p0: Tensor | None, owner: str, progress: bool = False) -> dict:
    """Levenberg-Marquardt from ``p0`` (default: the nominal arm) in the subspace ``v``, after refusing data whose
    condition number on it exceeds :data:`_MAX_CONDITION`: ``{"p", "iterations", "cost", "condition"}``; its
    iterations shown when ``progress`` (:class:`torchik._progress.Progress`)."""
    problem = Problem(model, theta, poses, full, weight)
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
    with Progress(max_iter, f"{owner}: geometric identification", enabled=progress, unit="iteration") as bar:
        p, iterations, history = _levenberg_marquardt(problem, v, p_start, max_iter, bar)
    return {"p": p, "iterations": iterations, "cost": history, "condition": condition}
