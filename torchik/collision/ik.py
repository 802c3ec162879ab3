"""Collision-aware answers for :class:`~torchik.ik.PoseIK` with a collision model (``PoseIK(robot, collision=...)``).

With a model, every answer is checked against the arm itself (its pairs) and, when given, a :class:`Scene`; an
answer is free when its clearance (:meth:`CollisionModel.distance`) exceeds ``margin``. :func:`solve`:

1. The plain answer (``solve`` without a model, ``near`` included) is kept where it is free.
2. Where it reaches the target but collides, every solution of the target's ``solve_all`` seed list is refined
   (``fail_streak`` ignored) and checked: the first free one in seed order is taken, or with ``near`` the free one
   nearest to ``near``.
3. Where none is free and the target leaves directions free (more joints than constrained components: a 7-joint
   arm, or a mask), the solution of largest clearance moves in the task's null space away from contact:
   ``Δθ = α (I − J⁺J) ∇d`` with ``α`` the step that the linearisation says lifts the clearance to
   ``margin +`` :data:`LIFT` (at most :data:`MAX_STEP` rad long), refined back onto the target and kept where it
   converges, :data:`PUSH_STEPS` times or until it is free.

``converged`` is then "reaches the target and is free"; ``clearance`` is the answer's. Targets whose plain answer
does not converge are not searched again (their ``solve_all`` list is what the plain answer already tried).
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

from torchik._checks import check_number
from torchik.collision.model import CollisionModel
from torchik.collision.scene import Scene
from torchik.geometry import partial_jacobian
from torchik.ik import _torch, backends, motion
from torchik.ik.solution import IKSolution

__all__ = ["GROUP", "LIFT", "MAX_STEP", "PUSH_STEPS", "check_collision", "check_query", "clearance", "solve", "solve_all"]

PUSH_STEPS = 8
"""Null-space steps away from contact (step 3)."""
MAX_STEP = 0.3
"""Longest null-space step (rad, joint-space norm)."""
LIFT = 0.01
"""Clearance above ``margin`` that a null-space step aims at (m)."""
GROUP = 8
"""Solutions per target checked at once while looking for the first free one."""


def check_collision(robot, collision: object) -> CollisionModel | None:
    """``collision`` for ``PoseIK(robot, collision=...)``: None or a :class:`CollisionModel` of ``robot``'s chain."""
    if collision is None:
        return None
    if not isinstance(collision, CollisionModel):
        raise TypeError(f"PoseIK: collision must be a torchik.collision.CollisionModel or None, got "
                        f"{type(collision).__name__}")
    if robot.joint_map is not None:
        raise ValueError("PoseIK: a collision model needs an uncalibrated robot (robot.joint_map is None); "
                         "build the solver on robot.geometric")
    if collision.robot.name != robot.name or list(collision.robot.step_names) != list(robot.step_names):
        raise ValueError(
            f"PoseIK: the collision model was built for {collision.robot.name!r} with joints "
            f"{list(collision.robot.step_names)}, the solver's robot is {robot.name!r} with {list(robot.step_names)}"
        )
    return collision


def check_query(ik, target: object, scene: object, margin: object, owner: str) -> float:
    """The margin, after checking that a scene or a margin comes with a model and the scene matches ``target``."""
    model = ik.collision
    if model is None:
        if scene is not None:
            raise ValueError(f"{owner}: scene needs a collision model: PoseIK(robot, collision=CollisionModel...)")
        if not (isinstance(margin, (int, float)) and not isinstance(margin, bool) and margin == 0):
            raise ValueError(f"{owner}: margin needs a collision model: PoseIK(robot, collision=CollisionModel...)")
        return 0.0
    margin = check_number(owner, "margin", margin, positive=False)
    if scene is not None:
        if not isinstance(scene, Scene):
            raise TypeError(f"{owner}: scene must be a torchik.collision.Scene or None, got {type(scene).__name__}")
        if isinstance(target, Tensor) and (scene.dtype != target.dtype or scene.device != target.device):
            raise ValueError(f"{owner}: scene has dtype {scene.dtype} on {scene.device}, the target {target.dtype} "
                             f"on {target.device}: use scene.to(target.device, target.dtype)")
    return margin


def clearance(model: CollisionModel, theta: Tensor, scene: Scene | None) -> Tensor:
    """``model.distance`` of ``theta [..., dof]``, NaN where a row of ``theta`` is not finite (an empty slot)."""
    valid = torch.isfinite(theta).all(-1)
    out = torch.full(valid.shape, math.nan, dtype=theta.dtype, device=theta.device)
    out[valid] = model.distance(theta[valid], scene)
    return out


def solve(ik, plain: IKSolution, target: Tensor, mask: Tensor | None, near: Tensor | None, scene: Scene | None,
          margin: float, owner: str) -> IKSolution:
    """The collision-aware answer from the plain one (see the module). Shapes as :meth:`PoseIK.solve`."""
    model, dof = ik.collision, ik._kin.dof
    goal, m, lead = ik._prepare(target, mask, owner)
    flat, m = goal.reshape(-1, 4, 4), m.reshape(-1, 6)
    theta = plain.theta.reshape(-1, dof).clone()
    reached = plain.converged.reshape(-1).clone()
    pe, re = plain.pos_err.reshape(-1).clone(), plain.rot_err.reshape(-1).clone()
    iters, seeds = plain.iterations.reshape(-1).clone(), plain.seeds.reshape(-1).clone()
    if theta.shape[0] == 0:
        return plain._replace(clearance=plain.pos_err.clone())
    q = None
    if near is not None:
        q = torch.as_tensor(near, dtype=flat.dtype, device=flat.device).expand(*lead, dof).reshape(-1, dof)
    d = model.distance(theta, scene)
    bad = torch.nonzero(reached & (d <= margin))[:, 0]
    for lo in range(0, bad.numel(), _torch.CHUNK):
        idx = bad[lo : lo + _torch.CHUNK]
        g, mk = flat[idx], m[idx]
        cand = backends.candidates(ik, g, mk, (mk == 0).any(-1), backends.EVERY, streak=False)
        th, good = cand[0].to(theta), cand[1]
        if q is not None:
            th = motion.nearest_copy(ik._kin, th, q[idx, None])
            rank = torch.where(good, motion.distance(ik._kin, torch.nan_to_num(th), q[idx, None]), math.inf)
        else:
            rank = torch.where(good, torch.arange(th.shape[1], dtype=th.dtype, device=th.device), math.inf)
        pick, hit = _first_free(model, th, good, rank, scene, margin)
        rows = torch.arange(idx.numel(), device=flat.device)
        c = torch.full_like(rank, -math.inf)
        c[rows[hit], pick[hit]] = model.distance(th[rows[hit], pick[hit]], scene)
        if not bool(hit.all()):  # no free one: the solution of largest clearance starts step 3
            miss = rows[~hit]
            c[miss] = torch.where(good[miss], clearance(model, th[miss], scene), -math.inf)
            pick[miss] = c[miss].argmax(-1)
        better = hit | (c[rows, pick] > d[idx])
        theta[idx] = torch.where(better[:, None], th[rows, pick], theta[idx])
        pe[idx] = torch.where(better, cand[3].to(pe)[rows, pick], pe[idx])
        re[idx] = torch.where(better, cand[4].to(re)[rows, pick], re[idx])
        d[idx] = torch.where(better, c[rows, pick], d[idx])
        iters[idx] += cand[6].to(iters)
        seeds[idx] += cand[5].to(seeds)
    rest = bad[d[bad] <= margin] if bad.numel() else bad
    rest = rest[(m[rest] != 0).sum(-1) < dof]
    if rest.numel():
        th, steps, p2, r2, d2 = _push(ik, theta[rest], flat[rest], m[rest], d[rest], pe[rest], re[rest], scene,
                                      margin)
        theta[rest], pe[rest], re[rest], d[rest] = th, p2, r2, d2
        iters[rest] += steps
    sol = IKSolution(theta, reached & (d > margin), plain.in_domain.reshape(-1), pe, re, iters, seeds, d)
    return sol.reshape(lead)


def _first_free(model: CollisionModel, theta: Tensor, good: Tensor, rank: Tensor, scene: Scene | None,
                margin: float) -> tuple[Tensor, Tensor]:
    """``(slot [B], found [B])``: the first solution of ``theta [B, S, dof]`` (valid where ``good [B, S]``) in the
    order of ``rank [B, S]`` that is free, checked :data:`GROUP` slots at a time (``in_collision`` stops at the first
    contact, so a colliding solution costs less than its clearance)."""
    order = rank.argsort(-1)
    rows = torch.arange(len(theta), device=theta.device)
    pick = torch.zeros(len(theta), dtype=torch.int64, device=theta.device)
    found = torch.zeros(len(theta), dtype=torch.bool, device=theta.device)
    for lo in range(0, theta.shape[1], GROUP):
        slots = order[:, lo : lo + GROUP]
        ok = good.gather(1, slots) & ~found[:, None]
        if not bool(ok.any()):
            if not bool((good.gather(1, order[:, lo:]) & ~found[:, None]).any()):
                break
            continue
        free = torch.zeros_like(ok)
        r, k = torch.nonzero(ok, as_tuple=True)
        free[r, k] = ~model.in_collision(theta[r, slots[r, k]], scene, margin)
        first = free.to(torch.int8).argmax(-1)
        now = free[rows, first]
        pick = torch.where(now, slots[rows, first], pick)
        found |= now
    return pick, found


def _push(ik, theta: Tensor, goal: Tensor, mask: Tensor, d: Tensor, pe: Tensor, re: Tensor, scene: Scene | None,
          margin: float) -> tuple[Tensor, ...]:
    """Step 3: ``theta [B, dof]`` (on the target: clearance ``d``, errors ``pe, re [B]``) moved in the null space
    away from contact; returns ``(theta, LM steps, pos_err, rot_err, clearance)``, each row at its best clearance."""
    model, robot = ik.collision, ik._kin
    b = _torch.bounds(robot, theta.dtype, theta.device)
    partial = (mask == 0).any(-1)
    eye = torch.eye(robot.dof, dtype=theta.dtype, device=theta.device)
    steps = torch.zeros(len(theta), dtype=torch.int64, device=theta.device)
    todo = torch.arange(len(theta), device=theta.device)
    for _ in range(PUSH_STEPS):
        todo = todo[d[todo] <= margin]
        if todo.numel() == 0:
            break
        th, g, mk = theta[todo], goal[todo], mask[todo]
        dist, grad = model.clearance_gradient(th, scene)
        pose, jac = robot.pose_and_jacobian(th)
        jac = torch.where(partial[todo, None, None], partial_jacobian(g, pose[:, :3, :3], mk, jac), jac)
        v = ((eye - torch.linalg.pinv(jac) @ jac) @ grad[..., None])[..., 0]
        # the linearised clearance gains α·(v·∇d) along α·v: α lifts it to margin + LIFT
        alpha = (margin + LIFT - dist).clamp_min(0) / (v * grad).sum(-1).clamp_min(1e-12)
        step = alpha[:, None] * v
        length = step.norm(dim=-1, keepdim=True)
        step = torch.where(length > MAX_STEP, step * (MAX_STEP / length.clamp_min(1e-300)), step)
        t2, ok2, s2, pe2, re2 = backends.refine_from(ik, _torch.project(th + step, b)[:, None], g, mk, None,
                                                     stall=False)
        t2 = t2[:, 0].to(th)
        steps[todo] += s2[:, 0].to(steps)
        d2 = model.distance(t2, scene)
        keep = ok2[:, 0].to(d2.device) & (d2 > d[todo])
        theta[todo] = torch.where(keep[:, None], t2, th)
        d[todo] = torch.where(keep, d2, d[todo])
        pe[todo] = torch.where(keep, pe2[:, 0].to(pe), pe[todo])
        re[todo] = torch.where(keep, re2[:, 0].to(re), re[todo])
        todo = todo[keep]
    return theta, steps, pe, re, d


def solve_all(ik, sol: IKSolution, scene: Scene | None, margin: float) -> IKSolution:
    """``solve_all``'s answer with the clearance of every slot; ``converged`` only where it is free."""
    c = clearance(ik.collision, sol.theta, scene)
    return sol._replace(converged=sol.converged & (c > margin), clearance=c)
