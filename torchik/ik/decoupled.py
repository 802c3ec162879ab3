"""The wrist-centre decoupling of ``solve_all`` (the spec's solve_all, the decoupled seeds): for a 6R arm whose last
three axes meet in one point (Pieper's case), every solution of a full pose in closed form, from a position problem of
the first three joints and a wrist with at most two solutions.

The chain is read as :func:`chain_links` writes it (each joint frame turned so that its axis is z): the pose is
``links[0] Rz(q0) links[1] ... Rz(q5) links[6]``, ``links[i] = [R_i | t_i]``. The wrist centre ``c`` lies on the last
three axes, so it is fixed in the fourth joint's frame (``centre``) and in the tool frame (``tool``): a target ``T``
puts it at ``T · tool``.

* **Position**: ``Rz(q0) (t1 + R1 Rz(q1) w(q2)) = c'``, with ``w(q2) = t2 + R2 Rz(q2) (links[3] · centre)`` and
  ``c'`` the centre in the first joint's frame. Neither the height of ``c'`` along the first axis nor its distance
  from a point ``P`` of that axis depends on ``q0``.
  * Skew first two axes: for a given ``q2`` each of the two is linear in ``(cos q1, sin q1)``. That 2×2 system gives
    ``(cos q1, sin q1)``, and ``g(q2) = nc² + ns² − det²`` (``|(cos q1, sin q1)|² − 1`` cleared of the determinant,
    a trigonometric polynomial of degree 4 in ``q2``) vanishes at every solution. Its roots are bracketed on
    :data:`GRID` points and refined by the Illinois rule. A local minimum of ``|g|`` with no sign change beside it
    is checked for two roots between the same grid points (a target beside a fold).
  * First two axes that meet (the PUMA): with ``P`` their common point the distance fixes ``q2`` (one sinusoid) and
    the height then ``q1`` (another).
  * Then ``q0`` turns the point onto ``c'``.
* **Wrist**: ``M = R_3ᵀ R R6ᵀ = Rz(q3) R4 Rz(q4) R5 Rz(q5)``. The z component of ``R4 Rz(q4) (R5 e_z) = Rz(−q3) M e_z``
  does not depend on ``q3``: a sinusoid in ``q4`` with two solutions (one double root at a tangency). ``q3`` and ``q5``
  then follow by one rotation each.

This module finds the geometry (:func:`spherical_wrist`, NumPy) and computes the seeds on the torch backend
(:func:`seeds`, batched). :mod:`torchik.ik._compiled.wrist` computes the same seeds, in the same order, in the compiled
kernels.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
import torch
from torch import Tensor

__all__ = ["EXACT_TOL", "GRID", "ILLINOIS_STEPS", "NEAR_TOL", "ROOTS", "ROOT_TOL", "SEEDS", "TANGENT_STEPS", "Wrist",
           "chain_links", "geometry", "no_wrist", "robot_wrist", "seeds", "spherical_wrist"]

GRID = 64
"""Points of ``g(q2)`` over one turn on which its roots are bracketed."""
ROOTS = 8
"""The most roots of ``g`` kept (a trigonometric polynomial of degree 4 has at most 8 in a turn)."""
SEEDS = 2 * ROOTS
"""The most seeds of the decoupling: two wrists per position."""
ILLINOIS_STEPS = 40
"""The most Illinois steps per bracketed root (each stops once its bracket is below :data:`ROOT_TOL`)."""
ROOT_TOL = 1e-13
"""Bracket width (rad) at which a root of ``g`` is taken."""
TANGENT_STEPS = 30
"""Golden-section steps that find the extremum of ``g`` near a local minimum of ``|g|`` (two roots may lie
between grid points there: a target near a fold)."""
EXACT_TOL = 1e-9
"""The last three axes meet in a point when each lies within this many reaches of it: the decoupling is exact and
``solve_all`` ends with it."""
NEAR_TOL = 1e-3
"""Within this many reaches the decoupled seeds come first and the rest of the search follows."""


class Wrist(NamedTuple):
    """The decoupling's geometry (:func:`spherical_wrist`): ``used`` says whether it applies."""

    used: bool
    exact: bool  # the axes meet within EXACT_TOL reaches: solve_all ends with the decoupling
    intersecting: bool  # the first two axes meet (within EXACT_TOL reaches), in the point at height `shift` of the first
    shift: float  # the height along the first axis (its joint's frame) of the point distances are taken from
    centre: np.ndarray  # [3]: the wrist centre in the fourth joint's frame (before its motion), on its axis
    tool: np.ndarray  # [3]: the same point in the tool frame


def no_wrist() -> Wrist:
    """The record of an arm the decoupling does not apply to."""
    return Wrist(False, False, False, 0.0, np.zeros(3), np.zeros(3))


def _z_frame(k: np.ndarray) -> np.ndarray:
    """A rotation ``A [3, 3]`` with ``A e_z = k`` (a signed permutation when ``k`` is a coordinate axis)."""
    helper = np.eye(3)[int(np.argmin(np.abs(k)))]  # the coordinate axis least aligned with k
    u = np.cross(helper, k)
    u /= np.linalg.norm(u)
    if np.abs(k).max() == 1.0:  # exact for the axes URDFs use: u, v, k coordinate axes up to sign
        u = np.round(u)
    return np.stack([u, np.cross(k, u), k], axis=1)


def chain_links(origins: np.ndarray, joint: np.ndarray, axis: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The chain of :meth:`torchik.robots.Robot.serial_chain_arrays` with fixed steps multiplied into the next joint's
    origin and each joint frame turned so that its axis is z: ``(links [dof + 1, 3, 4], order [dof])``.

    With ``A e_z = k``, a rotation (translation) about (along) ``k`` is ``A Rz(q) Aᵀ`` (``A Tz(q) Aᵀ``), so
    ``links[i] = A_{i−1}ᵀ · (steps from joint i − 1 to joint i) · A_i`` and the pose is
    ``links[0] M_0(q) links[1] ... M_{dof−1}(q) links[dof]`` with ``M`` a rotation about or a translation along z;
    ``order[i]`` is the actuated joint that ``M_i`` moves.
    """
    dof = axis.shape[0]
    links = np.empty((dof + 1, 3, 4))
    order = np.empty(dof, dtype=np.int64)
    carry = np.eye(4)
    i = 0
    for s in range(origins.shape[0]):
        carry = carry @ origins[s]
        q = int(joint[s])
        if q >= 0:
            k = np.asarray(axis[q], dtype=np.float64)
            frame = np.eye(4)
            frame[:3, :3] = _z_frame(k / np.linalg.norm(k))
            links[i], order[i] = (carry @ frame)[:3], q
            carry = frame.T
            i += 1
    links[dof] = carry[:3]
    if i != dof:
        raise ValueError(f"the chain moves {i} joints, expected {dof}")
    return links, order


def _homogeneous(link: np.ndarray) -> np.ndarray:
    out = np.eye(4)
    out[:3] = link
    return out


def spherical_wrist(links: np.ndarray, angular: np.ndarray, length: float) -> Wrist:
    """The decoupling's geometry of a chain (:func:`chain_links`), or :func:`no_wrist` where it does not apply.

    It applies to six angular joints whose last three axes meet within :data:`NEAR_TOL` reaches ``length`` of one
    point (the least-squares point of the three lines), whose first two axes are not parallel (the distances from the
    first axis would then not fix the second joint; that case is not decoupled) and whose fifth axis is not parallel
    to the fourth. The first two axes meet when they pass within :data:`EXACT_TOL` reaches of each other."""
    if links.shape[0] != 7 or not bool(np.all(angular)):
        return no_wrist()
    r4, t4 = links[4][:, :3], links[4][:, 3]
    r5, t5 = links[5][:, :3], links[5][:, 3]
    points = [np.zeros(3), t4, t4 + r4 @ t5]
    dirs = [np.array([0.0, 0.0, 1.0]), r4[:, 2], r4 @ r5[:, 2]]
    gram, rhs = np.zeros((3, 3)), np.zeros(3)
    for p, d in zip(points, dirs):
        d = d / np.linalg.norm(d)
        proj = np.eye(3) - np.outer(d, d)
        gram += proj
        rhs += proj @ p
    if np.linalg.cond(gram) > 1e8:  # parallel wrist axes: no single point
        return no_wrist()
    centre = np.linalg.solve(gram, rhs)
    off = max(float(np.linalg.norm((np.eye(3) - np.outer(d, d)) @ (centre - p))) for p, d in zip(points, dirs))
    wrist_ok = math.hypot(r4[2, 0] * r5[0, 2] + r4[2, 1] * r5[1, 2], r4[2, 1] * r5[0, 2] - r4[2, 0] * r5[1, 2]) > 1e-9
    # the first two axes, in the first joint's frame: z through 0, and d1 through t1
    t1, d1 = links[1][:, 3], links[1][:, 2]
    normal = np.cross([0.0, 0.0, 1.0], d1)
    if off > NEAR_TOL * length or np.linalg.norm(normal) < 1e-9 or not wrist_ok:
        return no_wrist()
    gap = abs(float(t1 @ normal)) / float(np.linalg.norm(normal))  # the distance between the first two axes
    intersecting = gap <= EXACT_TOL * length
    shift = 0.0
    if intersecting:  # the point of the first axis nearest the second: t1 + s d1 = h e_z
        (_, shift), *_ = np.linalg.lstsq(np.stack([d1, [0.0, 0.0, -1.0]], 1), -t1, rcond=None)
        shift = float(shift)
    tail = _homogeneous(links[4]) @ _homogeneous(links[5]) @ _homogeneous(links[6])  # q3 = q4 = q5 = 0
    tool = np.linalg.solve(tail, np.append(centre, 1.0))[:3]
    return Wrist(True, off <= EXACT_TOL * length, intersecting, shift, centre, tool)


def robot_wrist(robot, links: np.ndarray | None = None, angular: np.ndarray | None = None) -> Wrist:
    """:func:`spherical_wrist` of ``robot``'s chain (``links``: its :func:`chain_links`, computed when None; none for a
    chain that :meth:`torchik.robots.Robot.serial_chain_arrays` cannot export)."""
    if not robot.exports_serial_chain or robot.dof != 6:
        return no_wrist()
    if links is None:
        links = chain_links(*robot.serial_chain_arrays()[:3])[0]
    if angular is None:
        angular = np.array([t in ("revolute", "continuous") for t in robot.joint_types])
    return spherical_wrist(links, angular, float(robot.reach))


# ----------------------------------------------------------------------------------------------------------------
# The torch backend's seeds (the compiled kernels compute the same in torchik.ik._compiled.wrist)


def _rz(q: Tensor) -> Tensor:
    c, s = torch.cos(q), torch.sin(q)
    z, o = torch.zeros_like(q), torch.ones_like(q)
    return torch.stack([torch.stack([c, -s, z], -1), torch.stack([s, c, z], -1), torch.stack([z, z, o], -1)], -2)


class _Problem(NamedTuple):
    v: Tensor  # [3]: the centre in the third joint's frame (after its motion)
    r2: Tensor  # [3, 3]
    t2: Tensor  # [3]
    k: Tensor  # [3]: R1ᵀ e_z
    m: Tensor  # [3]: R1ᵀ t1
    c1: Tensor  # [B]: c'_z − t1_z
    c2: Tensor  # [B]: (|c'|² − |t1|²) / 2


def _g(q: Tensor, p: _Problem) -> tuple[Tensor, ...]:
    """``g(q2)`` at ``q [B, N]`` and what follows from it: ``(g, nc, ns, det, w [B, N, 3])``."""
    c, s = torch.cos(q), torch.sin(q)
    v = p.v
    local = torch.stack([c * v[0] - s * v[1], s * v[0] + c * v[1], v[2].expand_as(q)], -1)
    w = p.t2 + local @ p.r2.T
    k, m = p.k, p.m
    a = k[0] * w[..., 0] + k[1] * w[..., 1]
    b = k[1] * w[..., 0] - k[0] * w[..., 1]
    cc = p.c1[:, None] - k[2] * w[..., 2]
    d = m[0] * w[..., 0] + m[1] * w[..., 1]
    e = m[1] * w[..., 0] - m[0] * w[..., 1]
    f = p.c2[:, None] - 0.5 * (w * w).sum(-1) - m[2] * w[..., 2]
    det = a * e - b * d
    nc = cc * e - b * f
    ns = a * f - cc * d
    return nc * nc + ns * ns - det * det, nc, ns, det, w


def _illinois(lo: Tensor, hi: Tensor, glo: Tensor, ghi: Tensor, p: _Problem) -> Tensor:
    """A root of ``g`` in each bracket ``lo < hi`` (``g(lo)``, ``g(hi)`` of opposite signs): the Illinois rule (regula
    falsi, the end kept twice in a row with its value halved), the last point evaluated."""
    side = torch.zeros_like(lo)
    x = 0.5 * (lo + hi)
    live = torch.ones_like(lo, dtype=torch.bool)
    for _ in range(ILLINOIS_STEPS):
        live = live & (hi - lo > ROOT_TOL)
        if not bool(live.any()):
            break
        nx = (lo * ghi - hi * glo) / torch.where(live, ghi - glo, 1.0)
        nx = torch.where((nx > lo) & (nx < hi), nx, 0.5 * (lo + hi))
        x = torch.where(live, nx, x)
        gx = _g(x, p)[0]
        zero = live & (gx == 0)
        right = live & ~zero & (gx * ghi > 0)  # the root lies in [lo, x]: x replaces hi
        left = live & ~zero & ~right  # in [x, hi]: x replaces lo
        glo = torch.where(right & (side < 0), 0.5 * glo, glo)
        ghi = torch.where(left & (side > 0), 0.5 * ghi, ghi)
        hi, ghi = torch.where(right, x, hi), torch.where(right, gx, ghi)
        lo, glo = torch.where(left, x, lo), torch.where(left, gx, glo)
        side = torch.where(right, -1.0, torch.where(left, 1.0, side))
        live = live & ~zero
    return x


def _sinusoid(a: Tensor, b: Tensor, c: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """The solutions of ``a cos x + b sin x = c``: ``(φ + acos, φ − acos, whether there are any)`` (a tangency within
    1e-9 as a double root; :func:`torchik.ik._compiled.wrist._sinusoid`)."""
    rho = torch.hypot(a, b)
    x = c / torch.where(rho > 0, rho, 1.0)
    ok = (rho > 0) & (x.abs() <= 1.0 + 1e-9)
    phi, spread = torch.atan2(b, a), torch.acos(x.clamp(-1.0, 1.0))
    return phi + spread, phi - spread, ok


def _front(valid: Tensor, width: int, *fields: Tensor) -> tuple[Tensor, ...]:
    """The first ``width`` valid entries of ``[B, N, ...]`` fields, in order: ``(valid [B, width], *fields)``."""
    if valid.shape[1] < width:  # padded with invalid entries
        extra = width - valid.shape[1]
        valid = torch.cat([valid, valid.new_zeros(valid.shape[0], extra)], 1)
        fields = tuple(torch.cat([f, f.new_zeros(f.shape[0], extra, *f.shape[2:])], 1) for f in fields)
    front = torch.sort((~valid).to(torch.uint8), dim=1, stable=True).indices[:, :width]
    out = [valid.gather(1, front)]
    for f in fields:
        index = front.reshape(*front.shape, *([1] * (f.ndim - 2))).expand(-1, -1, *f.shape[2:])
        out.append(f.gather(1, index))
    return tuple(out)


def _golden(lo: Tensor, hi: Tensor, sign: Tensor, p: _Problem) -> tuple[Tensor, Tensor]:
    """The minimum of ``sign · g`` on each ``[lo, hi]`` by golden sections: ``(q, g(q))``."""
    golden = (math.sqrt(5.0) - 1.0) / 2.0
    a, b = lo, hi
    x1, x2 = b - golden * (b - a), a + golden * (b - a)
    f1, f2 = sign * _g(x1, p)[0], sign * _g(x2, p)[0]
    for _ in range(TANGENT_STEPS):
        left = f1 < f2
        a, b = torch.where(left, a, x1), torch.where(left, x2, b)
        x1, x2, f1, f2 = torch.where(left, b - golden * (b - a), x2), torch.where(left, x1, a + golden * (b - a)), \
            torch.where(left, 0.0, f2), torch.where(left, f1, 0.0)
        new = sign * _g(torch.where(left, x1, x2), p)[0]
        f1, f2 = torch.where(left, new, f1), torch.where(left, f2, new)
    x = 0.5 * (a + b)
    return x, _g(x, p)[0]


def _skew(p: _Problem, bsz: int) -> tuple[Tensor, Tensor, Tensor]:
    """The positions of skew first two axes (:func:`torchik.ik._compiled.wrist._skew`): ``(valid, q2, q1)``,
    ``[B, ROOTS]`` each, in increasing ``q2``."""
    dt, dev = p.c1.dtype, p.c1.device
    step = 2.0 * math.pi / GRID
    qs = -math.pi + torch.arange(GRID + 1, dtype=dt, device=dev) * step
    grid = _g(qs.expand(bsz, -1), p)[0]
    ga, gb = grid[:, :-1], grid[:, 1:]
    before = torch.cat([grid[:, GRID - 1 : GRID], grid[:, : GRID - 1]], 1)
    lo, hi = qs[:-1].expand(bsz, -1), qs[1:].expand(bsz, -1)
    zero = ga == 0
    change = ~zero & (ga * gb < 0)
    tangent = ~zero & ~change & (ga.abs() < before.abs()) & (ga.abs() < gb.abs()) & (before * ga > 0)
    sign = torch.where(ga > 0, 1.0, -1.0).to(dt)
    q, gq = _golden(lo - step, hi, sign, p)
    pair = tangent & (sign * gq < 0)
    # two root slots per cell: the cell's root (or the first of a pair), the second of a pair
    b_lo = torch.stack([torch.where(pair, lo - step, lo), q], -1)
    b_hi = torch.stack([torch.where(pair, q, torch.where(zero, lo, hi)), hi], -1)
    b_glo = torch.stack([torch.where(pair, before, ga), gq], -1)
    b_ghi = torch.stack([torch.where(pair, gq, gb), gb], -1)
    valid = torch.stack([zero | change | pair, pair], -1)
    valid, b_lo, b_hi, b_glo, b_ghi = _front(valid.reshape(bsz, -1), ROOTS, *(x.reshape(bsz, -1) for x in
                                                                         (b_lo, b_hi, b_glo, b_ghi)))
    b_hi = torch.where(valid, b_hi, b_lo)
    root = _illinois(b_lo, b_hi, b_glo, b_ghi, p)
    _, nc, ns, det, _ = _g(root, p)
    valid = valid & (det != 0)
    safe = torch.where(det != 0, det, 1.0)
    return _front(valid, ROOTS, root, torch.atan2(ns / safe, nc / safe))


def _meeting(p: _Problem, bsz: int) -> tuple[Tensor, Tensor, Tensor]:
    """The positions of first two axes that meet (:func:`torchik.ik._compiled.wrist._meeting`): ``(valid, q2, q1)``,
    ``[B, ROOTS]`` each."""
    dt, dev = p.c1.dtype, p.c1.device
    at = torch.tensor([0.0, 0.5 * math.pi, math.pi], dtype=dt, device=dev).expand(bsz, -1)
    w = _g(at, p)[4]
    f = p.c2[:, None] - 0.5 * (w * w).sum(-1) - p.m[2] * w[..., 2]
    mid = 0.5 * (f[:, 0] + f[:, 2])
    up, down, ok2 = _sinusoid(0.5 * (f[:, 0] - f[:, 2]), f[:, 1] - mid, -mid)
    q2 = torch.stack([up, down], -1)  # [B, 2]
    w = _g(q2, p)[4]
    k = p.k
    a = k[0] * w[..., 0] + k[1] * w[..., 1]
    b = k[1] * w[..., 0] - k[0] * w[..., 1]
    up1, down1, ok1 = _sinusoid(a, b, p.c1[:, None] - k[2] * w[..., 2])
    q1 = torch.stack([up1, down1], -1)  # [B, 2, 2]
    valid = (ok2[:, None] & ok1)[..., None].expand(-1, -1, 2)
    q2 = q2[..., None].expand(-1, -1, 2)
    return _front(valid.reshape(bsz, -1), ROOTS, q2.reshape(bsz, -1), q1.reshape(bsz, -1))


def seeds(goal: Tensor, links: np.ndarray, order: np.ndarray, wrist: Wrist) -> tuple[Tensor, Tensor]:
    """The decoupled seeds of full poses ``goal [B, 4, 4]`` (:func:`torchik.ik._compiled.wrist.decoupled`, the same
    order): ``(seeds [B, SEEDS, 6] by joint, ok [B, SEEDS])``, for each position in increasing ``q2`` the wrist with
    ``q4 = φ + acos`` then ``φ − acos``."""
    dt, dev = goal.dtype, goal.device
    bsz = goal.shape[0]
    lk = torch.as_tensor(links, dtype=dt, device=dev)
    rr, tt = lk[:, :, :3], lk[:, :, 3]
    centre = torch.as_tensor(wrist.centre, dtype=dt, device=dev)
    tool = torch.as_tensor(wrist.tool, dtype=dt, device=dev)
    cstar = (goal[:, :3, :3] @ tool[:, None])[..., 0] + goal[:, :3, 3]
    cp = (cstar - tt[0]) @ rr[0]  # R0ᵀ (c − t0)
    shift = torch.tensor([0.0, 0.0, wrist.shift], dtype=dt, device=dev)
    m = (tt[1] - shift) @ rr[1]  # R1ᵀ (t1 − P)
    cp = cp - shift
    c1 = cp[:, 2] - tt[1, 2] + wrist.shift
    c2 = 0.5 * ((cp * cp).sum(-1) - (m * m).sum())
    p = _Problem(rr[3] @ centre + tt[3], rr[2], tt[2], rr[1][2].clone(), m, c1, c2)
    valid, q2, q1 = (_meeting if wrist.intersecting else _skew)(p, bsz)
    w = _g(q2, p)[4]
    rw = (_rz(q1) @ w[..., None])[..., 0]
    u = tt[1] + rw @ rr[1].T
    q0 = torch.atan2(cp[:, 1], cp[:, 0])[:, None] - torch.atan2(u[..., 1], u[..., 0])
    rot = rr[0] @ _rz(q0) @ rr[1] @ _rz(q1) @ rr[2] @ _rz(q2) @ rr[3]  # [B, R, 3, 3]
    mm = rot.transpose(-1, -2) @ goal[:, None, :3, :3] @ rr[6].T
    r4, r5 = rr[4], rr[5]
    ux, uy, uz = r5[0, 2], r5[1, 2], r5[2, 2]
    alpha = r4[2, 0] * ux + r4[2, 1] * uy
    beta = r4[2, 1] * ux - r4[2, 0] * uy
    up, down, okw = _sinusoid(alpha.expand_as(q0), beta.expand_as(q0), mm[..., 2, 2] - r4[2, 2] * uz)
    q4 = torch.stack([up, down], -1)  # [B, R, 2]
    y = (r4 @ _rz(q4) @ r5[:, 2:3])[..., 0]
    q3 = torch.atan2(mm[..., 1, 2], mm[..., 0, 2])[..., None] - torch.atan2(y[..., 1], y[..., 0])
    tmp = _rz(q3) @ r4 @ _rz(q4) @ r5
    n = tmp.transpose(-1, -2) @ mm[:, :, None]
    q5 = torch.atan2(n[..., 1, 0], n[..., 0, 0])
    chain = torch.stack([x.expand_as(q4) for x in (q0[..., None], q1[..., None], q2[..., None])] + [q3, q4, q5], -1)
    theta = torch.empty_like(chain)
    theta[..., torch.as_tensor(order, device=dev)] = chain
    ok = (valid & okw)[..., None].expand(-1, -1, 2)
    return _front(ok.reshape(bsz, -1), SEEDS, theta.reshape(bsz, -1, 6))[::-1]


def geometry(robot) -> tuple[np.ndarray, np.ndarray, Wrist]:
    """``(links, order, wrist)`` of ``robot`` for :func:`seeds` (``wrist`` :func:`no_wrist` where the decoupling
    does not apply; the links are then empty)."""
    if not robot.exports_serial_chain or robot.dof != 6:
        return np.zeros((0, 3, 4)), np.zeros(0, dtype=np.int64), no_wrist()
    links, order = chain_links(*robot.serial_chain_arrays()[:3])
    return links, order, robot_wrist(robot, links)
