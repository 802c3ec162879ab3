"""The torch backend of the pose solver: :mod:`torchik.ik.spec` in batched tensor operations (CPU and CUDA,
float32 and float64), and the pieces both backends share: the seed tables, the joint bounds and the selection of
distinct solutions.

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

from torchik.ik.spec import IKSettings

TWO_PI = 2 * math.pi
CHUNK = 4096
"""Targets per chunk of a torch-backend call: bounds its memory (the seed search keeps ``[CHUNK, Q]`` scores, the
LM ``[CHUNK · window, 6, 6]`` systems), whatever the batch."""


class Bounds(NamedTuple):
    """Joint limits and scales in a batch's dtype and device.

    Attributes:
        lower, upper: Limits ``[dof]``.
        wrap: Continuous joints ``[dof]`` (wrapped into ``(upper − 2π, upper]``).
        angular: Revolute and continuous joints ``[dof]`` (compared modulo 2π by :func:`distinct`).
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
    """Wrap continuous joints into ``(upper − 2π, upper]`` and clip every joint to its limits. ``[..., dof]``."""
    if b.any_wrap:
        theta = torch.where(b.wrap, b.upper - torch.remainder(b.upper - theta, TWO_PI), theta)
    return torch.clamp(theta, b.lower, b.upper)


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


_AXIAL_ROW, _AXIAL_COL = (2, 0, 1), (1, 2, 0)


def rotation_log(rot: Tensor) -> Tensor:
    """Rotation vector (axis times angle in [0, π]) of rotation matrices ``[B, 3, 3] -> [B, 3]``.

    From the skew part of ``R``, whose axial vector is ``2 sin φ · axis``, and the trace ``1 + 2 cos φ``. Exact except
    at φ = π, where the skew part vanishes: a seed upside down from its target fails and the next one is tried.
    """
    v = (rot - rot.transpose(-1, -2))[:, _AXIAL_ROW, _AXIAL_COL]
    sin2 = v.norm(dim=-1, keepdim=True)
    cos2 = rot.diagonal(dim1=-2, dim2=-1).sum(-1, keepdim=True) - 1.0
    return v * (torch.atan2(sin2, cos2) / sin2.clamp_min(torch.finfo(rot.dtype).tiny))


def pose_error(rot: Tensor, pos: Tensor, goal: Tensor) -> Tensor:
    """Unscaled base-frame error ``[p* − p; log(R* Rᵀ)]`` of poses ``(rot [B, 3, 3], pos [B, 3])``. ``[B, 6]``."""
    return torch.cat([goal[:, :3, 3] - pos, rotation_log(goal[:, :3, :3] @ rot.transpose(-1, -2))], dim=-1)


def to_target_frame(goal: Tensor, mask: Tensor, vec: Tensor) -> Tensor:
    """Rows of ``vec [B, 6, ...]`` rotated into the target frame by ``R*ᵀ`` and masked (``mask [B, 6]``)."""
    rt = goal[:, :3, :3].transpose(-1, -2)
    extra = vec.ndim - 2
    r = rt.reshape(*rt.shape, *([1] * extra))
    top = (r * vec[:, None, :3]).sum(2)
    bottom = (r * vec[:, None, 3:]).sum(2)
    return torch.cat([top, bottom], dim=1) * mask.reshape(*mask.shape, *([1] * extra))


def scaled_error(rot, pos, goal, mask, partial, b: Bounds, any_partial: bool) -> Tensor:
    """The specification's error: positions over ``L``, the target frame and the mask where ``partial``. ``[B, 6]``."""
    err = pose_error(rot, pos, goal)
    err = torch.cat([err[:, :3] / b.length, err[:, 3:]], dim=1)
    if any_partial:
        err = torch.where(partial[:, None], to_target_frame(goal, mask, err), err)
    return err


def _squares(err: Tensor, length: float) -> tuple[Tensor, Tensor]:
    sq = err * err
    return sq[:, :3].sum(-1) * (length * length), sq[:, 3:].sum(-1)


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
                jac = torch.where(p[:, None, None], to_target_frame(g, m, jac), jac)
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


class Tables(NamedTuple):
    """The solver's seed tables (float64 CPU tensors), prototypes in group order; see :func:`seed_tables`."""

    feature: Tensor  # [Q, 9]
    theta: Tensor  # [Q, dof]
    pose: Tensor  # [Q, 3, 4]
    rank_map: Tensor  # [Q, dof, 6]
    seed_map: Tensor  # [Q, dof, 6]
    centres: Tensor  # [G, 9]
    radius: Tensor  # [G]
    start: Tensor  # [G + 1]
    restarts: Tensor  # [R, dof]
    sibling: Tensor  # [Q, S, dof]
    sibling_ok: Tensor  # [Q, S]
    sibling_map: Tensor  # [Q, S, dof, 6]

    def to(self, dtype: torch.dtype, device: torch.device) -> "Tables":
        return Tables(*(t.to(device=device, dtype=dtype if t.is_floating_point() else t.dtype) for t in self))


GROUP_SIZE = 16
"""Prototypes per group of the compiled nearest-prototype search (UR5, 2048 prototypes: about 320 of them and the
128 group centres are scanned per query instead of all 2048)."""


def seed_tables(robot, feature: Tensor, theta: Tensor, restarts: Tensor, s: IKSettings, seed: int) -> Tables:
    """The tables both backends read, from prototype features ``[Q, 9]`` and joints ``[Q, dof]`` (float64 CPU).

    Each prototype keeps its θ, its pose and two damped pseudo-inverses of its scaled Jacobian (the local linear model
    ``θ ≈ θ_k + J_k⁺ e`` of the inverse map around it), with λ = ``rank_damping`` and ``seed_damping``: the first
    orders the candidates (in scaled joint units), the second corrects the seed. For the compiled search the
    prototypes are grouped by K-means (Q / :data:`GROUP_SIZE` groups, seeded by ``seed``) and stored group by group.
    """
    from torchik.quantizers import KMeans

    q = feature.shape[0]
    groups = max(1, q // GROUP_SIZE)
    if groups > 1:
        labels = KMeans(groups, max_iter=20, seed=seed).fit(feature).labels_.cpu()
    else:
        labels = torch.zeros(q, dtype=torch.long)
    perm = torch.sort(labels, stable=True).indices
    labels, feature, theta = labels[perm], feature[perm].contiguous(), theta[perm].contiguous()
    start = torch.searchsorted(labels, torch.arange(groups + 1))
    centres = torch.zeros(groups, feature.shape[1], dtype=feature.dtype)
    radius = torch.zeros(groups, dtype=feature.dtype)
    for k in range(groups):
        member = feature[start[k] : start[k + 1]]
        if len(member):
            centres[k] = member.mean(0)
            radius[k] = (member - centres[k]).norm(dim=-1).max()
    radius = radius * (1 + 1e-12) + 1e-300  # a strict upper bound despite rounding
    b = bounds(robot, torch.float64, torch.device("cpu"))
    pose, jac = robot.to(dtype=torch.float64, device="cpu").pose_and_jacobian(theta, check_finite=False)
    jac = torch.cat([jac[:, :3] / b.length, jac[:, 3:]], dim=1) * b.colscale
    jt = jac.transpose(-1, -2)
    gram = jac @ jt
    eye = torch.eye(6, dtype=torch.float64)
    rank_map = jt @ torch.linalg.inv(gram + s.rank_damping * eye)
    seed_map = _seed_maps(robot, theta, b, s)
    q, dof = theta.shape
    empty = Tables(
        feature, theta, pose[:, :3].contiguous(), rank_map, seed_map, centres, radius, start, restarts,
        theta.new_zeros(q, 0, dof), torch.zeros(q, 0, dtype=torch.bool), theta.new_zeros(q, 0, dof, 6),
    )
    return empty


def with_siblings(robot, t: Tables, s: IKSettings) -> Tables:
    """``t`` with its sibling table (:func:`sibling_table`) and the siblings' seed maps (float64 CPU)."""
    b = bounds(robot, torch.float64, torch.device("cpu"))
    q, dof = t.theta.shape
    sibling, ok = sibling_table(robot, t, b, s)
    smap = _seed_maps(robot, sibling.reshape(-1, dof), b, s).reshape(q, -1, dof, 6)
    return t._replace(sibling=sibling, sibling_ok=ok, sibling_map=smap)


def _seed_maps(robot, theta: Tensor, b: Bounds, s: IKSettings) -> Tensor:
    """``S Jᵀ (J Jᵀ + seed_damping I)⁻¹`` of the scaled Jacobian at each row of ``theta [N, dof]``. ``[N, dof, 6]``."""
    _, jac = robot.to(dtype=torch.float64, device="cpu").pose_and_jacobian(theta, check_finite=False)
    jac = torch.cat([jac[:, :3] / b.length, jac[:, 3:]], dim=1) * b.colscale
    jt = jac.transpose(-1, -2)
    eye = torch.eye(6, dtype=theta.dtype)
    return b.colscale[:, None] * (jt @ torch.linalg.inv(jac @ jt + s.seed_damping * eye))


def sibling_table(robot, t: Tables, b: Bounds, s: IKSettings) -> tuple[Tensor, Tensor]:
    """The other solutions of each prototype's own pose: ``(sibling [Q, S, dof], ok [Q, S])``, own θ first.

    Built on the torch backend in float64 (the same table whatever is installed), with the revolute joints' limits
    lifted (:func:`lifted`): the prototype's θ and its first ``max(all_seeds, 32)`` ordinary seeds refined towards its
    pose; then, twice, the siblings of its ``sibling_neighbours`` nearest prototypes refined towards its pose too;
    distinct modulo 2π, at most ``siblings``. Then moved :func:`into_limits`, and kept where no joint lies more than
    ``sibling_margin`` beyond its limits.
    """
    limits, b = b, lifted(b)
    q, dof = t.theta.shape
    goal = torch.zeros(q, 4, 4, dtype=t.theta.dtype)
    goal[:, :3] = t.pose
    goal[:, 3, 3] = 1.0
    mask = torch.ones(q, 6, dtype=t.theta.dtype)
    partial = torch.zeros(q, dtype=torch.bool)
    slots = s.siblings

    def collect(seeds, known=None, known_ok=None):
        out_t, out_ok = [], []
        for lo in range(0, q, 1024):
            hi = min(q, lo + 1024)
            r = refine(robot, seeds[lo:hi], goal[lo:hi], mask[lo:hi], partial[lo:hi], b, s, stall=True)
            theta, ok = r.theta, r.converged
            if known is not None:
                theta = torch.cat([known[lo:hi], theta], 1)
                ok = torch.cat([known_ok[lo:hi], ok], 1)
            idx, kept = distinct(theta, ok, b.angular, s.separation, slots)
            out_t.append(theta.gather(1, idx[..., None].expand(-1, -1, dof)))
            out_ok.append(kept)
        return torch.cat(out_t), torch.cat(out_ok)

    rows = torch.arange(q)
    count = max(s.all_seeds, 32)
    c = candidates(goal, mask, partial, t, b, s)
    first = torch.cat([t.theta[:, None], seeds_at(c, rows, 0, count, goal, mask, partial, t, limits, s, {})], 1)
    sibling, ok = collect(first)
    if s.sibling_neighbours and q > 1:
        k = min(s.sibling_neighbours, q - 1)
        near, _ = nearest(t.feature, t.feature, k + 1, torch.ones(q, dtype=torch.bool))
        near = near[:, 1:]  # itself first (distance 0)
        for _ in range(2):  # two passes: a branch found anywhere spreads to the neighbours' neighbours
            borrowed = sibling[near].reshape(q, k * slots, dof)
            borrowed_ok = ok[near].reshape(q, k * slots)
            # only the converged siblings travel; the others are refined from the prototype's own θ (a no-op)
            borrowed = torch.where(borrowed_ok[..., None], borrowed, t.theta[:, None])
            sibling, ok = collect(borrowed, sibling, ok)
    sibling = into_limits(sibling, limits)
    beyond = torch.maximum(limits.lower - sibling, sibling - limits.upper).clamp_min(0.0).amax(-1)
    ok = ok & (beyond <= s.sibling_margin)
    return torch.where(ok[..., None], sibling, t.theta[:, None]).contiguous(), ok


def features(goal: Tensor, length: float) -> Tensor:
    """:func:`torchik.data.pose_feature` of flat poses ``[B, 4, 4] -> [B, 9]`` (unchecked)."""
    return torch.cat([goal[:, :3, 3], length * goal[:, :3, 0], length * goal[:, :3, 1]], dim=-1)


def nearest(feat: Tensor, proto: Tensor, k: int, full: Tensor) -> tuple[Tensor, Tensor]:
    """The ``k`` nearest prototypes of each row (exact squared distance, ties to the lower index), nearest first.

    Rows with ``full`` False compare the position part alone. A matrix product ranks all prototypes; the best
    ``k + 8`` are then re-scored exactly, so rounding in ``|c|² − 2 x·c`` cannot reorder them.
    """
    q = proto.shape[0]
    pick = min(q, k + 8)
    out_i, out_d = [], []
    for lo in range(0, feat.shape[0], CHUNK):
        x, f = feat[lo : lo + CHUNK], full[lo : lo + CHUNK]
        mask = torch.where(f[:, None], 1.0, torch.tensor([1.0] * 3 + [0.0] * 6, dtype=x.dtype, device=x.device))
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


def ranked(feat: Tensor, proto: Tensor, full: Tensor) -> Tensor:
    """Every prototype in distance order (stable: ties to the lower index). ``[B, Q]``."""
    out = []
    for lo in range(0, feat.shape[0], 64):
        x, f = feat[lo : lo + 64], full[lo : lo + 64]
        d = (x[:, None] - proto) ** 2
        d = torch.where(f[:, None, None], d, torch.cat([d[..., :3], torch.zeros_like(d[..., 3:])], -1)).sum(-1)
        out.append(torch.sort(d, dim=-1, stable=True).indices)
    return torch.cat(out)


def proto_error(goal: Tensor, t: Tables, k: Tensor, mask: Tensor, partial: Tensor, b: Bounds) -> Tensor:
    """Scaled, masked errors from prototypes ``k [B, M]`` to their targets, in the base frame. ``[B, M, 6]``."""
    bsz, m = k.shape
    pose = t.pose[k].reshape(-1, 3, 4)
    g = goal.repeat_interleave(m, dim=0)
    err = pose_error(pose[:, :, :3], pose[:, :, 3], g)
    err = torch.cat([err[:, :3] / b.length, err[:, 3:]], dim=1)
    part = partial.repeat_interleave(m)
    if bool(partial.any()):
        framed = to_target_frame(g, mask.repeat_interleave(m, dim=0), err)
        rot = g[:, :3, :3]
        back = torch.cat([(rot @ framed[:, :3, None])[..., 0], (rot @ framed[:, 3:, None])[..., 0]], dim=1)
        err = torch.where(part[:, None], back, err)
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
    feat: Tensor  # [B, 9]
    full: Tensor  # [B]


def candidates(goal: Tensor, mask: Tensor, partial: Tensor, t: Tables, b: Bounds, s: IKSettings) -> Candidates:
    """Step 1 of the seed order: the ``top_seeds`` nearest prototypes, ordered by their correction's length."""
    feat = features(goal, b.length)
    full = (mask[:, 3:] != 0).all(-1)
    top = min(s.top_seeds, t.feature.shape[0])
    near, dist = nearest(feat, t.feature, top, full)
    err = proto_error(goal, t, near, mask, partial, b)
    length2 = ((t.rank_map[near] @ err[..., None])[..., 0] ** 2).sum(-1)
    order = torch.sort(length2, dim=-1, stable=True).indices
    by_distance = near
    near = near.gather(1, order)
    err = err.gather(1, order[..., None].expand(-1, -1, 6))
    return Candidates(by_distance, near, err, dist[:, 0], feat, full)


def interpolate(goal: Tensor, pose: Tensor, t: float) -> Tensor:
    """Poses a fraction ``t`` of the way from ``pose [B, 3, 4]`` to ``goal [B, 4, 4]`` (position linearly, rotation
    ``exp(t log(R* Rᵀ)) R``). ``[B, 4, 4]``."""
    v = pose_error(pose[:, :, :3], pose[:, :, 3], goal)
    w = t * v[:, 3:]
    angle = w.norm(dim=-1, keepdim=True)
    z = torch.tensor([0.0, 0.0, 1.0], dtype=w.dtype, device=w.device)
    k = torch.where(angle > 0, w / angle.clamp_min(torch.finfo(w.dtype).tiny), z)
    c, sn = torch.cos(angle)[..., None], torch.sin(angle)[..., None]
    kx, ky, kz = k.unbind(-1)
    zero = torch.zeros_like(kx)
    skew = torch.stack([zero, -kz, ky, kz, zero, -kx, -ky, kx, zero], -1).reshape(-1, 3, 3)
    rot = c * torch.eye(3, dtype=w.dtype, device=w.device) + sn * skew + (1 - c) * k[:, :, None] * k[:, None, :]
    out = torch.zeros(goal.shape[0], 4, 4, dtype=goal.dtype, device=goal.device)
    out[:, :3, :3] = rot @ pose[:, :, :3]
    out[:, :3, 3] = pose[:, :, 3] + t * v[:, :3]
    out[:, 3, 3] = 1.0
    return out


def branch_count(sibling_ok: Tensor, s: IKSettings) -> int:
    """``solve_all``'s cap on the answers of a full pose: ``branches``, or where that is 0 the most siblings that at
    least 1 % of the prototypes hold (0, no cap, without a sibling table)."""
    if s.branches or sibling_ok.numel() == 0:
        return s.branches
    counts = torch.sort(sibling_ok.sum(-1), descending=True).values
    return int(counts[math.ceil(0.01 * counts.numel()) - 1])


def solve_all(robot, goal, mask, partial, t: Tables, b: Bounds, s: IKSettings, limit: int) -> tuple:
    """``solve_all`` (the spec's Siblings): the first ``limit`` solutions (at most the number of seeds) in the order
    found, ``(theta [B, S, dof] (NaN past the solutions), valid [B, S], steps, pos_err, rot_err [B, S], seeds refined
    [B], LM steps spent [B], nearest squared feature distance [B])``."""
    c = candidates(goal, mask, partial, t, b, s)
    bsz, dof = goal.shape[0], t.theta.shape[1]
    n = min(s.sibling_sources, c.by_distance.shape[1])
    slots = t.sibling.shape[1]
    total = n * slots + s.all_seeds
    dev = goal.device
    theta = goal.new_zeros(bsz, total, dof)
    ok = torch.zeros(bsz, total, dtype=torch.bool, device=dev)
    new = torch.zeros_like(ok)  # the distinct converged answers, inside the limits or not, in the order found
    steps = torch.zeros(bsz, total, dtype=torch.long, device=dev)
    refined = torch.zeros(bsz, dtype=torch.long, device=dev)
    kept = torch.zeros(bsz, dtype=torch.long, device=dev)
    failed = torch.zeros(bsz, dtype=torch.long, device=dev)  # consecutive failures of the seeds after the first source
    answers = torch.zeros(bsz, dtype=torch.long, device=dev)  # distinct answers found, inside the limits or not
    cap = branch_count(t.sibling_ok, s)
    reachable = goal[:, :3, 3].norm(dim=-1) <= b.length
    free = lifted(b)
    first = slots if n else 0  # the first source's slots

    def refine_slot(m: int, run: Tensor) -> None:
        start = theta[:, m]
        run = run & (kept < limit)
        if cap:  # a partial target has a continuum of solutions, not branches
            run = run & ((answers < cap) | partial)
        if s.fail_streak:  # an odd number of answers is not all of them
            run = run & ((failed < s.fail_streak) | (answers % 2 == 1))
        if m:
            gap = angular_difference(start[:, None], theta[:, :m], b.angular).abs().amax(-1)
            run = run & ~((gap <= s.skip_radius) & new[:, :m]).any(-1)
        if not bool(run.any()):
            return
        refined.add_(run.long())
        r = lm_rows(robot, start[run], goal[run], mask[run], partial[run], free, s, stall=True)
        x = into_limits(r.theta, b)
        good = r.converged & ((x >= b.lower) & (x <= b.upper)).all(-1)
        fresh = r.converged
        if m:
            gap = angular_difference(x[:, None], theta[run, :m], b.angular).abs().amax(-1)
            fresh = fresh & ~((gap <= s.separation) & new[run, :m]).any(-1)
        theta[run, m], ok[run, m], steps[run, m], new[run, m] = x, good, r.steps, fresh
        kept[run] += (fresh & good).long()
        answers[run] += fresh.long()
        if m >= first:  # a later source's sibling or an ordinary seed, of a full-pose target
            failed[run] = torch.where(r.converged | partial[run], 0, failed[run] + 1)

    for ci in range(n):
        k = c.by_distance[:, ci]
        m0 = ci * slots
        sib = t.sibling[k]
        run = t.sibling_ok[k] & reachable[:, None]
        if ci:
            run = run & ~match(theta[:, :m0], new[:, :m0], sib, run, b)
        theta[:, m0 : m0 + slots] = sib
        rows, cols = run.nonzero(as_tuple=True)
        if s.stages and rows.numel():
            x, pose = sib[rows, cols], t.pose[k[rows]]
            for h in range(s.stages):  # continuation: each branch followed from the prototype's pose to the target
                mid = interpolate(goal[rows], pose, (h + 1.0) / (s.stages + 1.0))
                x = lm_rows(robot, x, mid, mask[rows], partial[rows], free, s, stall=False, max_iter=s.stage_iter,
                            tol2=-1.0, rot_tol2=-1.0).theta
            theta[rows, m0 + cols] = x
        for j in range(slots):
            refine_slot(m0 + j, run[:, j])
    if s.all_seeds:
        m0 = n * slots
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


def match(found_theta: Tensor, found: Tensor, sibling: Tensor, valid: Tensor, b: Bounds) -> Tensor:
    """The siblings ``[B, S, dof]`` claimed by the answers found (``found_theta [B, m, dof]`` where ``found``): the
    closest (answer, sibling) pair first (squared joint distance, modulo 2π for angular joints, prismatic ones in
    reaches), then the closest of the rest, each answer and each valid sibling once. ``[B, S]`` bool."""
    bsz, slots = valid.shape
    d = angular_difference(found_theta[:, :, None], sibling[:, None], b.angular) / b.colscale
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
            rank = ranked(c.feat[idx], t.feature, c.full[idx])[:, :count]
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


def angular_difference(a: Tensor, b: Tensor, angular: Tensor) -> Tensor:
    """``a − b`` with revolute and continuous joints taken modulo 2π into ``[−π, π)``. Broadcasts."""
    diff = a - b
    return torch.where(angular, torch.remainder(diff + math.pi, TWO_PI) - math.pi, diff)


def distinct(theta: Tensor, valid: Tensor, angular: Tensor, separation: float, max_solutions: int) -> tuple[Tensor, Tensor]:
    """The valid candidates, in candidate order, that differ from every answer kept before them by more than
    ``separation``, at most ``max_solutions`` (S) of them.

    Two candidates are one solution when every joint differs by at most ``separation`` (modulo 2π for angular
    joints: the same arm configuration). Converged answers of one branch agree far below the separation, so comparing
    with the kept answers alone gives what comparing with every earlier valid candidate would, in ``M·S`` comparisons
    instead of ``M²``. Returns ``(index [B, S], kept [B, S])`` into the candidate axis (invalid slots index 0).
    """
    b, m, dof = theta.shape
    s = max_solutions
    index = torch.zeros(b, s, dtype=torch.long, device=theta.device)
    kept = torch.zeros(b, s, dtype=torch.bool, device=theta.device)
    if b == 0 or m == 0:
        return index, kept
    # Only the valid candidates can be kept: compact them to the front (stable), then take them in order.
    front = torch.sort((~valid).to(torch.uint8), dim=1, stable=True).indices
    width = int(valid.sum(-1).max())
    answers = torch.zeros(b, s, dof, dtype=theta.dtype, device=theta.device)
    filled = torch.zeros(b, dtype=torch.long, device=theta.device)
    rows = torch.arange(b, device=theta.device)
    for j in range(width):
        col = front[:, j]
        cand = theta[rows, col]  # [B, dof]
        gap = angular_difference(cand[:, None, :], answers, angular).abs().amax(dim=-1)  # [B, S]
        new = valid[rows, col] & ~((gap <= separation) & kept).any(dim=-1) & (filled < s)
        slot = filled.clamp(max=s - 1)
        index[rows, slot] = torch.where(new, col, index[rows, slot])
        answers[rows, slot] = torch.where(new[:, None], cand, answers[rows, slot])
        kept[rows, slot] = kept[rows, slot] | new
        filled = filled + new.long()
    return index, kept
