"""The calibrated-robot edge of :class:`~torchik.ik.PoseIK`: joint readings in, joint readings out.

The engine solves the geometric chain for its joints ``φ``. A calibrated robot (:mod:`torchik.calibration`) reads
``θ`` where the chain has ``φ = θ + Δq(θ)``: joints given to the solver (``near``, ``q0``) are mapped to the chain
(:func:`chain_joints`), and the chain's answers back to readings (:func:`readings`).
"""

from __future__ import annotations

import numpy as np
import torch
from torch import Tensor

from torchik.ik import _torch
from torchik.ik.solution import IKSolution

__all__ = ["chain_joints", "exact_bounds", "readings"]


def chain_joints(ik, theta: object) -> object:
    """Readings as the chain's joints, ``θ + Δq(θ)`` on a calibrated robot (bad input passes on, to be refused
    with the engine's own message)."""
    if ik._map is None or not isinstance(theta, Tensor) or not theta.is_floating_point():
        return theta
    if theta.ndim == 0 or theta.shape[-1] != ik._kin.dof or not bool(torch.isfinite(theta).all()):
        return theta
    with torch.no_grad():
        return ik._map.joint_map(theta)


def readings(ik, sol: IKSolution, target: Tensor, mask: Tensor | None, owner: str, slots: bool = False) -> IKSolution:
    """The chain's answer ``φ`` as readings ``θ`` (``θ + Δq(θ) = φ``, within the limits) and their errors on the
    calibrated robot; ``converged`` where those are within the tolerances (1e-3 of slack for the inverse's
    rounding).

    Float64 CPU answers take the correction's NumPy path. A row whose inverse lands within the limits and leaves
    a gap ``θ + Δq(θ) − φ`` whose effect on the pose (at most ``L`` times its 1-norm) is below 1e-3 of the
    tolerance keeps the chain's errors at ``φ``, which are then the calibrated robot's at ``θ``; the other rows
    are measured again on the calibrated robot.

    Shape:
        ``sol``'s fields ``[...]`` (``[..., S]`` with ``slots``), ``theta [..., dof]``; the answer's alike.
    """
    dof = ik._kin.dof
    flat = sol.theta.reshape(-1, dof)
    if flat.shape[0] == 0:
        return sol
    fast = None
    if flat.device.type == "cpu" and flat.dtype == torch.float64:
        phi = flat.detach().numpy()
        fast = ik._map.numpy_inverse(np.nan_to_num(phi) if slots else phi, *exact_bounds(ik))
        if fast is not None and not slots and bool(fast[1].all()):
            # every row exact and within the limits: the chain's errors stand, and no torch call is needed
            return sol._replace(theta=torch.from_numpy(fast[0]).reshape(sol.theta.shape))
    valid = torch.isfinite(flat).all(-1)
    with torch.no_grad():
        if fast is not None:
            raw, exact = torch.from_numpy(fast[0]), torch.from_numpy(fast[1])
        else:
            raw, exact = ik._map.inverse(flat.nan_to_num(0.0)), torch.zeros_like(valid)
        b = _torch.bounds(ik._kin, flat.dtype, flat.device)
        theta = _torch.project(raw, b)
        again = valid & ~(exact & (theta == raw).all(-1))
        pe, re = sol.pos_err.reshape(-1).clone(), sol.rot_err.reshape(-1).clone()
        if bool(again.any()):
            goal, m, _ = ik._prepare(target, mask, owner)
            goal, m = goal.reshape(-1, 4, 4), m.reshape(-1, 6)
            if slots:
                k = flat.shape[0] // max(goal.shape[0], 1)
                goal, m = goal.repeat_interleave(k, 0), m.repeat_interleave(k, 0)
            g, mk = goal[again], m[again]
            partial = (mk == 0).any(-1)
            pe[again], re[again] = _torch.final_error(ik.robot, theta[again], g, mk, partial, b, bool(partial.any()))
    tol, rot_tol = ik.settings.position_tol(b.length), ik.settings.rot_tol
    ok = sol.converged.reshape(-1) & (pe <= tol * (1 + 1e-3)) & (re <= rot_tol * (1 + 1e-3))
    theta = torch.where(valid[:, None], theta, flat)
    lead = sol.converged.shape
    return sol._replace(theta=theta.reshape(*lead, dof), converged=ok.reshape(lead), pos_err=pe.reshape(lead),
                        rot_err=re.reshape(lead))


def exact_bounds(ik) -> tuple[np.ndarray, np.ndarray, float]:
    """``(lower, upper, gap)`` for :func:`readings`' NumPy path: the limits (none for continuous joints) and the
    largest 1-norm of the inverse's gap whose effect on the pose (at most ``L`` times it) is 1e-3 of the tolerance.
    Kept in ``ik._caches.exact_bounds`` for the settings it was computed under."""
    cached = ik._caches.exact_bounds
    if cached is not None and cached[0] is ik.settings:
        return cached[1]
    kin, s = ik._kin, ik.settings
    lo, hi = kin.joint_limits.detach().to(torch.float64).cpu().numpy().T
    free = np.array([t == "continuous" for t in kin.joint_types])
    length = float(kin.reach)
    tol = min(s.position_tol(length), s.rot_tol * length)
    check = (np.where(free, -np.inf, lo), np.where(free, np.inf, hi), 1e-3 * tol / length)
    ik._caches.exact_bounds = (s, check)
    return check
