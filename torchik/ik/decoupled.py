"""The decoupled seeds of ``solve_all`` (the spec's solve_all): every solution of a full pose in closed form, for a 6R
arm whose last three axes meet in one point (Pieper's case) or whose second, third and fourth axes are parallel (the
UR family).

The chain is read as :func:`torchik.ik.links.chain_links` writes it (each joint frame turned so that its axis is z):
the pose is ``links[0] Rz(q0) links[1] ... Rz(q5) links[6]``, ``links[i] = [R_i | t_i]``.

* **Last three axes meeting** (:data:`SPHERICAL`). The wrist centre ``c`` lies on the last three axes, so it is fixed
  in the fourth joint's frame (``centre``) and in the tool frame (``tool``): a target ``T`` puts it at ``T · tool``.
  The position is ``Rz(q0) (t1 + R1 Rz(q1) w(q2)) = c'``, with ``w(q2) = t2 + R2 Rz(q2) (links[3] · centre)`` and
  ``c'`` the centre in the first joint's frame. Neither the height of ``c'`` along the first axis nor its distance
  from a point ``P`` of that axis depends on ``q0``.

  * Skew first two axes: with ``W = w_x + i w_y`` and ``u = conj(W e^{i q1})`` the two equations are a constant 2×2
    system in ``u``, and ``|u|² = |W|²`` gives ``g(q2)``, a trigonometric polynomial of degree 2.
  * First two axes that meet (the PUMA): with ``P`` their common point the distance fixes ``q2`` (one sinusoid) and
    the height then ``q1`` (another).
  * Then ``q0`` turns the point onto ``c'``, and the wrist: with ``M = R_3ᵀ R R6ᵀ = Rz(q3) R4 Rz(q4) R5 Rz(q5)``,
    the z component of ``R4 Rz(q4) (R5 e_z) = Rz(−q3) M e_z`` does not depend on ``q3``: a sinusoid in ``q4`` with
    two solutions, then ``q3`` and ``q5`` by one rotation each.
* **Three parallel axes** (:data:`PARALLEL`). The parallel axes' direction, seen from the fifth joint's frame, and
  the height along them of the fifth joint's origin (``rho`` and ``height``) do not depend on ``q1``-``q3``: two
  equations in ``(cos q0, sin q0)`` whose coefficients are affine in ``(cos q5, sin q5)``, so ``g(q5)``. Then ``q4``
  by a turn, a planar elbow with two solutions (``q2``, then ``q1``) and ``q3`` closing the rotation.

Roots of ``g`` (``nc² + ns² − det² r²`` of the 2×2 system) are bracketed on :data:`GRID` points and refined by the
Illinois rule; a cell whose ends have ``g`` of one sign but ``g'`` of opposite signs, turning towards zero, holds two
roots where ``g`` changes sign at the extremum (a target beside a fold).

This module finds the geometry (:func:`decoupling`, NumPy) and computes the seeds on the torch backend (:func:`seeds`,
batched). :mod:`torchik.ik._compiled.decoupled` computes the same seeds, in the same order, in the compiled kernels.
"""

from __future__ import annotations

import math
import weakref
from typing import NamedTuple

import numpy as np
import torch
from torch import Tensor

from torchik.ik.links import chain_links

__all__ = ["EXACT_TOL", "GRID", "ILLINOIS_STEPS", "NEAR_TOL", "PARALLEL", "ROOTS", "ROOT_TOL", "SEEDS", "SPHERICAL",
           "Decoupling", "decoupling", "geometry", "no_decoupling", "robot_decoupling",
           "seeds"]

GRID = 64
"""Points of ``g(q2)`` over one turn on which its roots are bracketed."""
ROOTS = 8
"""The most roots of ``g`` kept (a trigonometric polynomial of degree 4, the parallel family's, has at most 8 in a
turn)."""
SEEDS = 2 * ROOTS
"""The most seeds of the decoupling: two wrists per position."""
ILLINOIS_STEPS = 40
"""The most Illinois steps per bracketed root (each stops once its bracket is below :data:`ROOT_TOL`)."""
ROOT_TOL = 1e-13
"""Bracket width (rad) at which a root of ``g`` is taken."""
EXACT_TOL = 1e-9
"""The last three axes meet in a point when each lies within this many reaches of it: the decoupling is exact and
``solve_all`` ends with it."""
NEAR_TOL = 1e-3
"""Within this many reaches the decoupled seeds come first and the rest of the search follows."""


SPHERICAL, PARALLEL = 1, 2
"""The decoupled families: the last three axes meet in a point; the second, third and fourth axes are parallel."""


class Decoupling(NamedTuple):
    """The decoupling's geometry (:func:`decoupling`): ``kind`` 0 where it does not apply."""

    kind: int  # 0, SPHERICAL or PARALLEL
    exact: bool  # the axes meet (are parallel) within EXACT_TOL: solve_all ends with the decoupling
    intersecting: bool  # SPHERICAL: the first two axes meet, in the point at height `shift` of the first
    shift: float  # SPHERICAL: the height along the first axis (its joint's frame) of the point distances are taken from
    centre: np.ndarray  # [3] SPHERICAL: the wrist centre in the fourth joint's frame (before its motion), on its axis
    tool: np.ndarray  # [3] SPHERICAL: the same point in the tool frame
    rho: np.ndarray  # [3] PARALLEL: the parallel axes' direction in the fifth joint's frame, (R2 R3 R4)ᵀ e_z
    height: float  # PARALLEL: the fifth joint's origin's height along them, plus k1 · t1 (see _parallel_rows)

    @property
    def used(self) -> bool:
        return self.kind != 0


def no_decoupling() -> Decoupling:
    """The record of an arm the decoupling does not apply to."""
    return Decoupling(0, False, False, 0.0, np.zeros(3), np.zeros(3), np.zeros(3), 0.0)


def _homogeneous(link: np.ndarray) -> np.ndarray:
    out = np.eye(4)
    out[:3] = link
    return out


def _spherical(links: np.ndarray, length: float) -> Decoupling:
    """The decoupling of a chain (:func:`torchik.ik.links.chain_links`) of six angular joints by its wrist centre, or
    :func:`no_decoupling`.

    It applies where the last three axes meet within :data:`NEAR_TOL` reaches ``length`` of one
    point (the least-squares point of the three lines), whose first two axes are not parallel (the distances from the
    first axis would then not fix the second joint; that case is not decoupled) and whose fifth axis is not parallel
    to the fourth. The first two axes meet when they pass within :data:`EXACT_TOL` reaches of each other."""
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
        return no_decoupling()
    centre = np.linalg.solve(gram, rhs)
    off = max(float(np.linalg.norm((np.eye(3) - np.outer(d, d)) @ (centre - p))) for p, d in zip(points, dirs))
    wrist_ok = math.hypot(r4[2, 0] * r5[0, 2] + r4[2, 1] * r5[1, 2], r4[2, 1] * r5[0, 2] - r4[2, 0] * r5[1, 2]) > 1e-9
    # the first two axes, in the first joint's frame: z through 0, and d1 through t1
    t1, d1 = links[1][:, 3], links[1][:, 2]
    normal = np.cross([0.0, 0.0, 1.0], d1)
    if off > NEAR_TOL * length or np.linalg.norm(normal) < 1e-9 or not wrist_ok:
        return no_decoupling()
    gap = abs(float(t1 @ normal)) / float(np.linalg.norm(normal))  # the distance between the first two axes
    intersecting = gap <= EXACT_TOL * length
    shift = 0.0
    if intersecting:  # the point of the first axis nearest the second: t1 + s d1 = h e_z
        (_, shift), *_ = np.linalg.lstsq(np.stack([d1, [0.0, 0.0, -1.0]], 1), -t1, rcond=None)
        shift = float(shift)
    tail = _homogeneous(links[4]) @ _homogeneous(links[5]) @ _homogeneous(links[6])  # q3 = q4 = q5 = 0
    tool = np.linalg.solve(tail, np.append(centre, 1.0))[:3]
    return Decoupling(SPHERICAL, off <= EXACT_TOL * length, intersecting, shift, centre, tool, np.zeros(3), 0.0)


def _parallel(links: np.ndarray) -> Decoupling:
    """The decoupling of a chain of six angular joints whose second, third and fourth axes are parallel (the UR
    family), or :func:`no_decoupling`: within :data:`NEAR_TOL` rad, exact within :data:`EXACT_TOL`. The first axis
    must not be parallel to them."""
    r1, r2, r3, r4 = (links[i][:, :3] for i in range(1, 5))
    t1, t2, t3, t4 = (links[i][:, 3] for i in range(1, 5))
    tilt = max(math.hypot(r[0, 2], r[1, 2]) for r in (r2, r3))  # R e_z = ±e_z when parallel
    k1 = r1[:, 2]
    if tilt > NEAR_TOL or math.hypot(k1[0], k1[1]) < 1e-9 or np.linalg.norm(t3) < 1e-9:
        return no_decoupling()
    rho = (r2 @ r3 @ r4)[2].copy()
    height = float((t2 + r2 @ (t3 + r3 @ t4))[2] + k1 @ t1)
    return Decoupling(PARALLEL, tilt <= EXACT_TOL, False, 0.0, np.zeros(3), np.zeros(3), rho, height)


def decoupling(links: np.ndarray, angular: np.ndarray, length: float) -> Decoupling:
    """The decoupling of a chain (:func:`torchik.ik.links.chain_links`; ``length`` its reach), or :func:`no_decoupling`: six angular
    joints, whose last three axes meet in a point (:func:`_spherical`) or whose second, third and fourth axes are
    parallel (:func:`_parallel`), the first that applies (an exact one before a near one)."""
    if links.shape[0] != 7 or not bool(np.all(angular)):
        return no_decoupling()
    found = [d for d in (_spherical(links, length), _parallel(links)) if d.used]
    found.sort(key=lambda d: not d.exact)
    return found[0] if found else no_decoupling()


def robot_decoupling(robot, links: np.ndarray | None = None, angular: np.ndarray | None = None) -> Decoupling:
    """:func:`decoupling` of ``robot``'s chain (``links``: its :func:`~torchik.ik.links.chain_links`, computed when None; none for a
    chain that :meth:`torchik.robots.Robot.serial_chain_arrays` cannot export)."""
    if not robot.exports_serial_chain or robot.dof != 6:
        return no_decoupling()
    if links is None:
        links = chain_links(*robot.serial_chain_arrays()[:3])[0]
    if angular is None:
        angular = np.array([t in ("revolute", "continuous") for t in robot.joint_types])
    return decoupling(links, angular, float(robot.reach))


# ----------------------------------------------------------------------------------------------------------------
# The torch backend's seeds (torchik.ik._compiled.decoupled computes the same, in the same order)


def _rz(q: Tensor) -> Tensor:
    c, s = torch.cos(q), torch.sin(q)
    z, o = torch.zeros_like(q), torch.ones_like(q)
    return torch.stack([torch.stack([c, -s, z], -1), torch.stack([s, c, z], -1), torch.stack([z, z, o], -1)], -2)


def _parts(q: Tensor, coef: Tensor) -> tuple[list[Tensor], list[Tensor]]:
    """The seven coefficients at ``q [B, N]`` (``coef [B, 7, 5]``: 1, cos q, sin q, cos 2q, sin 2q parts) and their
    derivatives."""
    c, s = torch.cos(q), torch.sin(q)
    c2, s2 = c * c - s * s, 2.0 * s * c
    col = [coef[:, :, j, None] for j in range(5)]
    v = [col[0][:, i] + col[1][:, i] * c + col[2][:, i] * s + col[3][:, i] * c2 + col[4][:, i] * s2 for i in range(7)]
    dv = [col[2][:, i] * c - col[1][:, i] * s + 2.0 * (col[4][:, i] * c2 - col[3][:, i] * s2) for i in range(7)]
    return v, dv


def _g(q: Tensor, coef: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """``g(q) = nc² + ns² − det² r²`` of the 2×2 system at ``q [B, N]``: ``(g, nc, ns, det)``
    (:func:`torchik.ik._compiled.decoupled._g`)."""
    (a, b, cc, d, e, f, r2), _ = _parts(q, coef)
    det = a * e - b * d
    nc = cc * e - b * f
    ns = a * f - cc * d
    return nc * nc + ns * ns - det * det * r2, nc, ns, det


def _slope(q: Tensor, coef: Tensor) -> Tensor:
    """``g'(q)`` (:func:`_g`)."""
    (a, b, cc, d, e, f, r2), (da, db, dcc, dd, de, df, dr2) = _parts(q, coef)
    det, nc, ns = a * e - b * d, cc * e - b * f, a * f - cc * d
    ddet = da * e + a * de - db * d - b * dd
    dnc = dcc * e + cc * de - db * f - b * df
    dns = da * f + a * df - dcc * d - cc * dd
    return 2.0 * (nc * dnc + ns * dns - det * ddet * r2) - det * det * dr2


def _quarters(like: Tensor) -> Tensor:
    """``[0, π/2, π]`` in ``like``'s dtype and device."""
    return torch.tensor([0.0, 0.5 * math.pi, math.pi], dtype=like.dtype, device=like.device)


def _affine(row: Tensor) -> Tensor:
    """The 1, cos, sin parts ``[B, K, 3]`` of functions affine in ``(cos q, sin q)`` from their values ``[B, 3, K]`` at
    q = 0, π/2, π."""
    mid = 0.5 * (row[:, 0] + row[:, 2])
    return torch.stack([mid, 0.5 * (row[:, 0] - row[:, 2]), row[:, 1] - mid], -1)


def _fit(row: Tensor) -> Tensor:
    """``coef [B, 7, 5]``: rows 0-5 affine from their values ``[B, 3, >= 6]`` at q = 0, π/2, π; row 6 (r²) 1."""
    coef = row.new_zeros(row.shape[0], 7, 5)
    coef[:, :6, :3] = _affine(row[..., :6])
    coef[:, 6, 0] = 1.0
    return coef


def _illinois(lo: Tensor, hi: Tensor, glo: Tensor, ghi: Tensor, coef: Tensor, slope: bool = False) -> Tensor:
    """A root of ``g`` (``g'`` where ``slope``) in each bracket ``lo < hi`` (its values there of opposite signs): the
    Illinois rule (regula falsi, the end kept twice in a row with its value halved), the last point evaluated."""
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
        gx = _slope(x, coef) if slope else _g(x, coef)[0]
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


def _sinusoid(a: Tensor, b: Tensor, c: Tensor) -> tuple[Tensor, Tensor]:
    """The solutions of ``a cos x + b sin x = c``: ``([..., 2] (φ + acos, φ − acos), whether there are any)`` (a
    tangency within 1e-9 as a double root; :func:`torchik.ik._compiled.decoupled._sinusoid`)."""
    rho = torch.hypot(a, b)
    x = c / torch.where(rho > 0, rho, 1.0)
    ok = (rho > 0) & (x.abs() <= 1.0 + 1e-9)
    phi, spread = torch.atan2(b, a), torch.acos(x.clamp(-1.0, 1.0))
    return torch.stack([phi + spread, phi - spread], -1), ok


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


def _roots(coef: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """The roots of ``g`` (:func:`torchik.ik._compiled.decoupled._roots`): ``(valid, q, p)``, ``[B, ROOTS]`` each,
    in increasing ``q``, with ``p = atan2(ns / det, nc / det)``."""
    bsz, dt, dev = coef.shape[0], coef.dtype, coef.device
    step = 2.0 * math.pi / GRID
    qs = -math.pi + torch.arange(GRID + 1, dtype=dt, device=dev) * step
    grid, slopes = _g(qs.expand(bsz, -1), coef)[0], _slope(qs.expand(bsz, -1), coef)
    ga, gb, sa, sb = grid[:, :-1], grid[:, 1:], slopes[:, :-1], slopes[:, 1:]
    lo, hi = qs[:-1].expand(bsz, -1), qs[1:].expand(bsz, -1)
    zero = ga == 0
    change = ~zero & (ga * gb < 0)
    turn = ~zero & ~change & (sa * sb < 0) & (sa * ga < 0)  # g turns towards zero inside the cell
    q = _illinois(lo, torch.where(turn, hi, lo), sa, sb, coef, slope=True)  # the extremum
    gq = _g(q, coef)[0]
    pair = turn & (gq * ga < 0)
    # two root slots per cell: the cell's root (or the first of a pair), the second of a pair
    b_lo = torch.stack([lo, q], -1)
    b_hi = torch.stack([torch.where(pair, q, torch.where(zero, lo, hi)), hi], -1)
    b_glo = torch.stack([ga, gq], -1)
    b_ghi = torch.stack([torch.where(pair, gq, gb), gb], -1)
    valid = torch.stack([zero | change | pair, pair], -1)
    valid, b_lo, b_hi, b_glo, b_ghi = _front(valid.reshape(bsz, -1), ROOTS,
                                             *(x.reshape(bsz, -1) for x in (b_lo, b_hi, b_glo, b_ghi)))
    b_hi = torch.where(valid, b_hi, b_lo)
    root = _illinois(b_lo, b_hi, b_glo, b_ghi, coef)
    _, nc, ns, det = _g(root, coef)
    valid = valid & (det != 0)
    safe = torch.where(det != 0, det, 1.0)
    return _front(valid, ROOTS, root, torch.atan2(ns / safe, nc / safe))


def _vec(m: Tensor, x: Tensor) -> Tensor:
    """``m x`` for ``m [..., 3, 3]``, ``x [..., 3]``."""
    return (m @ x[..., None])[..., 0]


def _spherical_seeds(goal: Tensor, rr: Tensor, tt: Tensor, dec: Decoupling) -> tuple[Tensor, Tensor]:
    """``(theta [B, 2 ROOTS, 6] in chain order, valid)`` of :func:`torchik.ik._compiled.decoupled._spherical`."""
    bsz, dt, dev = goal.shape[0], goal.dtype, goal.device
    centre = torch.as_tensor(dec.centre, dtype=dt, device=dev)
    tool = torch.as_tensor(dec.tool, dtype=dt, device=dev)
    shift = torch.tensor([0.0, 0.0, dec.shift], dtype=dt, device=dev)
    cp = (_vec(goal[:, :3, :3], tool) + goal[:, :3, 3] - tt[0]) @ rr[0] - shift  # R0ᵀ (c − t0) − P
    m = (tt[1] - shift) @ rr[1]  # R1ᵀ (t1 − P)
    k = rr[1][2]
    v = _vec(rr[3], centre) + tt[3]
    c1 = cp[:, 2] - tt[1, 2] + dec.shift
    c2 = 0.5 * ((cp * cp).sum(-1) - (m * m).sum())

    def w_of(q):  # w(q2) = t2 + R2 Rz(q2) v
        return tt[2] + _vec(rr[2], _vec(_rz(q), v))

    def rows(q):  # the equations in u = conj(W e^{i q1}), then w_z and |w|² [B, N, 8]
        w = w_of(q.expand(bsz, -1) if q.ndim == 1 else q)
        one = torch.ones_like(w[..., 0])
        ww = (w * w).sum(-1)
        return torch.stack([k[0] * one, -k[1] * one, c1[:, None] - k[2] * w[..., 2], m[0] * one, -m[1] * one,
                            c2[:, None] - 0.5 * ww - m[2] * w[..., 2], w[..., 2], ww], -1)

    if dec.intersecting:  # the distance from P fixes q2 (a sinusoid), the height then q1
        f = rows(_quarters(goal))[..., 5]
        mid = 0.5 * (f[:, 0] + f[:, 2])
        q2, ok2 = _sinusoid(0.5 * (f[:, 0] - f[:, 2]), f[:, 1] - mid, -mid)  # [B, 2]
        w = w_of(q2)
        q1, ok1 = _sinusoid(k[0] * w[..., 0] + k[1] * w[..., 1], k[1] * w[..., 0] - k[0] * w[..., 1],
                            c1[:, None] - k[2] * w[..., 2])  # [B, 2, 2]
        valid = (ok2[:, None] & ok1)[..., None].expand(-1, -1, 2).reshape(bsz, -1)
        valid, q2, q1 = _front(valid, ROOTS, q2[..., None].expand(-1, -1, 2).reshape(bsz, -1), q1.reshape(bsz, -1))
    else:  # |u|² = |W|² = |w|² − w_z²: degree 2 in q2
        row = rows(_quarters(goal))
        coef = _fit(row)
        z0, zc, zs = _affine(row[..., 6:7])[:, 0].unbind(-1)
        n0, nc, ns = _affine(row[..., 7:8])[:, 0].unbind(-1)
        coef[:, 6] = torch.stack([n0 - z0 * z0 - 0.5 * (zc * zc + zs * zs), nc - 2.0 * z0 * zc, ns - 2.0 * z0 * zs,
                                  -0.5 * (zc * zc - zs * zs), -zc * zs], -1)
        valid, q2, arg_u = _roots(coef)
        w = w_of(q2)
        q1 = -arg_u - torch.atan2(w[..., 1], w[..., 0])  # e^{i q1} = conj(u) / W
    w = w_of(q2)
    u = tt[1] + _vec(rr[1], _vec(_rz(q1), w))
    q0 = torch.atan2(cp[:, 1], cp[:, 0])[:, None] - torch.atan2(u[..., 1], u[..., 0])
    rot = rr[0] @ _rz(q0) @ rr[1] @ _rz(q1) @ rr[2] @ _rz(q2) @ rr[3]  # [B, R, 3, 3]
    mm = rot.transpose(-1, -2) @ goal[:, None, :3, :3] @ rr[6].T
    r4, r5 = rr[4], rr[5]
    ux, uy, uz = r5[0, 2], r5[1, 2], r5[2, 2]
    alpha = (r4[2, 0] * ux + r4[2, 1] * uy).expand_as(q0)
    beta = (r4[2, 1] * ux - r4[2, 0] * uy).expand_as(q0)
    q4, okw = _sinusoid(alpha, beta, mm[..., 2, 2] - r4[2, 2] * uz)  # [B, R, 2]
    y = (r4 @ _rz(q4) @ r5[:, 2:3])[..., 0]
    q3 = torch.atan2(mm[..., 1, 2], mm[..., 0, 2])[..., None] - torch.atan2(y[..., 1], y[..., 0])
    n = (_rz(q3) @ r4 @ _rz(q4) @ r5).transpose(-1, -2) @ mm[:, :, None]
    q5 = torch.atan2(n[..., 1, 0], n[..., 0, 0])
    theta = torch.stack([x[..., None].expand_as(q4) for x in (q0, q1, q2)] + [q3, q4, q5], -1)
    return theta.reshape(bsz, -1, 6), (valid & okw)[..., None].expand(-1, -1, 2).reshape(bsz, -1)


def _parallel_seeds(goal: Tensor, rr: Tensor, tt: Tensor, dec: Decoupling) -> tuple[Tensor, Tensor]:
    """``(theta [B, 2 ROOTS, 6] in chain order, valid)`` of :func:`torchik.ik._compiled.decoupled._parallel`."""
    bsz, dt, dev = goal.shape[0], goal.dtype, goal.device
    rho = torch.as_tensor(dec.rho, dtype=dt, device=dev)
    qm = rr[0].T @ goal[:, :3, :3] @ rr[6].T  # Q = R0ᵀ R R6ᵀ [B, 3, 3]
    base = (goal[:, :3, 3] - tt[0]) @ rr[0]
    g5 = -(tt[5] @ rr[5])  # −R5ᵀ t5
    r5z, k1 = rr[5][2], rr[1][:, 2]

    def yz(q):  # y(q5), z(q5) [B, N, 3]
        rz = _rz(-q)
        y = _vec(qm[:, None], _vec(rz, r5z))
        z = base[:, None] + _vec(qm[:, None], _vec(rz, g5) - tt[6])
        return y, z

    def rows(q):
        y, z = yz(q.expand(bsz, -1) if q.ndim == 1 else q)
        return torch.stack([y[..., 0] * k1[0] + y[..., 1] * k1[1], y[..., 1] * k1[0] - y[..., 0] * k1[1],
                            rho[2] - y[..., 2] * k1[2], z[..., 0] * k1[0] + z[..., 1] * k1[1],
                            z[..., 1] * k1[0] - z[..., 0] * k1[1], dec.height - z[..., 2] * k1[2]], -1)

    valid, q5, q0 = _roots(_fit(rows(_quarters(goal))))
    _, z = yz(q5)
    b = _vec(rr[5] @ _rz(q5) @ qm[:, None].transpose(-1, -2) @ _rz(q0), k1)
    q4 = torch.atan2(rho[1], rho[0]) - torch.atan2(b[..., 1], b[..., 0])
    pr = rr[1].T @ _rz(-q0) @ qm[:, None] @ _rz(-q5) @ rr[5].T @ _rz(-q4)  # [B, R, 3, 3]
    o3 = _vec(pr, -(tt[4] @ rr[4])) + _vec(rr[1].T, _vec(_rz(-q0), z) - tt[1])
    m2, t2, t3 = tt[2] @ rr[2], tt[2], tt[3]
    alpha = (m2[0] * t3[0] + m2[1] * t3[1]).expand_as(q0)
    beta = (m2[1] * t3[0] - m2[0] * t3[1]).expand_as(q0)
    gamma = 0.5 * ((o3 * o3).sum(-1) - t2 @ t2 - t3 @ t3) - m2[2] * t3[2]
    q2, ok2 = _sinusoid(alpha, beta, gamma)  # [B, R, 2]
    u = t2 + _vec(rr[2], _vec(_rz(q2), t3))
    q1 = torch.atan2(o3[..., 1], o3[..., 0])[..., None] - torch.atan2(u[..., 1], u[..., 0])
    n = (_rz(q1) @ rr[2] @ _rz(q2) @ rr[3]).transpose(-1, -2) @ (pr @ rr[4].T)[:, :, None]
    q3 = torch.atan2(n[..., 1, 0], n[..., 0, 0])
    theta = torch.stack([q0[..., None].expand_as(q2), q1, q2, q3] + [x[..., None].expand_as(q2) for x in (q4, q5)], -1)
    return theta.reshape(bsz, -1, 6), (valid & ok2)[..., None].expand(-1, -1, 2).reshape(bsz, -1)


def seeds(goal: Tensor, links: np.ndarray, order: np.ndarray, dec: Decoupling) -> tuple[Tensor, Tensor]:
    """The decoupled seeds of full poses ``goal [B, 4, 4]`` (:func:`torchik.ik._compiled.decoupled.decoupled`, the
    same order): ``(seeds [B, SEEDS, 6] by joint, ok [B, SEEDS])``. In increasing ``q2`` (``q5`` for
    :data:`PARALLEL`), each position with its two wrists (elbows), ``+acos`` first."""
    lk = torch.as_tensor(links, dtype=goal.dtype, device=goal.device)
    chain, ok = (_spherical_seeds if dec.kind == SPHERICAL else _parallel_seeds)(goal, lk[:, :, :3], lk[:, :, 3], dec)
    theta = torch.empty_like(chain)
    theta[..., torch.as_tensor(order, device=goal.device)] = chain
    return _front(ok, SEEDS, theta)[::-1]


_GEOMETRY: "weakref.WeakKeyDictionary" = weakref.WeakKeyDictionary()
"""robot -> (its chain arrays, :func:`geometry`'s answer): the torch backend asks on every ``solve_all`` call (1 ms
to compute on a UR5)."""


def geometry(robot) -> tuple[np.ndarray, np.ndarray, Decoupling]:
    """``(links, order, decoupling)`` of ``robot`` for :func:`seeds` (:func:`no_decoupling` where it does not apply;
    the links are then empty), kept per robot while its chain arrays are the same objects."""
    if not robot.exports_serial_chain or robot.dof != 6:
        return np.zeros((0, 3, 4)), np.zeros(0, dtype=np.int64), no_decoupling()
    arrays = robot.serial_chain_arrays()
    try:
        hit = _GEOMETRY.get(robot)
    except TypeError:  # not weakly referenceable: computed each time
        hit = None
    if hit is not None and hit[0] is arrays:
        return hit[1]
    links, order = chain_links(*arrays[:3])
    out = (links, order, robot_decoupling(robot, links))
    try:
        _GEOMETRY[robot] = (arrays, out)
    except TypeError:
        pass
    return out
