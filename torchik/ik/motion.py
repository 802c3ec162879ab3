"""IK in motion for :class:`~torchik.ik.PoseIK`: the solution nearest the current joints, the null-space posture of
redundant targets, and paths of targets solved one after the other.

Each function takes the solver (``ik``) and answers on its backend (:mod:`torchik.ik.backends`); inputs are checked at
the solver's edge (:meth:`PoseIK._prepare`).
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

from torchik.geometry import joint_difference, to_target_frame
from torchik.ik import _torch, backends
from torchik.ik.checks import check_theta
from torchik.ik.solution import IKSolution, PathSolution
from torchik.ik.spec import IKSettings

__all__ = ["distance", "nearest_copy", "polish", "posture", "solve_near", "solve_path"]

POLISH_ITERATIONS = 3
"""Steps a converged answer takes towards rounding-level accuracy (:func:`polish`; at a singular pose a 1e-6 error in
θ moves ``J⁺`` by far more)."""


def wrapped_difference(robot, a: Tensor, b: Tensor) -> Tensor:
    """``a − b`` with continuous joints wrapped (the only joints whose θ and θ ± 2π are one configuration)."""
    return joint_difference(a, b, _torch.bounds(robot, a.dtype, a.device).wrap)


def distance(robot, a: Tensor, b: Tensor) -> Tensor:
    """Joint-space distance (Euclidean; continuous joints wrapped). ``[...]`` of ``a, b [..., dof]``."""
    return wrapped_difference(robot, a, b).norm(dim=-1)


def nearest_copy(robot, theta: Tensor, q: Tensor) -> Tensor:
    """Each revolute joint of ``theta [..., M, dof]`` moved by a multiple of 2π towards ``q [..., 1, dof]`` while it
    stays within its limits (limits wider than 2π hold several copies of one configuration)."""
    lo, hi = robot.joint_limits.to(theta).unbind(-1)
    revolute = torch.tensor([t == "revolute" for t in robot.joint_types], device=theta.device)
    turns = torch.round((q - theta) / (2 * math.pi))
    for k in (turns, turns - torch.sign(turns)):
        moved = theta + 2 * math.pi * k
        ok = (moved >= lo) & (moved <= hi) & revolute
        theta = torch.where(ok & (k != 0), moved, theta)
        turns = torch.round((q - theta) / (2 * math.pi))
    return theta


def polish(robot, theta: Tensor, goal: Tensor, mask: Tensor, s: IKSettings) -> _torch.Rows:
    """Answers ``theta [B, dof]`` taken :data:`POLISH_ITERATIONS` undamped steps towards ``goal [B, 4, 4]`` (masked by
    ``mask [B, 6]``), with tolerances at rounding level."""
    b = _torch.bounds(robot, theta.dtype, theta.device)
    tight = (1e3 * torch.finfo(theta.dtype).eps) ** 2
    return _torch.lm_rows(robot, theta, goal, mask, (mask == 0).any(-1), b, s, stall=False, max_iter=POLISH_ITERATIONS,
                          tol2=tight * b.length**2, rot_tol2=tight, damping=0.0)


def posture(ik, theta: Tensor, ok: Tensor, q: Tensor, goal: Tensor, mask: Tensor, pe: Tensor, re: Tensor):
    """Null-space posture for redundant targets (more joints than constrained components): ``posture_steps`` times,
    ``θ + (I − J⁺J)(q − θ)`` refined back onto the target, kept where it converges nearer to ``q``. ``J`` is the
    Jacobian of the constrained components: rotated into the target frame for a partial mask.

    Shape:
        ``theta, q [B, dof]``, ``ok [B]``, ``goal [B, 4, 4]``, ``mask [B, 6]``, ``pe, re [B]``; returns
        ``(theta [B, dof], pe [B], re [B])``.
    """
    robot, s = ik._kin, ik.settings
    dof = robot.dof
    rows = (mask != 0).sum(-1)
    todo = ok & (rows < dof)
    if s.posture_steps == 0 or not bool(todo.any()):
        return theta, pe, re
    idx = torch.nonzero(todo)[:, 0]
    th, g, mk, qq = theta[idx], goal[idx], mask[idx], q[idx]
    b = _torch.bounds(robot, th.dtype, th.device)
    partial = (mk == 0).any(-1)
    for _ in range(s.posture_steps):
        jac = robot.jacobian(th)
        jac = torch.where(partial[:, None, None], to_target_frame(g, mk, jac), jac)
        null = torch.eye(dof, dtype=th.dtype, device=th.device) - torch.linalg.pinv(jac) @ jac
        trial = _torch.project(th + (null @ (qq - th)[..., None])[..., 0], b)
        t2, ok2, _, pe2, re2 = backends.refine_from(ik, trial[:, None], g, mk, None, stall=False)
        t2, ok2, pe2, re2 = t2[:, 0], ok2[:, 0], pe2[:, 0], re2[:, 0]
        closer = ok2 & (distance(robot, t2, qq) < distance(robot, th, qq))
        th = torch.where(closer[:, None], t2, th)
        pe[idx] = torch.where(closer, pe2, pe[idx])
        re[idx] = torch.where(closer, re2, re[idx])
    theta = theta.clone()
    theta[idx] = th
    return theta, pe, re


def solve_near(ik, target, mask, near, owner: str) -> IKSolution:
    """:meth:`PoseIK.solve` with ``near``: ``q`` is the first seed; an answer from it within ``near_accept`` of ``q``
    is taken as it is; the other targets refine ``q`` and the whole ``solve_all`` seed list and answer with the
    converged solution nearest to ``q`` (revolute joints moved by 2π towards ``q`` where the limits allow)."""
    goal, m, lead = ik._prepare(target, mask, owner)
    robot, s = ik._kin, ik.settings
    dof = robot.dof
    q = check_theta(near, dof, lead, owner, "near", goal.device).to(goal.dtype).reshape(-1, dof)
    flat, m = goal.reshape(-1, 4, 4), m.reshape(-1, 6)
    n = flat.shape[0]
    if n == 0:
        return IKSolution.empty(lead, dof, goal)
    b = _torch.bounds(robot, flat.dtype, flat.device)
    q0 = _torch.project(q, b)
    theta, ok, steps, pe, re = backends.refine_from(ik, q0[:, None], flat, m, None, stall=False)
    theta, ok, steps, pe, re = theta[:, 0], ok[:, 0], steps[:, 0], pe[:, 0], re[:, 0]
    seeds = torch.ones_like(steps)
    theta = nearest_copy(robot, theta[:, None], q[:, None])[:, 0]
    accept = ok & (distance(robot, theta, q) <= s.near_accept)
    inside = torch.zeros(n, dtype=torch.bool, device=flat.device)
    rest = torch.nonzero(~accept)[:, 0]
    full = (m[:, 3:] != 0).all(-1)
    for lo in range(0, rest.numel(), _torch.CHUNK):
        idx = rest[lo : lo + _torch.CHUNK]
        g, mk = flat[idx], m[idx]
        cand = backends.candidates(ik, g, mk, (mk == 0).any(-1), backends.EVERY, streak=False)
        th = torch.cat([theta[idx, None], cand[0].to(theta)], 1)
        good = torch.cat([ok[idx, None], cand[1]], 1)
        th = nearest_copy(robot, th, q[idx, None])
        # every copy moved towards q is a solution of the same pose: its errors are those of the original
        dist = torch.where(good, distance(robot, th, q[idx, None]), math.inf)
        best = dist.argmin(-1)
        rows = torch.arange(idx.numel(), device=flat.device)
        hit = good[rows, best]
        theta[idx] = torch.where(hit[:, None], th[rows, best], theta[idx])
        pe_all = torch.cat([pe[idx, None], cand[3].to(pe)], 1)
        re_all = torch.cat([re[idx, None], cand[4].to(re)], 1)
        pe[idx] = torch.where(hit, pe_all[rows, best], pe[idx])
        re[idx] = torch.where(hit, re_all[rows, best], re[idx])
        ok[idx] = hit
        steps[idx] = steps[idx] + cand[6].to(steps)
        seeds[idx] = 1 + cand[5].to(seeds)
        inside[idx] = cand[7].to(flat.device) <= ik._radius2(full[idx]).to(cand[7])
    theta, pe, re = posture(ik, theta, ok, q, flat, m, pe, re)
    if bool(accept.any()):
        tables, tb = ik._torch_tables(flat.dtype, flat.device)
        d2 = _torch.candidates(flat[accept], m[accept], (m[accept] == 0).any(-1), tables, tb, s)
        inside[accept] = d2.nearest_d2 <= ik._radius2(full[accept]).to(d2.nearest_d2)
    sol = IKSolution(theta, ok, inside, pe, re, steps, seeds)
    return sol.to(flat.device).reshape(lead)


def solve_path(ik, target: Tensor, q0: Tensor, mask: Tensor | None, scene=None, margin: float = 0.0,
               free=None) -> PathSolution:
    """:meth:`PoseIK.solve_path` on the chain: each pose solved near the previous converged answer (the first near
    ``q0``), polished (:func:`polish`), and flagged where some joint moved by more than the ``jump`` setting. With a
    collision model (``ik.collision``) each answer is the free one nearest the previous answer where there is one
    (``free``: :func:`torchik.collision.ik.solve`, passed in by the facade so that this module never imports
    the collision package), and ``collision`` flags the poses where there is none."""
    owner = "PoseIK.solve_path"
    goal, m, lead = ik._prepare(target, mask, owner)
    if len(lead) == 0:
        raise ValueError(f"{owner}: target must have a path axis, shape [..., N, 4, 4] or [..., N, 3]")
    robot = ik._kin
    q = check_theta(q0, robot.dof, lead[:-1], owner, "q0", goal.device).to(goal.dtype)
    if 0 in lead:  # an empty path (or batch): empty fields, nothing to solve
        e = IKSolution.empty(tuple(lead), robot.dof, goal)
        jump = torch.zeros(lead, dtype=torch.bool, device=goal.device)
        return PathSolution(*e[:7], jump, *((None, None) if ik.collision is None else (e.pos_err, jump)))
    steps = []
    prev = q
    jumps = []
    for i in range(lead[-1]):
        pose = goal[..., i, :, :]
        sol = solve_near(ik, pose, m[..., i, :], prev, owner)
        if ik.collision is not None:
            sol = free(ik, sol, pose, m[..., i, :], prev, scene, margin, owner)
        sol = _polished(ik, sol, pose, m[..., i, :])
        step = wrapped_difference(robot, sol.theta, prev).abs().amax(-1)
        jumps.append(step > ik.settings.jump)
        prev = torch.where(sol.converged[..., None], sol.theta, prev)
        steps.append(sol)
    fields = [torch.stack([getattr(s, f) for s in steps], dim=len(lead) - 1) for f in IKSolution._fields[:7]]
    if ik.collision is None:
        return PathSolution(*fields, torch.stack(jumps, dim=len(lead) - 1))
    clear = ik.collision.distance(fields[0], scene)  # after the polish
    return PathSolution(*fields[:1], fields[1] & (clear > margin), *fields[2:], torch.stack(jumps, dim=len(lead) - 1),
                        clear, ~(clear > margin))


def _polished(ik, sol: IKSolution, goal: Tensor, mask: Tensor) -> IKSolution:
    """Converged answers polished (:func:`polish`) where that lowers their position error (near a singular pose a
    1e-6 m tolerance leaves 1e-4 rad in the joints; a path is then recovered to far better than that)."""
    dof = ik._kin.dof
    flat, g, mk = sol.theta.reshape(-1, dof), goal.reshape(-1, 4, 4), mask.reshape(-1, 6)
    ok = sol.converged.reshape(-1)
    if not bool(ok.any()):
        return sol
    r = polish(ik._kin, flat[ok], g[ok], mk[ok], ik.settings)
    theta, pe, re = flat.clone(), sol.pos_err.reshape(-1).clone(), sol.rot_err.reshape(-1).clone()
    better = r.pos_err <= pe[ok]
    theta[ok] = torch.where(better[:, None], r.theta, flat[ok])
    pe[ok], re[ok] = torch.where(better, r.pos_err, pe[ok]), torch.where(better, r.rot_err, re[ok])
    lead = sol.converged.shape
    return sol._replace(theta=theta.reshape(*lead, dof), pos_err=pe.reshape(lead), rot_err=re.reshape(lead))
