"""The torch backend of the pose solver: :mod:`torchik.ik.spec` in batched tensor operations (CPU and CUDA,
float32 and float64), reading the tables of :mod:`torchik.ik.tables` and the geometry of :mod:`torchik.geometry`.

A target's seeds are refined in windows (several at once at small batches, where a step costs the same for 8 rows
as for 1); inside a window a seed stops as soon as a seed earlier in the order has converged, and the answer is the
earliest converged seed, as the specification's one-after-the-other order gives it. Everything here is unchecked:
:class:`torchik.ik.PoseIK` validates at the edge.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import torch
from torch import Tensor

from torchik import geometry
from torchik.geometry import TWO_PI, joint_difference, partial_error, partial_jacobian, pose_error
from torchik.ik import decoupled
from torchik.ik.spec import IKSettings

CHUNK = 4096
"""Targets per chunk of a torch-backend call: bounds its memory (the seed search keeps ``[CHUNK, Q]`` scores, the
LM ``[CHUNK · window, 6, 6]`` systems), whatever the batch."""


class Bounds(NamedTuple):
    """Joint limits and scales in a batch's dtype and device.

    Attributes:
        lower, upper: Limits ``[dof]``.
        wrap: Continuous joints ``[dof]`` (wrapped into ``(upper − 2π, upper]``).
        angular: Revolute and continuous joints ``[dof]`` (compared modulo 2π,
            :func:`torchik.geometry.joint_difference`).
        colscale: ``L`` for prismatic joints, 1 otherwise ``[dof]``.
        any_wrap: Whether any joint is continuous.
        length: ``L``, the arm's reach.
    """

    lower: Tensor
    upper: Tensor
    wrap: Tensor
    angular: Tensor
    colscale: Tensor
    any_wrap: bool
    length: float


def bounds(robot, dtype: torch.dtype, device: torch.device) -> Bounds:
    """The :class:`Bounds` of ``robot`` in ``dtype`` on ``device``."""
    limits = robot.joint_limits.detach().to(dtype=dtype, device=device)
    types = robot.joint_types
    wrap = torch.tensor([t == "continuous" for t in types], device=device)
    prismatic = torch.tensor([t == "prismatic" for t in types], device=device)
    colscale = torch.where(prismatic, robot.reach, 1.0).to(dtype)
    return Bounds(limits[:, 0], limits[:, 1], wrap, ~prismatic, colscale, bool(wrap.any()), float(robot.reach))


def project(theta: Tensor, b: Bounds) -> Tensor:
    """:func:`torchik.geometry.project` onto ``b``'s limits (continuous joints wrapped, then every joint clipped).
    ``[..., dof]``."""
    return geometry.project(theta, b.lower, b.upper, b.wrap if b.any_wrap else None)


def lifted(b: Bounds) -> Bounds:
    """``b`` with the revolute joints' limits lifted: each wrapped into (−π, π] like a continuous joint (the
    specification's Siblings)."""
    rev = b.angular & ~b.wrap
    pi = torch.full_like(b.lower, math.pi)
    return b._replace(lower=torch.where(rev, -pi, b.lower), upper=torch.where(rev, pi, b.upper), wrap=b.wrap | rev,
                      any_wrap=b.any_wrap or bool(rev.any()))


def into_limits(theta: Tensor, b: Bounds) -> Tensor:
    """Revolute joints outside their limits moved by −2π, else +2π, where that lands inside (else left). ``[..., dof]``."""
    rev = b.angular & ~b.wrap

    def inside(x):
        return (x >= b.lower) & (x <= b.upper)

    down, up = theta - TWO_PI, theta + TWO_PI
    moved = torch.where(inside(theta), theta, torch.where(inside(down), down, torch.where(inside(up), up, theta)))
    return torch.where(rev, moved, theta)


def scaled_error(rot, pos, goal, mask, partial, b: Bounds, any_partial: bool) -> Tensor:
    """The specification's error: positions over ``L``; where ``partial``, the target frame, the mask and the swing
    or twist of :func:`torchik.geometry.partial_error`. ``[B, 6]``."""
    err = pose_error(rot, pos, goal)
    err = torch.cat([err[:, :3] / b.length, err[:, 3:]], dim=1)
    if any_partial:
        err = torch.where(partial[:, None], partial_error(goal, rot, mask, err), err)
    return err


def _squares(err: Tensor, length: float) -> tuple[Tensor, Tensor]:
    sq = err * err
    return sq[:, :3].sum(-1) * (length * length), sq[:, 3:].sum(-1)


class Tables(NamedTuple):
    """The solver's seed tables as this backend reads them, prototypes in group order (built in float64 on the CPU by
    :func:`torchik.ik.tables.seed_tables` and :func:`torchik.ik.tables.with_siblings`).

    Attributes:
        feature: Prototype features ``[Q, 9]`` (:func:`torchik.geometry.pose_feature`).
        theta: Prototype joints ``[Q, dof]``.
        pose: Prototype poses ``[Q, 3, 4]``.
        rank_map: The pseudo-inverses that order the candidates ``[Q, dof, 6]``.
        seed_map: The pseudo-inverses that correct the seeds ``[Q, dof, 6]``.
        centres: Group centres ``[G, 9]``.
        radius: Group radii ``[G]``.
        start: First prototype of each group, then ``Q`` ``[G + 1]``.
        restarts: Uniform joint vectors ``[R, dof]``.
        sibling: The other solutions of each prototype's own pose ``[Q, S, dof]`` (``S = 0`` until built).
        sibling_ok: Which sibling slots hold one ``[Q, S]``.
    """

    feature: Tensor
    theta: Tensor
    pose: Tensor
    rank_map: Tensor
    seed_map: Tensor
    centres: Tensor
    radius: Tensor
    start: Tensor
    restarts: Tensor
    sibling: Tensor
    sibling_ok: Tensor

    def to(self, dtype: torch.dtype, device: torch.device) -> "Tables":
        """The tables in ``dtype`` (floating-point ones) on ``device``."""
        return Tables(*(t.to(device=device, dtype=dtype if t.is_floating_point() else t.dtype) for t in self))


class Rows(NamedTuple):
    """Result of :func:`lm_rows` per row: final joints, convergence, steps taken, errors (m, rad)."""

    theta: Tensor
    converged: Tensor
    steps: Tensor
    pos_err: Tensor
    rot_err: Tensor


def final_error(robot, theta, goal, mask, partial, b: Bounds, any_partial: bool) -> tuple[Tensor, Tensor]:
    """Constrained position (m) and rotation (rad) errors of ``theta [B, dof]``."""
    if theta.shape[0] == 0:
        return theta.new_zeros(0), theta.new_zeros(0)
    pose = robot.fk_pose(theta, check_finite=False)
    err = scaled_error(pose[:, :3, :3], pose[:, :3, 3], goal, mask, partial, b, any_partial)
    ep2, er2 = _squares(err, b.length)
    return ep2.sqrt(), er2.sqrt()


def lm_rows(
    robot, theta: Tensor, goal: Tensor, mask: Tensor, partial: Tensor, b: Bounds, s: IKSettings, *, stall: bool,
    group: Tensor | None = None, order: Tensor | None = None, max_iter: int | None = None, tol2: float | None = None,
    rot_tol2: float | None = None, damping: float | None = None,
) -> Rows:
    """Bounded LM of the specification from every row of ``theta [N, dof]`` (projected) towards ``goal [N, 4, 4]``.

    With ``group [N]`` and ``order [N]`` (seed index within its target), a row stops once a row of its group with a
    lower order has converged (it can no longer be the answer; its steps are then meaningless). ``max_iter``,
    ``tol2``, ``rot_tol2`` and ``damping`` override the settings (the polish of :meth:`PoseIK.forward`).
    """
    n, dof = theta.shape
    max_iter = s.max_iter if max_iter is None else max_iter
    tol = s.position_tol(b.length)
    tol2 = tol * tol if tol2 is None else tol2
    rot_tol2 = s.rot_tol**2 if rot_tol2 is None else rot_tol2
    damping = s.damping if damping is None else damping
    any_partial = bool(partial.any()) if n else False
    out = theta.clone()
    converged = torch.zeros(n, dtype=torch.bool, device=theta.device)
    steps = torch.zeros(n, dtype=torch.long, device=theta.device)
    index = torch.arange(n, device=theta.device)
    work, g, m, p = theta, goal, mask, partial
    grp, rank = group, order
    best = None
    if group is not None:
        best = torch.full((int(group.max()) + 1 if n else 1,), n + 1 << 20, dtype=torch.long, device=theta.device)
    history = theta.new_full((n, max_iter + 1), math.inf)
    window = s.stall_window
    eye = torch.eye(6, dtype=theta.dtype, device=theta.device)
    for it in range(max_iter + 1):
        if index.numel() == 0:
            break
        pose, jac = robot.pose_and_jacobian(work, check_finite=False)
        err = scaled_error(pose[:, :3, :3], pose[:, :3, 3], g, m, p, b, any_partial)
        ep2, er2 = _squares(err, b.length)
        done = (ep2 <= tol2) & (er2 <= rot_tol2)
        ended = done.clone()
        if it == max_iter:
            ended[:] = True
        else:
            total = (err * err).sum(-1)
            history[index, it] = total
            if stall and it > window:
                hist = history[index]
                old = hist[:, : it - window + 1].amin(-1)
                recent = hist[:, it - window + 1 : it + 1].amin(-1)
                ended |= recent > s.stall_factor * old
            lam = s.error_damping * total + damping
            scale = b.colscale
            jac = torch.cat([jac[:, :3] / b.length, jac[:, 3:]], dim=1) * scale
            if any_partial:
                jac = torch.where(p[:, None, None], partial_jacobian(g, pose[:, :3, :3], m, jac), jac)
            gram = jac @ jac.transpose(-1, -2) + lam[:, None, None] * eye
            chol, info = torch.linalg.cholesky_ex(gram)
            x = torch.cholesky_solve(err[..., None], chol)
            dq = (jac.transpose(-1, -2) @ x)[..., 0] * scale
            bad = (info != 0) | ~torch.isfinite(dq).all(-1)
            ended |= bad & ~done
        if best is not None:
            hit = done
            if bool(hit.any()):
                best.scatter_reduce_(0, grp[hit], rank[hit], reduce="amin")
            ended |= rank > best[grp]
        if bool(ended.any()):
            fin = index[ended]
            out[fin] = work[ended]
            converged[fin] = done[ended]
            steps[fin] = it
            keep = ~ended
            index, work, g, m, p = index[keep], work[keep], g[keep], m[keep], p[keep]
            if grp is not None:
                grp, rank = grp[keep], rank[keep]
            if it == max_iter or index.numel() == 0:
                break
            dq = dq[keep]
        work = project(work + dq, b)
    pos_err, rot_err = final_error(robot, out, goal, mask, partial, b, any_partial)
    return Rows(out, converged, steps, pos_err, rot_err)


def features(goal: Tensor, mask: Tensor, t: Tables, length: float) -> tuple[Tensor, Tensor, Tensor]:
    """What the seed order compares (the spec's Seed order, step 1): ``(feat [B, F], cols [B, F], proto [Q, F])``, the
    targets' features, which of them each target constrains (1) and the prototypes' features.

    A target with its whole rotation constrained, or the twist about one axis
    (:func:`torchik.geometry.rotation_mode`), compares the 9-D pose feature; one with none of it the position; one
    with a free spin about axis ``k`` (a swing) its position and that axis, ``length · r_k``. ``F`` is 9, or 12 when
    a target swings (the tool z axis appended: ``length`` times the third column of the prototypes' stored poses).
    """
    feat = geometry.pose_feature(goal, length)
    mode, axis = geometry.rotation_mode(mask)
    nine = (mode == geometry.TWIST) | (mask[:, 3:] != 0).all(-1)
    position = torch.tensor([1.0] * 3 + [0.0] * 6, dtype=feat.dtype, device=feat.device)
    swing = mode == geometry.SWING
    if not bool(swing.any()):
        return feat, torch.where(nine[:, None], 1.0, position), t.feature
    feat = torch.cat([feat, length * goal[:, :3, 2]], dim=1)
    proto = torch.cat([t.feature, length * t.pose[:, :, 2]], dim=1)
    block = torch.arange(12, device=feat.device) // 3  # 0 position, 1 r1, 2 r2, 3 r3
    cols = (block == 0) | ((block < 3) & nine[:, None]) | (swing[:, None] & (block == axis[:, None] + 1))
    return feat, cols.to(feat.dtype), proto


def nearest(feat: Tensor, proto: Tensor, k: int, cols: Tensor) -> tuple[Tensor, Tensor]:
    """The ``k`` nearest prototypes of each row (exact squared distance, ties to the lower index), nearest first.

    Row ``i`` compares the features where ``cols [B, F]`` is 1 (:func:`features`). A matrix product ranks all
    prototypes; the best ``k + 8`` are then re-scored exactly, so rounding in ``|c|² − 2 x·c`` cannot reorder them.
    Rows go in chunks of at most :data:`CHUNK` and ``2²⁰ / (k + 8)`` (the exact scores hold ``[rows, k + 8, F]``).
    """
    q = proto.shape[0]
    pick = min(q, k + 8)
    rows = max(1, min(CHUNK, (1 << 20) // pick))
    out_i, out_d = [], []
    for lo in range(0, feat.shape[0], rows):
        x, mask = feat[lo : lo + rows], cols[lo : lo + rows]
        xm = x * mask
        score = (proto * proto) @ mask.t()  # [Q, b]: |c|² over each row's features
        score = score.t() - 2.0 * xm @ proto.t()
        cand = torch.topk(score, pick, dim=-1, largest=False, sorted=False).indices
        exact = (((x[:, None] - proto[cand]) * mask[:, None]) ** 2).sum(-1)
        cand, order = torch.sort(cand, dim=-1)
        exact = exact.gather(1, order)
        d, o = torch.sort(exact, dim=-1, stable=True)
        out_i.append(cand.gather(1, o)[:, :k])
        out_d.append(d[:, :k])
    return torch.cat(out_i), torch.cat(out_d)


def proto_error(goal: Tensor, t: Tables, k: Tensor, mask: Tensor, partial: Tensor, b: Bounds) -> Tensor:
    """Scaled, masked errors from prototypes ``k [B, M]`` to their targets, in the base frame. ``[B, M, 6]``."""
    bsz, m = k.shape
    pose = t.pose[k].reshape(-1, 3, 4)
    g = goal.repeat_interleave(m, dim=0)
    err = pose_error(pose[:, :, :3], pose[:, :, 3], g)
    err = torch.cat([err[:, :3] / b.length, err[:, 3:]], dim=1)
    part = partial.repeat_interleave(m)
    if bool(partial.any()):
        mk = mask.repeat_interleave(m, dim=0)
        err = torch.where(part[:, None], geometry.from_target_frame(g, mk, partial_error(g, pose[:, :, :3], mk, err)),
                          err)
    return err.reshape(bsz, m, 6)


def corrected(t: Tables, k: Tensor, err: Tensor) -> Tensor:
    """Seeds ``θ_k + seed_map_k e_k``. ``k [B, M], err [B, M, 6] -> [B, M, dof]``."""
    return t.theta[k] + (t.seed_map[k] @ err[..., None])[..., 0]


class Candidates(NamedTuple):
    """A target's first seeds: the nearest prototypes in tried order, their errors, the nearest distance."""

    by_distance: Tensor  # [B, top], nearest first
    near: Tensor  # [B, top]
    err: Tensor  # [B, top, 6]
    nearest_d2: Tensor  # [B]
    feat: Tensor  # [B, F] (:func:`features`)
    cols: Tensor  # [B, F]
    proto: Tensor  # [Q, F]


def candidates(goal: Tensor, mask: Tensor, partial: Tensor, t: Tables, b: Bounds, s: IKSettings) -> Candidates:
    """Step 1 of the seed order: the ``top_seeds`` nearest prototypes, ordered by their correction's length."""
    feat, cols, proto = features(goal, mask, t, b.length)
    top = min(s.top_seeds, t.feature.shape[0])
    near, dist = nearest(feat, proto, top, cols)
    err = proto_error(goal, t, near, mask, partial, b)
    length2 = ((t.rank_map[near] @ err[..., None])[..., 0] ** 2).sum(-1)
    order = torch.sort(length2, dim=-1, stable=True).indices
    by_distance = near
    near = near.gather(1, order)
    err = err.gather(1, order[..., None].expand(-1, -1, 6))
    return Candidates(by_distance, near, err, dist[:, 0], feat, cols, proto)


def solve_all(robot, goal, mask, partial, t: Tables, b: Bounds, s: IKSettings, limit: int, cap: int) -> tuple:
    """``solve_all`` (the spec's solve_all): the first ``limit`` solutions (at most the number of seeds) in the order
    found, ``(theta [B, S, dof] (NaN past the solutions), valid [B, S], steps, pos_err, rot_err [B, S], seeds refined
    [B], LM steps spent [B], nearest squared feature distance [B])``. ``cap``: the answers that end a full pose's
    search (:func:`torchik.ik.tables.branch_count`; 0: no cap)."""
    c = candidates(goal, mask, partial, t, b, s)
    bsz, dof = goal.shape[0], t.theta.shape[1]
    n = min(s.sibling_sources, c.by_distance.shape[1])
    slots = t.sibling.shape[1]
    twins = s.twin_radius > 0 and n > 0 and dof <= 6 and slots > 0  # a redundant arm has no isolated answers
    flips = s.wrist_flips and n > 0 and 3 <= dof <= 6 and slots > 0 and bool(b.angular[-3:].all())
    links, order, dec = decoupled.geometry(robot) if s.decouple else (None, None, decoupled.no_decoupling())
    lead = decoupled.SEEDS if dec.used else 0
    total = lead + (n + (s.twin_radius > 0) + s.wrist_flips) * slots + s.all_seeds
    dev = goal.device
    theta = goal.new_zeros(bsz, total, dof)
    ok = torch.zeros(bsz, total, dtype=torch.bool, device=dev)
    new = torch.zeros_like(ok)  # the distinct converged answers, inside the limits or not, in the order found
    steps = torch.zeros(bsz, total, dtype=torch.long, device=dev)
    refined = torch.zeros(bsz, dtype=torch.long, device=dev)
    kept = torch.zeros(bsz, dtype=torch.long, device=dev)
    failed = torch.zeros(bsz, dtype=torch.long, device=dev)  # consecutive failures of the seeds after the first source
    answers = torch.zeros(bsz, dtype=torch.long, device=dev)  # distinct answers found, inside the limits or not
    reachable = goal[:, :3, 3].norm(dim=-1) <= b.length
    free = lifted(b)
    first = lead + (slots if n else 0)  # the decoupled seeds and the first source's slots
    done = torch.zeros(bsz, dtype=torch.bool, device=dev)  # every solution found (the exact decoupling)

    def refine_slot(m: int, run: Tensor, skip: bool = True, capped: bool = True) -> None:
        start = theta[:, m]
        run = run & (kept < limit) & ~done
        if cap and capped:  # a partial target has a continuum of solutions, not branches
            run = run & ((answers < cap) | partial)
        if s.fail_streak:  # an odd number of answers is not all of them
            run = run & ((failed < s.fail_streak) | (answers % 2 == 1))
        if m and skip:
            gap = joint_difference(start[:, None], theta[:, :m], b.angular).abs().amax(-1)
            run = run & ~((gap <= s.skip_radius) & new[:, :m]).any(-1)
        if not bool(run.any()):
            return
        refined.add_(run.long())
        r = lm_rows(robot, start[run], goal[run], mask[run], partial[run], free, s, stall=True)
        x = into_limits(r.theta, b)
        good = r.converged & ((x >= b.lower) & (x <= b.upper)).all(-1)
        fresh = r.converged
        if m:
            gap = joint_difference(x[:, None], theta[run, :m], b.angular).abs().amax(-1)
            fresh = fresh & ~((gap <= s.separation) & new[run, :m]).any(-1)
        theta[run, m], ok[run, m], steps[run, m], new[run, m] = x, good, r.steps, fresh
        kept[run] += (fresh & good).long()
        answers[run] += fresh.long()
        if m >= first:  # a later source's sibling or an ordinary seed, of a full-pose target
            failed[run] = torch.where(r.converged | partial[run], 0, failed[run] + 1)

    if dec.used:  # the decoupling's closed-form seeds, never skipped (two may lie close)
        seed, use = decoupled.seeds(goal, links, order, dec)
        theta[:, :lead] = project(seed, free)  # wrapped: a joint at 0 steps stays as seeded
        use = use & ~partial[:, None] & reachable[:, None]
        for j in range(lead):  # only a set cap: the count of a table's siblings can fall short of the pose's answers
            refine_slot(j, use[:, j], skip=False, capped=s.branches > 0)
        if dec.exact:  # every solution of a full pose: nothing else to search
            done = ~partial
    for ci in range(n):
        k = c.by_distance[:, ci]
        m0 = lead + ci * slots
        sib = t.sibling[k]
        run = t.sibling_ok[k] & reachable[:, None]
        if ci:
            run = run & ~match(theta[:, :m0], new[:, :m0], sib, run, b)
        theta[:, m0 : m0 + slots] = sib
        for j in range(slots):
            refine_slot(m0 + j, run[:, j])
    m0 = lead + n * slots

    def first_answers(end: int) -> tuple[Tensor, Tensor]:
        """The first `slots` answers among seeds [0, end), in the order found: (whether there is one, θ)."""
        front = torch.sort((~new[:, :end]).to(torch.uint8), dim=1, stable=True).indices[:, :slots]
        return new[:, :end].gather(1, front), theta[:, :end].gather(1, front[..., None].expand(-1, -1, dof))

    if twins:  # each of the first answers with its twin across a fold
        has, base = first_answers(m0)
        seed, use = twin_seeds(robot, base.reshape(-1, dof), goal.repeat_interleave(base.shape[1], 0), free,
                               s.twin_radius)
        width = base.shape[1]
        theta[:, m0 : m0 + width] = seed.reshape(bsz, width, dof)
        use = use.reshape(bsz, width) & has & ~partial[:, None] & reachable[:, None]
        for j in range(width):
            refine_slot(m0 + j, use[:, j], skip=False)
    if s.twin_radius > 0:
        m0 += slots
    if flips:  # each of the first answers with its wrist flipped
        has, seed = first_answers(m0)
        seed[..., -3] += math.pi
        seed[..., -2] = -seed[..., -2]
        seed[..., -1] += math.pi
        width = seed.shape[1]
        theta[:, m0 : m0 + width] = project(seed, free)  # a + π may lie past a continuous joint's window
        use = has & ~partial[:, None] & reachable[:, None]
        for j in range(width):
            refine_slot(m0 + j, use[:, j])
    if s.wrist_flips:
        m0 += slots
    if s.all_seeds:
        every = torch.arange(bsz, device=dev)
        theta[:, m0:] = seeds_at(c, every, 0, s.all_seeds, goal, mask, partial, t, b, s, {})
        for j in range(s.all_seeds):
            refine_slot(m0 + j, reachable)
    solution = new & ok  # the first `limit` of them, in the order found
    width = max(1, min(limit, total))
    front = torch.sort((~solution).to(torch.uint8), dim=1, stable=True).indices[:, :width]
    valid = solution.gather(1, front)
    picked = torch.where(valid[..., None], theta.gather(1, front[..., None].expand(-1, -1, dof)), float("nan"))
    iters = torch.where(valid, steps.gather(1, front), 0)
    pos_err = torch.full((bsz, width), float("nan"), dtype=goal.dtype, device=dev)
    rot_err = pos_err.clone()
    rows, cols = valid.nonzero(as_tuple=True)
    if rows.numel():
        pt = partial[rows]
        pos_err[rows, cols], rot_err[rows, cols] = final_error(robot, picked[rows, cols], goal[rows], mask[rows], pt, b,
                                                               bool(pt.any()))
    return picked, valid, iters, pos_err, rot_err, refined, steps.sum(-1), c.nearest_d2


TWIN_STEP = 1e-3
"""ε of the twin seeds' second difference (:func:`torchik.ik._compiled.branches.twin_seed`, the same rule)."""


def twin_seeds(robot, theta: Tensor, goal: Tensor, b: Bounds, radius: float) -> tuple[Tensor, Tensor]:
    """The twin seed of each answer ``theta [N, dof]`` of ``goal [N, 4, 4]`` (the spec's solve_all, Twins; the rule
    of :func:`torchik.ik._compiled.branches.twin_seed`) and whether it is to be tried (``|δ| <= radius``):
    ``(seed [N, dof], use [N])``."""
    pose, jac = robot.pose_and_jacobian(theta, check_finite=False)
    jac = torch.cat([jac[:, :3] / b.length, jac[:, 3:]], dim=1) * b.colscale
    values, vectors = torch.linalg.eigh(jac.transpose(-1, -2) @ jac)
    v = vectors[..., 0]
    sigma = values[:, 0].clamp_min(0.0).sqrt()
    w = v * b.colscale
    ones = torch.ones(theta.shape[0], 6, dtype=theta.dtype, device=theta.device)
    plain = torch.zeros(theta.shape[0], dtype=torch.bool, device=theta.device)
    # e(θ) is within the tolerances, not zero: at ε = 1e-3 its 2 e(θ) / ε² would bias h by up to 2
    h = 2.0 * scaled_error(pose[:, :3, :3], pose[:, :3, 3], goal, ones, plain, b, False) / (TWIN_STEP * TWIN_STEP)
    for sign in (1.0, -1.0):
        p = robot.fk_pose(theta + sign * TWIN_STEP * w, check_finite=False)
        h = h - scaled_error(p[:, :3, :3], p[:, :3, 3], goal, ones, plain, b, False) / (TWIN_STEP * TWIN_STEP)
    uh = ((jac @ v[..., None])[..., 0] / sigma[:, None] * h).sum(-1)
    use = (sigma > 0) & (uh.abs() * radius >= 2.0 * sigma)
    delta = torch.where(use, -2.0 * sigma / torch.where(use, uh, 1.0), 0.0)
    return theta + delta[:, None] * w, use


def match(found_theta: Tensor, found: Tensor, sibling: Tensor, valid: Tensor, b: Bounds) -> Tensor:
    """The siblings ``[B, S, dof]`` claimed by the answers found (``found_theta [B, m, dof]`` where ``found``): the
    closest (answer, sibling) pair first (squared joint distance, modulo 2π for angular joints, prismatic ones in
    reaches), then the closest of the rest, each answer and each valid sibling once. ``[B, S]`` bool."""
    bsz, slots = valid.shape
    d = joint_difference(found_theta[:, :, None], sibling[:, None], b.angular) / b.colscale
    gap = torch.where(found[:, :, None] & valid[:, None], (d * d).sum(-1), math.inf)
    claimed = torch.zeros_like(valid)
    rows = torch.arange(bsz, device=valid.device)
    for _ in range(min(found_theta.shape[1], slots)):
        best, idx = gap.reshape(bsz, -1).min(-1)
        hit = torch.isfinite(best)
        if not bool(hit.any()):
            break
        r, f, j = rows[hit], idx[hit] // slots, idx[hit] % slots
        claimed[r, j] = True
        gap[r, f, :] = math.inf
        gap[r, :, j] = math.inf
    return claimed


def seeds_at(c: Candidates, rows: Tensor, lo: int, hi: int, goal, mask, partial, t: Tables, b: Bounds,
             s: IKSettings, cache: dict) -> Tensor:
    """Seeds ``lo .. hi − 1`` of the order for targets ``rows``, projected. ``[len(rows), hi − lo, dof]``."""
    top = c.near.shape[1]
    count = min(s.max_seeds, t.feature.shape[0])
    parts = []
    if lo < top:
        a = min(hi, top)
        parts.append(corrected(t, c.near[rows, lo:a], c.err[rows, lo:a]))
    if hi > top and lo < count:
        a, z = max(lo, top), min(hi, count)
        need = [int(r) for r in rows.tolist() if int(r) not in cache]
        if need:
            idx = torch.tensor(need, device=rows.device)
            rank = nearest(c.feat[idx], c.proto, count, c.cols[idx])[0]
            for r, line in zip(need, rank):
                cache[r] = line
        k = torch.stack([cache[int(r)][a:z] for r in rows.tolist()])
        err = proto_error(goal[rows], t, k, mask[rows], partial[rows], b)
        parts.append(corrected(t, k, err))
    if hi > count:
        a, z = max(lo, count) - count, hi - count
        parts.append(t.restarts[a:z][None].expand(rows.numel(), -1, -1))
    return project(torch.cat(parts, dim=1), b)


def windows(batch: int, total: int) -> list[tuple[int, int]]:
    """Seed windows ``[lo, hi)``: the first holds ``clamp(256 // batch, 1, 8)`` seeds, then 4, 16, 64 cumulative, then
    the rest in windows of 64 (the answer does not depend on them, only the time does)."""
    first = max(1, min(8, 256 // max(batch, 1)))
    edges = [first] + [e for e in (4, 16, 64) if e > first]
    while edges[-1] < total:
        edges.append(edges[-1] + 64)
    out, lo = [], 0
    for hi in edges:
        hi = min(hi, total)
        if hi > lo:
            out.append((lo, hi))
            lo = hi
    return out


class Solved(NamedTuple):
    theta: Tensor
    converged: Tensor
    nearest_d2: Tensor
    iterations: Tensor
    seeds: Tensor
    pos_err: Tensor
    rot_err: Tensor


def solve(robot, goal: Tensor, mask: Tensor, partial: Tensor, t: Tables, b: Bounds, s: IKSettings) -> Solved:
    """:meth:`PoseIK.solve` of flat targets ``goal [B, 4, 4]`` (one chunk), per the specification."""
    bsz, dof = goal.shape[0], t.theta.shape[1]
    c = candidates(goal, mask, partial, t, b, s)
    total = min(s.max_seeds, t.feature.shape[0]) + t.restarts.shape[0]
    theta = project(corrected(t, c.near[:, :1], c.err[:, :1])[:, 0], b)
    converged = torch.zeros(bsz, dtype=torch.bool, device=goal.device)
    iterations = torch.zeros(bsz, dtype=torch.long, device=goal.device)
    seeds = torch.zeros(bsz, dtype=torch.long, device=goal.device)
    reachable = goal[:, :3, 3].norm(dim=-1) <= b.length
    pending = torch.nonzero(reachable)[:, 0]
    cache: dict = {}
    for lo, hi in windows(bsz, total):
        if pending.numel() == 0:
            break
        w = hi - lo
        start = seeds_at(c, pending, lo, hi, goal, mask, partial, t, b, s, cache)
        group = torch.arange(pending.numel(), device=goal.device).repeat_interleave(w)
        order = torch.arange(w, device=goal.device).repeat(pending.numel())
        rows = lm_rows(
            robot, start.reshape(-1, dof), goal[pending].repeat_interleave(w, 0), mask[pending].repeat_interleave(w, 0),
            partial[pending].repeat_interleave(w), b, s, stall=True, group=group, order=order,
        )
        ok = rows.converged.reshape(-1, w)
        hit = ok.any(-1)
        first = torch.where(hit, ok.to(torch.uint8).argmax(-1), w - 1)
        upto = torch.arange(w, device=goal.device)[None] <= first[:, None]
        iterations[pending] += (rows.steps.reshape(-1, w) * upto).sum(-1)
        seeds[pending] += upto.sum(-1)
        final = rows.theta.reshape(-1, w, dof)
        pick = final[torch.arange(pending.numel(), device=goal.device), first]
        if lo == 0:
            theta[pending] = torch.where(hit[:, None], pick, final[:, 0])
        else:
            theta[pending] = torch.where(hit[:, None], pick, theta[pending])
        converged[pending] = hit
        pending = pending[~hit]
    pos_err, rot_err = final_error(robot, theta, goal, mask, partial, b, bool(partial.any()))
    return Solved(theta, converged, c.nearest_d2, iterations, seeds, pos_err, rot_err)


def refine(robot, seeds: Tensor, goal, mask, partial, b: Bounds, s: IKSettings, *, stall: bool,
           use: Tensor | None = None) -> Rows:
    """Every seed ``seeds [B, M, dof]`` refined on its own (targets beyond the reach, and seeds with ``use [B, M]``
    False: the projected seed, not converged)."""
    bsz, m, dof = seeds.shape
    flat = project(seeds.reshape(-1, dof), b)
    g = goal.repeat_interleave(m, 0)
    mk = mask.repeat_interleave(m, 0)
    pt = partial.repeat_interleave(m)
    reachable = g[:, :3, 3].norm(dim=-1) <= b.length
    if use is not None:
        reachable &= use.reshape(-1)
    theta = flat.clone()
    ok = torch.zeros(flat.shape[0], dtype=torch.bool, device=flat.device)
    steps = torch.zeros(flat.shape[0], dtype=torch.long, device=flat.device)
    if bool(reachable.any()):
        r = lm_rows(robot, flat[reachable], g[reachable], mk[reachable], pt[reachable], b, s, stall=stall)
        theta[reachable], ok[reachable], steps[reachable] = r.theta, r.converged, r.steps
    pos_err, rot_err = final_error(robot, theta, g, mk, pt, b, bool(pt.any()))
    shape = (bsz, m)
    return Rows(theta.reshape(bsz, m, dof), ok.reshape(shape), steps.reshape(shape), pos_err.reshape(shape),
                rot_err.reshape(shape))
