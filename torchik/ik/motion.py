"""IK in motion for :class:`~torchik.ik.PoseIK`: the solution nearest the current joints, the null-space posture of
redundant targets, and paths of targets solved one after the other.

Each function takes the solver (``ik``) and answers on its backend (:mod:`torchik.ik.backends`); inputs are checked at
the solver's edge (:meth:`PoseIK._prepare`).
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

from torchik.geometry import joint_difference, partial_jacobian
from torchik.ik import _torch, backends
from torchik.ik.checks import check_theta
from torchik.ik.solution import IKSolution, PathSolution
from torchik.ik.spec import IKSettings

__all__ = ["distance", "held_solve", "nearest_copy", "nearest_posture", "null_step", "onto_target", "polish", "posture",
           "reproject", "solve_near", "solve_path"]

POSTURE_HALVINGS = 4
"""Halvings in a row of a posture step that lands no nearer to ``q`` before the descent stops there (a step of 1/16 of
the null-space gradient that still lands no nearer: the re-projection undoes it, curvature or a limit)."""

LIMIT_BAND = 1e-7
"""A joint this close to a limit (rad or m) counts as at the limit for the posture descent (:func:`null_step`): below
the solver's tolerances, above the rounding of a clipped value moved by a refinement."""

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


def onto_target(robot, theta: Tensor, goal: Tensor, mask: Tensor, iterations: int) -> Tensor:
    """Gauss-Newton steps ``θ + J⁺ e`` (the specification's scaled error and Jacobian) towards ``goal [B, 4, 4]``
    (``mask [B, 6]``), each with the joints that it would carry past a limit held (:func:`held_solve`), then clipped
    to the limits: the bounded LM stops at a limit when its minimum-norm step points outside, where a redundant arm
    still reaches the target with the other joints. ``[B, dof]``."""
    b = _torch.bounds(robot, theta.dtype, theta.device)
    partial = (mask == 0).any(-1)
    any_partial = bool(partial.any())
    for _ in range(iterations):
        pose, jac = robot.pose_and_jacobian(theta, check_finite=False)
        err = _torch.scaled_error(pose[:, :3, :3], pose[:, :3, 3], goal, mask, partial, b, any_partial)
        jac = torch.cat([jac[:, :3] / b.length, jac[:, 3:]], dim=1) * b.colscale
        if any_partial:
            jac = torch.where(partial[:, None, None], partial_jacobian(goal, pose[:, :3, :3], mask, jac), jac)

        def gauss_newton(free, jac=jac, err=err):
            return (torch.linalg.pinv(jac * free[:, None, :]) @ err[..., None])[..., 0] * b.colscale

        theta = _torch.project(theta + held_solve(theta, b, gauss_newton, 1.0, 0.0), b)
    return theta


def held_solve(theta: Tensor, b: _torch.Bounds, solve, reach: float, band: float) -> Tensor:
    """``solve(free)`` (a step ``[B, dof]`` over the joints where ``free [B, dof]`` is 1) with the joints held (``free``
    0, continuous joints never) whose value plus ``reach`` times the step comes within ``band`` of a limit or past it,
    moving towards it, until no other joint does: an active set of the limits."""
    free = torch.ones_like(theta)
    for _ in range(theta.shape[-1]):
        step = solve(free) * free  # exactly 0 where held (a pseudo-inverse leaves rounding there)
        moved = theta + reach * step
        out = ((moved <= b.lower + band) & (step < 0)) | ((moved >= b.upper - band) & (step > 0))
        held = (free > 0) & ~b.wrap & out
        if not bool(held.any()):
            break
        free = torch.where(held, 0.0, free)
    return step


def null_step(robot, theta: Tensor, q: Tensor, goal: Tensor, mask: Tensor) -> Tensor:
    """The projected descent direction of ``½|θ − q|²`` on the target's solution set: ``−N (θ − q)`` with
    ``N = I − J⁺J`` the null-space projector of the constrained rows (:func:`torchik.geometry.partial_jacobian` for a
    partial mask), over the joints that are free to move: a joint within :data:`LIMIT_BAND` of a limit that the step
    would push outwards is held (:func:`held_solve`), so a zero direction is a stationary point within the limits.
    ``[B, dof]``."""
    b = _torch.bounds(robot, theta.dtype, theta.device)
    pose, jac = robot.pose_and_jacobian(theta, check_finite=False)
    jac = torch.where((mask == 0).any(-1)[:, None, None], partial_jacobian(goal, pose[:, :3, :3], mask, jac), jac)
    grad = wrapped_difference(robot, theta, q)

    def projected(free):
        jf = jac * free[:, None, :]
        return (torch.linalg.pinv(jf) @ (jf @ grad[..., None]))[..., 0] - free * grad

    return held_solve(theta, b, projected, 0.0, LIMIT_BAND)


def reproject(ik, theta: Tensor, goal: Tensor, mask: Tensor, held: Tensor) -> tuple[Tensor, ...]:
    """``theta [B, dof]`` refined onto ``goal [B, 4, 4]`` (``mask [B, 6]``) on the solver's backend; where that does not
    converge and ``held [B]`` (the redundant targets), again after :func:`onto_target` from its last iterate.
    ``(theta [B, dof], ok, steps, pos_err, rot_err [B])``."""
    refined = backends.refine_from(ik, theta[:, None], goal, mask, None, stall=False)
    theta, ok, steps, pe, re = (x[:, 0] for x in refined)
    stuck = torch.nonzero(~ok & held)[:, 0]
    if stuck.numel():
        iterations = ik.settings.max_iter
        g, mk = goal[stuck], mask[stuck]
        start = onto_target(ik._kin, theta[stuck], g, mk, iterations)
        t2, ok2, st2, pe2, re2 = (x[:, 0] for x in backends.refine_from(ik, start[:, None], g, mk, None, stall=False))
        theta, ok, steps, pe, re = theta.clone(), ok.clone(), steps.clone(), pe.clone(), re.clone()
        theta[stuck], ok[stuck], pe[stuck], re[stuck] = t2, ok2, pe2, re2
        steps[stuck] = steps[stuck] + iterations + st2
    return theta, ok, steps, pe, re


def posture(ik, theta: Tensor, ok: Tensor, q: Tensor, goal: Tensor, mask: Tensor, pe: Tensor, re: Tensor):
    """The posture of redundant targets (more joints than constrained components): a projected descent of
    ``½|θ − q|²`` on the target's solution set to a stationary point. Each iteration takes :func:`null_step` (the
    null-space gradient, limits held), shortened to the first limit it meets, refines back onto the target and keeps
    the result where it converges nearer to ``q``, else halves the step (at most :data:`POSTURE_HALVINGS` times in a
    row); it stops once the projected gradient is below ``posture_tol`` or after ``posture_steps`` iterations.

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
    p2, r2 = pe[idx], re[idx]
    b = _torch.bounds(robot, th.dtype, th.device)
    dist = distance(robot, th, qq)
    scale = torch.ones_like(dist)
    live = torch.ones_like(dist, dtype=torch.bool)
    for _ in range(s.posture_steps):
        at = torch.nonzero(live)[:, 0]
        step = null_step(robot, th[at], qq[at], g[at], mk[at])
        moving = step.norm(dim=-1) > s.posture_tol
        live[at] = moving
        at, step = at[moving], step[moving]
        if at.numel() == 0:
            break
        # the step's length, at most up to the first limit it meets: that joint is held from the next iteration on
        start = th[at]
        room = torch.where(step < 0, (b.lower - start) / step,
                           torch.where(step > 0, (b.upper - start) / step, math.inf))
        room = torch.where(b.wrap, math.inf, room).amin(-1).clamp_min(0.0)
        trial = _torch.project(start + torch.minimum(scale[at], room)[:, None] * step, b)
        t2, ok2, _, pe2, re2 = reproject(ik, trial, g[at], mk[at], torch.ones_like(at, dtype=torch.bool))
        d2 = distance(robot, t2, qq[at])
        closer = ok2 & (d2 < dist[at])
        th[at] = torch.where(closer[:, None], t2, th[at])
        dist[at] = torch.where(closer, d2, dist[at])
        p2[at], r2[at] = torch.where(closer, pe2, p2[at]), torch.where(closer, re2, r2[at])
        scale[at] = torch.where(closer, 1.0, 0.5 * scale[at])
        live[at] = closer | (scale[at] >= 0.5**POSTURE_HALVINGS)
    theta, pe, re = theta.clone(), pe.clone(), re.clone()
    theta[idx], pe[idx], re[idx] = th, p2, r2
    return theta, pe, re


def nearest_posture(ik, theta: Tensor, ok: Tensor, pe: Tensor, re: Tensor, q: Tensor, goal: Tensor, mask: Tensor):
    """:func:`posture` from each converged start of a redundant target (``theta [B, K, dof], ok, pe, re [B, K]``; slot
    0 is the answer, kept for every target) and the nearest of the stationary points reached (the first in slot
    order on a tie). The start nearest to ``q`` need not lie on the part of the solution set that holds the nearest
    point: a redundant arm's self-motion has several (e.g. on either side of the elbow's straight pose).
    ``(theta [B, dof], pos_err, rot_err [B])``."""
    b, k, dof = theta.shape
    use = ok & ((mask != 0).sum(-1) < dof)[:, None]
    use[:, 0] = True
    idx = torch.nonzero(use.reshape(-1))[:, 0]
    row = idx // k
    flat_ok = ok.reshape(-1)[idx]
    th, p2, r2 = posture(ik, theta.reshape(-1, dof)[idx], flat_ok, q[row], goal[row], mask[row], pe.reshape(-1)[idx],
                         re.reshape(-1)[idx])
    dist = torch.full((b * k,), math.inf, dtype=theta.dtype, device=theta.device)
    dist[idx] = torch.where(flat_ok, distance(ik._kin, th, q[row]), math.inf)
    slot = dist.reshape(b, k).argmin(-1)  # 0 where none converged
    where = torch.full((b * k,), -1, dtype=torch.long, device=theta.device)
    where[idx] = torch.arange(idx.numel(), device=theta.device)
    pick = where.reshape(b, k)[torch.arange(b, device=theta.device), slot]
    return th[pick], p2[pick], r2[pick]


def solve_near(ik, target, mask, near, owner: str) -> IKSolution:
    """:meth:`PoseIK.solve` with ``near``: ``q`` is the first seed (on a redundant target refined again with the
    limits held where LM stops at one, :func:`reproject`); an answer from it within ``near_accept`` of ``q`` is taken
    as it is; the other targets refine ``q`` and the whole ``solve_all`` seed list and answer with the converged
    solution nearest to ``q`` (revolute joints moved by 2π towards ``q`` where the limits allow). A redundant target's
    answer then descends to the nearest stationary point (:func:`nearest_posture`)."""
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
    theta, ok, steps, pe, re = reproject(ik, q0, flat, m, (m != 0).sum(-1) < dof)
    seeds = torch.ones_like(steps)
    theta = nearest_copy(robot, theta[:, None], q[:, None])[:, 0]
    accept = ok & (distance(robot, theta, q) <= s.near_accept)
    own = theta.clone(), ok.clone(), pe.clone(), re.clone()
    inside = torch.zeros(n, dtype=torch.bool, device=flat.device)
    rest = torch.nonzero(~accept)[:, 0]
    full = (m[:, 3:] != 0).any(-1)  # any rotation constrained: the domain radius of the rotation features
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
    # the descent's starts: the answer and, where it differs, q's own answer
    own_ok = own[1] & (distance(robot, own[0], theta) > s.separation)
    theta, pe, re = nearest_posture(ik, torch.stack([theta, own[0]], 1), torch.stack([ok, own_ok], 1),
                                    torch.stack([pe, own[2]], 1), torch.stack([re, own[3]], 1), q, flat, m)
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
