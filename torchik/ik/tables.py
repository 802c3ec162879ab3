"""The seed tables of the pose solver, built once and read by both backends (:mod:`torchik.ik.spec`'s Seed order and
Siblings): each prototype's θ, pose and local linear models, the K-means groups of the compiled nearest-prototype
search, the uniform restarts, and the sibling table of ``solve_all``.

Built as a float64 CPU :class:`torchik.ik._torch.Tables` (the torch backend's record, which it converts to a batch's
dtype and device; the compiled backend copies it into its own), on the torch backend (it refines the siblings), so
every backend reads the same tables whatever is installed. Unchecked: :class:`torchik.ik.PoseIK` validates at the edge.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

from torchik.geometry import joint_difference
from torchik.ik import _torch
from torchik.ik._torch import Tables
from torchik.ik.spec import IKSettings

__all__ = ["GROUP_SIZE", "SIBLING_STEPS", "branch_count", "distinct", "seed_tables", "sibling_table", "with_siblings"]

GROUP_SIZE = 16
"""Prototypes per group of the compiled nearest-prototype search (UR5, 2048 prototypes: about 320 of them and the
128 group centres are scanned per query instead of all 2048)."""


SIBLING_STEPS = 3
"""Stages of :func:`sibling_table` that its ``step`` callback reports: the own seeds, then two neighbour passes."""


def seed_tables(robot, feature: Tensor, theta: Tensor, restarts: Tensor, s: IKSettings, seed: int) -> Tables:
    """The tables both backends read, from prototype features ``[Q, 9]`` and joints ``[Q, dof]`` (float64 CPU).

    Each prototype keeps its θ, its pose and two damped pseudo-inverses of its scaled Jacobian (the local linear model
    ``θ ≈ θ_k + J_k⁺ e`` of the inverse map around it), with λ = ``rank_damping`` and ``seed_damping``: the first
    orders the candidates (in scaled joint units), the second corrects the seed. For the compiled search the
    prototypes are grouped by K-means (Q / :data:`GROUP_SIZE` groups, seeded by ``seed``) and stored group by group.
    The sibling table is empty (:func:`with_siblings` builds it).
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
    b = _torch.bounds(robot, torch.float64, torch.device("cpu"))
    pose, jac = robot.to(dtype=torch.float64, device="cpu").pose_and_jacobian(theta, check_finite=False)
    jac = torch.cat([jac[:, :3] / b.length, jac[:, 3:]], dim=1) * b.colscale
    jt = jac.transpose(-1, -2)
    gram = jac @ jt
    eye = torch.eye(6, dtype=torch.float64)
    rank_map = jt @ torch.linalg.inv(gram + s.rank_damping * eye)
    seed_map = _seed_maps(robot, theta, b, s)
    q, dof = theta.shape
    return Tables(
        feature, theta, pose[:, :3].contiguous(), rank_map, seed_map, centres, radius, start, restarts,
        theta.new_zeros(q, 0, dof), torch.zeros(q, 0, dtype=torch.bool),
    )


def with_siblings(robot, t: Tables, s: IKSettings, *, refine=None, step=None) -> Tables:
    """``t`` with its sibling table (:func:`sibling_table`, float64 CPU; ``refine`` and ``step`` as there)."""
    b = _torch.bounds(robot, torch.float64, torch.device("cpu"))
    sibling, ok = sibling_table(robot, t, b, s, refine=refine, step=step)
    return t._replace(sibling=sibling, sibling_ok=ok)


def _seed_maps(robot, theta: Tensor, b: _torch.Bounds, s: IKSettings) -> Tensor:
    """``S Jᵀ (J Jᵀ + seed_damping I)⁻¹`` of the scaled Jacobian at each row of ``theta [N, dof]``. ``[N, dof, 6]``."""
    _, jac = robot.to(dtype=torch.float64, device="cpu").pose_and_jacobian(theta, check_finite=False)
    jac = torch.cat([jac[:, :3] / b.length, jac[:, 3:]], dim=1) * b.colscale
    jt = jac.transpose(-1, -2)
    eye = torch.eye(6, dtype=theta.dtype)
    return b.colscale[:, None] * (jt @ torch.linalg.inv(jac @ jt + s.seed_damping * eye))


def sibling_table(robot, t: Tables, b: _torch.Bounds, s: IKSettings, *, refine=None,
                  step=None) -> tuple[Tensor, Tensor]:
    """The other solutions of each prototype's own pose: ``(sibling [Q, S, dof], ok [Q, S])``, own θ first.

    Built in float64 with the revolute joints' limits lifted (:func:`torchik.ik._torch.lifted`): the prototype's θ
    and its first ``max(all_seeds, 32)`` ordinary seeds refined towards its pose; then, twice, the siblings of its
    ``sibling_neighbours`` nearest prototypes refined towards its pose too; :func:`distinct` modulo 2π, at most
    ``siblings``. Then moved :func:`torchik.ik._torch.into_limits` (where no move by 2π lands inside, by the one
    that lies the least beyond the limits), and kept where no joint lies more than ``sibling_margin`` beyond them.
    Empty slots hold the prototype's θ. A prototype whose S slots are full takes nothing from its neighbours
    (:func:`distinct` keeps its own first), so it is not refined again.

    Args:
        refine: ``refine(seeds [B, M, dof], goal [B, 4, 4], mask [B, 6], partial [B], use [B, M]) -> (theta [B, M,
            dof], converged [B, M])``: the specification's LM with the give-up rule and the limits lifted, a seed
            with ``use`` False left unrefined and not converged. Default: the torch backend's
            (:func:`torchik.ik._torch.refine`); the compiled backend's gives the same table to rounding.
        step: Called with a short description after each of the :data:`SIBLING_STEPS` stages (progress), or None.
    """
    limits, b = b, _torch.lifted(b)
    q, dof = t.theta.shape
    goal = torch.zeros(q, 4, 4, dtype=t.theta.dtype)
    goal[:, :3] = t.pose
    goal[:, 3, 3] = 1.0
    mask = torch.ones(q, 6, dtype=t.theta.dtype)
    partial = torch.zeros(q, dtype=torch.bool)
    slots = s.siblings
    if refine is None:
        def refine(seeds, g, m, p, use):
            r = _torch.refine(robot, seeds, g, m, p, b, s, stall=True, use=use)
            return r.theta, r.converged

    def collect(rows, seeds, use, known=None, known_ok=None):
        out_t, out_ok = [], []
        for lo in range(0, rows.numel(), 1024):
            r = rows[lo : lo + 1024]
            part = slice(lo, lo + 1024)
            theta, ok = refine(seeds[part], goal[r], mask[r], partial[r], use[part])
            if known is not None:
                theta = torch.cat([known[part], theta], 1)
                ok = torch.cat([known_ok[part], ok], 1)
            idx, kept = distinct(theta, ok, b.angular, s.separation, slots)
            out_t.append(theta.gather(1, idx[..., None].expand(-1, -1, dof)))
            out_ok.append(kept)
        return torch.cat(out_t), torch.cat(out_ok)

    rows = torch.arange(q)
    count = max(s.all_seeds, 32)
    c = _torch.candidates(goal, mask, partial, t, b, s)
    first = torch.cat([t.theta[:, None], _torch.seeds_at(c, rows, 0, count, goal, mask, partial, t, limits, s, {})], 1)
    sibling, ok = collect(rows, first, torch.ones(first.shape[:2], dtype=torch.bool))
    if step is not None:
        step("own seeds")
    k = min(s.sibling_neighbours, q - 1)
    every = torch.ones(q, t.feature.shape[1], dtype=t.feature.dtype)  # the full feature (itself nearest, dropped)
    near = _torch.nearest(t.feature, t.feature, k + 1, every)[0][:, 1:] if k > 0 else None
    for i in range(2):  # two passes: a branch found anywhere spreads to the neighbours' neighbours
        open_rows = (ok.sum(-1) < slots).nonzero()[:, 0] if near is not None else rows[:0]
        if open_rows.numel():
            n = near[open_rows]
            borrowed = sibling[n].reshape(-1, k * slots, dof)
            # only the converged siblings travel
            sib, sib_ok = collect(open_rows, borrowed, ok[n].reshape(-1, k * slots), sibling[open_rows],
                                  ok[open_rows])
            sibling, ok = sibling.clone(), ok.clone()
            sibling[open_rows], ok[open_rows] = sib, sib_ok
        if step is not None:
            step(f"neighbours, pass {i + 1} of 2")
    sibling = _nearest_to_limits(sibling, limits)
    beyond = torch.maximum(limits.lower - sibling, sibling - limits.upper).clamp_min(0.0).amax(-1)
    ok = ok & (beyond <= s.sibling_margin)
    return torch.where(ok[..., None], sibling, t.theta[:, None]).contiguous(), ok


def _nearest_to_limits(theta: Tensor, b: _torch.Bounds) -> Tensor:
    """Each revolute joint of ``theta [..., dof]`` moved by 0, −2π or +2π to lie inside its limits, in that order of
    preference (:func:`torchik.ik._torch.into_limits`), or where none does, to lie the least beyond them: a sibling
    whose joint is 0.3 rad above its upper limit is not dropped for being 6 rad below its lower one."""
    rev = b.angular & ~b.wrap
    options = torch.stack([theta, theta - 2 * math.pi, theta + 2 * math.pi])
    beyond = torch.maximum(b.lower - options, options - b.upper).clamp_min(0.0)
    pick = beyond.argmin(0, keepdim=True)  # ties to the first: inside, unmoved before moved down before up
    return torch.where(rev, options.gather(0, pick)[0], theta)


def branch_count(sibling_ok: Tensor, s: IKSettings) -> int:
    """``solve_all``'s cap on the answers of a full pose: ``branches``, or where that is 0 the most siblings that at
    least 1 % of the prototypes hold (0, no cap, without a sibling table)."""
    if s.branches or sibling_ok.numel() == 0:
        return s.branches
    counts = torch.sort(sibling_ok.sum(-1), descending=True).values
    return int(counts[math.ceil(0.01 * counts.numel()) - 1])


def distinct(theta: Tensor, valid: Tensor, angular: Tensor, separation: float, max_solutions: int) -> tuple[Tensor, Tensor]:
    """The valid candidates, in candidate order, that differ from every answer kept before them by more than
    ``separation``, at most ``max_solutions`` (S) of them.

    Two candidates are one solution when every joint differs by at most ``separation`` (modulo 2π for angular
    joints: the same arm configuration). Converged answers of one branch agree far below the separation, so comparing
    with the kept answers alone gives what comparing with every earlier valid candidate would, in ``M·S`` comparisons
    instead of ``M²``.

    Args:
        theta: Candidates ``[B, M, dof]``.
        valid: Which candidates may be kept ``[B, M]``.
        angular: Revolute and continuous joints ``[dof]``.
        separation: Joint distance (rad or m) above which two candidates are distinct.
        max_solutions: S.

    Returns:
        ``(index [B, S], kept [B, S])`` into the candidate axis (invalid slots index 0).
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
        gap = joint_difference(cand[:, None, :], answers, angular).abs().amax(dim=-1)  # [B, S]
        new = valid[rows, col] & ~((gap <= separation) & kept).any(dim=-1) & (filled < s)
        slot = filled.clamp(max=s - 1)
        index[rows, slot] = torch.where(new, col, index[rows, slot])
        answers[rows, slot] = torch.where(new[:, None], cand, answers[rows, slot])
        kept[rows, slot] = kept[rows, slot] | new
        filled = filled + new.long()
    return index, kept
