"""The compiled backend of the pose solver (numba, ``pip install torchik[fast]``): :mod:`torchik.ik.spec` in loops.

One serial kernel call does a batch; from :data:`PARALLEL_MIN` targets the batch is split into contiguous parts run
on :func:`torchik._numba.threads` threads at once (the kernels release the GIL), so ``torch.set_num_threads(1)``
makes it single-threaded (a numba ``parallel=True`` variant would be a second compilation of every kernel). A query
costs microseconds and no Python: the torch backend spends about 0.1 ms of dispatch per step at batch 1. Each target tries its seeds one after the other,
in the order of the specification, and stops at the first that converges.

Everything here is unchecked and float64; :class:`torchik.ik.PoseIK` validates at the edge and builds the records
(:class:`Arm`, :class:`Params`, :class:`Tables`) once. Nothing is compiled until the first call, and nothing here
is imported without numba (:mod:`torchik._numba`).
"""

from __future__ import annotations

import math
import os
from concurrent.futures import ThreadPoolExecutor
from typing import NamedTuple

import numpy as np

from torchik._numba import njit

_TWO_PI = 2 * math.pi
_TINY = np.finfo(np.float64).tiny


class Arm(NamedTuple):
    """The chain and its limits as the kernels read them (:func:`arm`, from
    :meth:`torchik.robots.Robot.serial_chain_arrays`)."""

    links: np.ndarray  # [dof + 1, 3, 4]: the fixed transform before each actuated joint's motion, then the tail
    order: np.ndarray  # [dof] int64: the actuated joint moved after links[i]
    prismatic: np.ndarray  # [dof] bool
    lower: np.ndarray  # [dof]
    upper: np.ndarray  # [dof]
    wrap: np.ndarray  # [dof] bool
    colscale: np.ndarray  # [dof]: L for prismatic joints, else 1
    angular: np.ndarray  # [dof] bool: revolute and continuous joints (compared modulo 2π)


def _z_frame(k: np.ndarray) -> np.ndarray:
    """A rotation ``A [3, 3]`` with ``A e_z = k`` (a signed permutation when ``k`` is a coordinate axis)."""
    helper = np.eye(3)[int(np.argmin(np.abs(k)))]  # the coordinate axis least aligned with k
    u = np.cross(helper, k)
    u /= np.linalg.norm(u)
    if np.abs(k).max() == 1.0:  # exact for the axes URDFs use: u, v, k coordinate axes up to sign
        u = np.round(u)
    return np.stack([u, np.cross(k, u), k], axis=1)


def arm(origins: np.ndarray, joint: np.ndarray, axis: np.ndarray, prismatic: np.ndarray, lower, upper, wrap, colscale,
        angular) -> Arm:
    """The kernels' chain from :meth:`torchik.robots.Robot.serial_chain_arrays`: fixed steps are multiplied into the
    next joint's origin, and each joint frame is turned so that its axis is z.

    With ``A e_z = k``, a rotation (translation) about (along) ``k`` is ``A Rz(q) Aᵀ`` (``A Tz(q) Aᵀ``), so
    ``links[i] = A_{i−1}ᵀ · (steps from joint i − 1 to joint i) · A_i`` and the pose is
    ``links[0] M_0(q) links[1] ... M_{dof−1}(q) links[dof]`` with ``M`` a rotation about or a translation along z.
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
    return Arm(links, order, np.asarray(prismatic, dtype=np.bool_), lower, upper, wrap, colscale, angular)


class Params(NamedTuple):
    """The LM's and the seed order's scalars (see :class:`torchik.ik.spec.IKSettings`); tolerances squared."""

    max_iter: int
    tol2: float
    rot_tol2: float
    damping: float
    error_damping: float
    stall_window: int
    stall_factor: float
    length: float
    top_seeds: int
    max_seeds: int
    sibling_sources: int
    all_seeds: int
    stages: int
    stage_iter: int
    fail_streak: int
    branches: int  # resolved from the sibling table (:func:`torchik.ik._torch.branch_count`)


class Tables(NamedTuple):
    """Seed tables (:func:`torchik.ik._torch.seed_tables`), prototypes in group order, features as columns."""

    cols: np.ndarray  # [9, Q]
    theta: np.ndarray  # [Q, dof]
    pose: np.ndarray  # [Q, 3, 4]
    rank_map: np.ndarray  # [Q, dof, 6]
    seed_map: np.ndarray  # [Q, dof, 6]
    centres: np.ndarray  # [9, G]
    radius: np.ndarray  # [G]
    start: np.ndarray  # [G + 1]
    largest: int
    restarts: np.ndarray  # [R, dof]
    sibling: np.ndarray  # [Q, S, dof]
    sibling_ok: np.ndarray  # [Q, S] bool
    sibling_map: np.ndarray  # [Q, S, dof, 6]


@njit(cache=True, nogil=True)
def _forward(theta, links, order, prismatic, rot, pos, zs, ps):
    """Pose (``rot [3, 3]``, ``pos [3]``), each joint's world axis ``zs [dof, 3]`` and origin ``ps [dof, 3]``."""
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = 1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0
    p0, p1, p2 = 0.0, 0.0, 0.0
    dof = order.shape[0]
    for i in range(dof + 1):
        a = links[i]  # the pose times a: rotation columns and translation
        c00 = r00 * a[0, 0] + r01 * a[1, 0] + r02 * a[2, 0]
        c10 = r10 * a[0, 0] + r11 * a[1, 0] + r12 * a[2, 0]
        c20 = r20 * a[0, 0] + r21 * a[1, 0] + r22 * a[2, 0]
        c01 = r00 * a[0, 1] + r01 * a[1, 1] + r02 * a[2, 1]
        c11 = r10 * a[0, 1] + r11 * a[1, 1] + r12 * a[2, 1]
        c21 = r20 * a[0, 1] + r21 * a[1, 1] + r22 * a[2, 1]
        c02 = r00 * a[0, 2] + r01 * a[1, 2] + r02 * a[2, 2]
        c12 = r10 * a[0, 2] + r11 * a[1, 2] + r12 * a[2, 2]
        c22 = r20 * a[0, 2] + r21 * a[1, 2] + r22 * a[2, 2]
        p0, p1, p2 = (r00 * a[0, 3] + r01 * a[1, 3] + r02 * a[2, 3] + p0,
                      r10 * a[0, 3] + r11 * a[1, 3] + r12 * a[2, 3] + p1,
                      r20 * a[0, 3] + r21 * a[1, 3] + r22 * a[2, 3] + p2)
        r02, r12, r22 = c02, c12, c22
        if i == dof:
            r00, r10, r20, r01, r11, r21 = c00, c10, c20, c01, c11, c21
            break
        q = order[i]
        zs[q, 0], zs[q, 1], zs[q, 2] = c02, c12, c22
        ps[q, 0], ps[q, 1], ps[q, 2] = p0, p1, p2
        t = theta[q]
        if prismatic[q]:  # along z
            r00, r10, r20, r01, r11, r21 = c00, c10, c20, c01, c11, c21
            p0, p1, p2 = p0 + t * c02, p1 + t * c12, p2 + t * c22
        else:  # about z: the first two columns turn by t
            c, sn = math.cos(t), math.sin(t)
            r00, r10, r20 = c * c00 + sn * c01, c * c10 + sn * c11, c * c20 + sn * c21
            r01, r11, r21 = c * c01 - sn * c00, c * c11 - sn * c10, c * c21 - sn * c20
    rot[0, 0], rot[0, 1], rot[0, 2] = r00, r01, r02
    rot[1, 0], rot[1, 1], rot[1, 2] = r10, r11, r12
    rot[2, 0], rot[2, 1], rot[2, 2] = r20, r21, r22
    pos[0], pos[1], pos[2] = p0, p1, p2


@njit(cache=True, nogil=True)
def _jacobian(pos, zs, ps, prismatic, jac):
    """Geometric Jacobian ``jac [6, dof]``: ``[z × (p_end − p_j); z]`` (revolute), ``[z; 0]`` (prismatic)."""
    for q in range(zs.shape[0]):
        zx, zy, zz = zs[q, 0], zs[q, 1], zs[q, 2]
        if prismatic[q]:
            jac[0, q], jac[1, q], jac[2, q] = zx, zy, zz
            jac[3, q], jac[4, q], jac[5, q] = 0.0, 0.0, 0.0
        else:
            rx, ry, rz = pos[0] - ps[q, 0], pos[1] - ps[q, 1], pos[2] - ps[q, 2]
            jac[0, q] = zy * rz - zz * ry
            jac[1, q] = zz * rx - zx * rz
            jac[2, q] = zx * ry - zy * rx
            jac[3, q], jac[4, q], jac[5, q] = zx, zy, zz


@njit(cache=True, nogil=True)
def _wrap(d):
    """``d`` modulo 2π into [−π, π) (a floor instead of Python's slower float modulo)."""
    return d - _TWO_PI * math.floor((d + math.pi) / _TWO_PI)


@njit(cache=True, nogil=True)
def _close(a, b, angular, radius):
    """Whether every joint of ``a`` is within ``radius`` of ``b`` (modulo 2π for ``angular`` joints)."""
    for q in range(a.shape[0]):
        d = a[q] - b[q]
        if angular[q]:
            d = _wrap(d)
        if abs(d) > radius:
            return False
    return True


@njit(cache=True, nogil=True)
def _project(theta, lower, upper, wrap):
    for q in range(theta.shape[0]):
        t = theta[q]
        if wrap[q]:
            x = upper[q] - t
            t = upper[q] - (x - _TWO_PI * math.floor(x / _TWO_PI))
        theta[q] = min(max(t, lower[q]), upper[q])


@njit(cache=True, nogil=True)
def _pose_error(goal, rot, pos, err):
    """``err [6]``: ``p* − p`` and the rotation vector of ``R* Rᵀ`` (unscaled, base frame)."""
    for i in range(3):
        err[i] = goal[i, 3] - pos[i]
    m01 = goal[0, 0] * rot[1, 0] + goal[0, 1] * rot[1, 1] + goal[0, 2] * rot[1, 2]
    m02 = goal[0, 0] * rot[2, 0] + goal[0, 1] * rot[2, 1] + goal[0, 2] * rot[2, 2]
    m10 = goal[1, 0] * rot[0, 0] + goal[1, 1] * rot[0, 1] + goal[1, 2] * rot[0, 2]
    m12 = goal[1, 0] * rot[2, 0] + goal[1, 1] * rot[2, 1] + goal[1, 2] * rot[2, 2]
    m20 = goal[2, 0] * rot[0, 0] + goal[2, 1] * rot[0, 1] + goal[2, 2] * rot[0, 2]
    m21 = goal[2, 0] * rot[1, 0] + goal[2, 1] * rot[1, 1] + goal[2, 2] * rot[1, 2]
    trace = 0.0
    for i in range(3):
        trace += goal[i, 0] * rot[i, 0] + goal[i, 1] * rot[i, 1] + goal[i, 2] * rot[i, 2]
    vx, vy, vz = m21 - m12, m02 - m20, m10 - m01
    sin2 = math.sqrt(vx * vx + vy * vy + vz * vz)
    f = math.atan2(sin2, trace - 1.0) / max(sin2, _TINY)
    err[3], err[4], err[5] = vx * f, vy * f, vz * f


@njit(cache=True, nogil=True)
def _to_target_frame(goal, mask, vec, tmp):
    """``vec [6]`` (or the rows of a ``[6, n]`` block) rotated into the target frame by ``R*ᵀ``, then masked."""
    n = vec.shape[1]
    for h in range(2):
        for c in range(n):
            for i in range(3):
                tmp[i] = goal[0, i] * vec[3 * h, c] + goal[1, i] * vec[3 * h + 1, c] + goal[2, i] * vec[3 * h + 2, c]
            for i in range(3):
                vec[3 * h + i, c] = tmp[i] * mask[3 * h + i]


@njit(cache=True, nogil=True)
def _scaled_error(goal, rot, pos, mask, partial, inv_length, err, err2, tmp):
    """The specification's error ``err [6]`` (scaled, masked) and its column view ``err2 [6, 1]`` (same memory)."""
    _pose_error(goal, rot, pos, err)
    for i in range(3):
        err[i] *= inv_length
    if partial:
        _to_target_frame(goal, mask, err2, tmp)


@njit(cache=True, nogil=True)
def _squares(err, length):
    ep2 = (err[0] * err[0] + err[1] * err[1] + err[2] * err[2]) * length * length
    er2 = err[3] * err[3] + err[4] * err[4] + err[5] * err[5]
    return ep2, er2


class _Work(NamedTuple):
    rot: np.ndarray
    pos: np.ndarray
    zs: np.ndarray
    ps: np.ndarray
    jac: np.ndarray
    err: np.ndarray
    err2: np.ndarray
    gram: np.ndarray
    x: np.ndarray
    dq: np.ndarray
    tmp3: np.ndarray
    history: np.ndarray
    last: np.ndarray  # [2]: the squared position (m²) and rotation errors at the last pose evaluated
    inv: np.ndarray  # [6]: the Cholesky factor's inverse diagonal


@njit(cache=True, nogil=True)
def _workspace(dof, max_iter):
    err2 = np.empty((6, 1))
    return _Work(
        np.empty((3, 3)), np.empty(3), np.zeros((dof, 3)), np.zeros((dof, 3)), np.empty((6, dof)),
        err2[:, 0], err2, np.empty((6, 6)), np.empty(6), np.empty(dof), np.empty(3), np.empty(max_iter + 1), np.empty(2),
        np.empty(6),
    )


@njit(cache=True, nogil=True)
def _lm(theta, goal, mask, partial, arm, params, work, stall):
    """Bounded LM of the specification from ``theta`` (in place). Steps taken if converged, else ``-1 − steps``."""
    rot, pos, zs, ps, jac, err, err2, gram, x, dq = (
        work.rot, work.pos, work.zs, work.ps, work.jac, work.err, work.err2, work.gram, work.x, work.dq
    )
    history = work.history
    dof = theta.shape[0]
    inv_length = 1.0 / params.length
    window = params.stall_window
    for it in range(params.max_iter + 1):
        if it == params.max_iter and params.tol2 < 0.0:  # plain steps (continuation): no test, no pose needed
            return -1 - it
        _forward(theta, arm.links, arm.order, arm.prismatic, rot, pos, zs, ps)
        _scaled_error(goal, rot, pos, mask, partial, inv_length, err, err2, work.tmp3)
        ep2, er2 = _squares(err, params.length)
        work.last[0], work.last[1] = ep2, er2
        if ep2 <= params.tol2 and er2 <= params.rot_tol2:
            return it
        if it == params.max_iter:
            return -1 - it
        s = 0.0
        for i in range(6):
            s += err[i] * err[i]
        history[it] = s
        if stall and it > window:
            old, recent = np.inf, np.inf
            for k in range(it + 1):
                if k <= it - window:
                    old = min(old, history[k])
                else:
                    recent = min(recent, history[k])
            if recent > params.stall_factor * old:
                return -1 - it
        lam = params.error_damping * s + params.damping
        _jacobian(pos, zs, ps, arm.prismatic, jac)
        for q in range(dof):
            c = arm.colscale[q]
            cl = inv_length * c
            jac[0, q] *= cl
            jac[1, q] *= cl
            jac[2, q] *= cl
            if c != 1.0:
                jac[3, q] *= c
                jac[4, q] *= c
                jac[5, q] *= c
        if partial:
            _to_target_frame(goal, mask, jac, work.tmp3)
        for i in range(6):
            for j in range(i + 1):
                gram[i, j] = 0.0
            gram[i, i] = lam
        for q in range(dof):
            j0, j1, j2, j3, j4, j5 = jac[0, q], jac[1, q], jac[2, q], jac[3, q], jac[4, q], jac[5, q]
            gram[0, 0] += j0 * j0
            gram[1, 0] += j1 * j0
            gram[1, 1] += j1 * j1
            gram[2, 0] += j2 * j0
            gram[2, 1] += j2 * j1
            gram[2, 2] += j2 * j2
            gram[3, 0] += j3 * j0
            gram[3, 1] += j3 * j1
            gram[3, 2] += j3 * j2
            gram[3, 3] += j3 * j3
            gram[4, 0] += j4 * j0
            gram[4, 1] += j4 * j1
            gram[4, 2] += j4 * j2
            gram[4, 3] += j4 * j3
            gram[4, 4] += j4 * j4
            gram[5, 0] += j5 * j0
            gram[5, 1] += j5 * j1
            gram[5, 2] += j5 * j2
            gram[5, 3] += j5 * j3
            gram[5, 4] += j5 * j4
            gram[5, 5] += j5 * j5
        inv = work.inv
        for j in range(6):  # Cholesky G = L Lᵀ in the lower triangle (1 / L_jj in inv), then L y = e, Lᵀ x = y
            d = gram[j, j]
            for k in range(j):
                d -= gram[j, k] * gram[j, k]
            if not d > 0.0:
                return -1 - it
            d = 1.0 / math.sqrt(d)
            inv[j] = d
            for i in range(j + 1, 6):
                acc = gram[i, j]
                for k in range(j):
                    acc -= gram[i, k] * gram[j, k]
                gram[i, j] = acc * d
        for i in range(6):
            acc = err[i]
            for k in range(i):
                acc -= gram[i, k] * x[k]
            x[i] = acc * inv[i]
        for i in range(5, -1, -1):
            acc = x[i]
            for k in range(i + 1, 6):
                acc -= gram[k, i] * x[k]
            x[i] = acc * inv[i]
        finite = True
        for q in range(dof):
            step = 0.0
            for i in range(6):
                step += jac[i, q] * x[i]
            dq[q] = step * arm.colscale[q]
            finite = finite and math.isfinite(dq[q])
        if not finite:
            return -1 - it
        for q in range(dof):
            theta[q] += dq[q]
        _project(theta, arm.lower, arm.upper, arm.wrap)
    return -1 - params.max_iter


@njit(cache=True, nogil=True)
def _final_error(theta, goal, mask, partial, arm, params, work):
    """Constrained position error (m) and rotation error (rad) of ``theta``."""
    _forward(theta, arm.links, arm.order, arm.prismatic, work.rot, work.pos, work.zs, work.ps)
    _scaled_error(goal, work.rot, work.pos, mask, partial, 1.0 / params.length, work.err, work.err2, work.tmp3)
    ep2, er2 = _squares(work.err, params.length)
    return math.sqrt(ep2), math.sqrt(er2)


@njit(cache=True, nogil=True)
def _distances2(feat, cols, nf, lo, hi, out):
    """``out[i − lo] = Σ_{f < nf} (feat_f − cols[f, i])²`` for ``lo <= i < hi``."""
    for i in range(hi - lo):
        out[i] = 0.0
    for f in range(nf):
        x = feat[f]
        row = cols[f]
        for i in range(hi - lo):
            t = x - row[lo + i]
            out[i] += t * t


@njit(cache=True, nogil=True)
def _insert(near, near_d, filled, i, d):
    """Insert prototype ``i`` at distance ``d`` into the sorted top list (ties: lower index first)."""
    top = near.shape[0]
    if filled == top and not (d < near_d[top - 1] or (d == near_d[top - 1] and i < near[top - 1])):
        return filled
    j = filled if filled < top else top - 1
    while j > 0 and (near_d[j - 1] > d or (near_d[j - 1] == d and near[j - 1] > i)):
        near[j], near_d[j] = near[j - 1], near_d[j - 1]
        j -= 1
    near[j], near_d[j] = i, d
    return filled + 1 if filled < top else filled


@njit(cache=True, nogil=True)
def _nearest(feat, tables, full, near, near_d, scratch):
    """The ``near.shape[0]`` nearest prototypes (exact; ties to the lower index), nearest first.

    Full 9-D features use the groups: a group is skipped when its triangle-inequality bound
    ``(|x − centre| − radius)²`` exceeds the current k-th distance (the group of smallest bound is scanned first).
    Position-only queries scan the position columns.
    """
    top = near.shape[0]
    cols = tables.cols
    filled = 0
    if not full:
        q = cols.shape[1]
        for lo in range(0, q, scratch.shape[0]):
            hi = min(q, lo + scratch.shape[0])
            _distances2(feat, cols, 3, lo, hi, scratch)
            for i in range(lo, hi):
                filled = _insert(near, near_d, filled, i, scratch[i - lo])
        return
    ng = tables.centres.shape[1]
    bound = np.empty(ng)
    _distances2(feat, tables.centres, 9, 0, ng, bound)
    first, first_bound = 0, np.inf
    for g in range(ng):
        lb = math.sqrt(bound[g]) - tables.radius[g]
        bound[g] = lb * lb if lb > 0.0 else 0.0
        if bound[g] < first_bound:
            first, first_bound = g, bound[g]
    for gi in range(-1, ng):
        g = first if gi < 0 else gi
        if gi == first or (filled == top and bound[g] > near_d[top - 1] * (1.0 + 1e-9)):
            continue
        lo, hi = tables.start[g], tables.start[g + 1]
        _distances2(feat, cols, 9, lo, hi, scratch)
        for i in range(lo, hi):
            filled = _insert(near, near_d, filled, i, scratch[i - lo])


@njit(cache=True, nogil=True)
def _proto_error(goal, tables, k, mask, partial, inv_length, err, err2, tmp):
    """The scaled, masked error from prototype ``k``'s pose to ``goal``, rotated back into the base frame."""
    _pose_error(goal, tables.pose[k, :, :3], tables.pose[k, :, 3], err)
    for i in range(3):
        err[i] *= inv_length
    if partial:
        _to_target_frame(goal, mask, err2, tmp)
        for h in range(2):  # back to the base frame: R* v
            for i in range(3):
                tmp[i] = goal[i, 0] * err[3 * h] + goal[i, 1] * err[3 * h + 1] + goal[i, 2] * err[3 * h + 2]
            for i in range(3):
                err[3 * h + i] = tmp[i]


@njit(cache=True, nogil=True)
def _feature(goal, length, feat):
    for i in range(3):
        feat[i] = goal[i, 3]
        feat[3 + i] = length * goal[i, 0]
        feat[6 + i] = length * goal[i, 1]


@njit(cache=True, nogil=True)
def _full_mask(mask):
    return mask[3] != 0.0 and mask[4] != 0.0 and mask[5] != 0.0


@njit(cache=True, nogil=True)
def _prepare(goal, mask, partial, tables, params, feat, errs, order):
    """Nearest candidates and their correction order. Returns ``(near, nearest squared distance)``."""
    nq = tables.cols.shape[1]
    dof = tables.theta.shape[1]
    _feature(goal, params.length, feat)
    top = min(params.top_seeds, nq)
    near = np.empty(top, dtype=np.int64)
    near_d = np.empty(top)
    _nearest(feat, tables, _full_mask(mask), near, near_d, np.empty(max(tables.largest, 64)))
    inv_length = 1.0 / params.length
    length2 = np.empty(top)
    e2 = np.empty((6, 1))
    tmp = np.empty(3)
    for c in range(top):
        k = near[c]
        _proto_error(goal, tables, k, mask, partial, inv_length, e2[:, 0], e2, tmp)
        acc = 0.0
        for q in range(dof):
            d = 0.0
            for i in range(6):
                d += tables.rank_map[k, q, i] * e2[i, 0]
            acc += d * d
        length2[c] = acc
        for i in range(6):
            errs[c, i] = e2[i, 0]
    o = np.argsort(length2, kind="mergesort")
    for c in range(top):
        order[c] = o[c]
    return near, near_d[0]


@njit(cache=True, nogil=True)
def _seed(attempt, goal, mask, partial, tables, params, feat, near, errs, order, rank, theta):
    """Seed number ``attempt`` of the specification's order into ``theta`` (projected by the caller)."""
    nq = tables.cols.shape[1]
    dof = tables.theta.shape[1]
    top = near.shape[0]
    ranked = min(params.max_seeds, nq)
    if attempt >= ranked:
        r = attempt - ranked
        for q in range(dof):
            theta[q] = tables.restarts[r, q]
        return rank
    e2 = np.empty((6, 1))
    if attempt < top:
        c = order[attempt]
        k = near[c]
        for i in range(6):
            e2[i, 0] = errs[c, i]
    else:
        if rank.shape[0] == 0:  # rare: a target that needs more seeds ranks all prototypes once
            dist = np.empty(nq)
            _distances2(feat, tables.cols, 9 if _full_mask(mask) else 3, 0, nq, dist)
            rank = np.argsort(dist, kind="mergesort")
        k = rank[attempt]
        _proto_error(goal, tables, k, mask, partial, 1.0 / params.length, e2[:, 0], e2, np.empty(3))
    for q in range(dof):
        d = tables.theta[k, q]
        for i in range(6):
            d += tables.seed_map[k, q, i] * e2[i, 0]
        theta[q] = d
    return rank


@njit(cache=True, nogil=True)
def _solve_one(b, goals, masks, partials, tables, arm, params, out, ok, nearest, iters, seeds, pos_err, rot_err):
    goal, mask, partial = goals[b], masks[b], partials[b]
    dof = tables.theta.shape[1]
    nq = tables.cols.shape[1]
    top = min(params.top_seeds, nq)
    feat = np.empty(9)
    errs = np.empty((top, 6))
    order = np.empty(top, dtype=np.int64)
    near, nearest[b] = _prepare(goal, mask, partial, tables, params, feat, errs, order)
    work = _workspace(dof, params.max_iter)
    theta = np.empty(dof)
    rank = np.empty(0, dtype=np.int64)
    total = min(params.max_seeds, nq) + tables.restarts.shape[0]
    ok[b] = False
    iters[b] = 0
    seeds[b] = 0
    reachable = goal[0, 3] * goal[0, 3] + goal[1, 3] * goal[1, 3] + goal[2, 3] * goal[2, 3] <= params.length ** 2
    for attempt in range(total):
        rank = _seed(attempt, goal, mask, partial, tables, params, feat, near, errs, order, rank, theta)
        _project(theta, arm.lower, arm.upper, arm.wrap)
        if attempt == 0:
            out[b] = theta
            if not reachable:
                break
        steps = _lm(theta, goal, mask, partial, arm, params, work, True)
        seeds[b] += 1
        iters[b] += steps if steps >= 0 else -1 - steps
        if steps >= 0 or attempt == 0:
            out[b] = theta
        if steps >= 0:
            ok[b] = True
            break
    pos_err[b], rot_err[b] = _final_error(out[b], goal, mask, partial, arm, params, work)


@njit(cache=True, nogil=True)
def _solve_serial(goals, masks, partials, tables, arm, params, out, ok, nearest, iters, seeds, pos_err, rot_err):
    for b in range(goals.shape[0]):
        _solve_one(b, goals, masks, partials, tables, arm, params, out, ok, nearest, iters, seeds, pos_err, rot_err)


@njit(cache=True, nogil=True)
def _interpolate(goal, pose, t, out, v):
    """``out [4, 4]``: the pose a fraction ``t`` of the way from ``pose [3, 4]`` to ``goal`` (position linearly,
    rotation ``exp(t log(R* Rᵀ)) R`` about a fixed axis)."""
    _pose_error(goal, pose[:, :3], pose[:, 3], v)
    wx, wy, wz = t * v[3], t * v[4], t * v[5]
    angle = math.sqrt(wx * wx + wy * wy + wz * wz)
    c, sn = math.cos(angle), math.sin(angle)
    if angle > 0.0:
        kx, ky, kz = wx / angle, wy / angle, wz / angle
    else:
        kx, ky, kz = 0.0, 0.0, 1.0
    u = 1.0 - c
    m = np.empty((3, 3))
    m[0, 0], m[0, 1], m[0, 2] = c + u * kx * kx, u * kx * ky - sn * kz, u * kx * kz + sn * ky
    m[1, 0], m[1, 1], m[1, 2] = u * ky * kx + sn * kz, c + u * ky * ky, u * ky * kz - sn * kx
    m[2, 0], m[2, 1], m[2, 2] = u * kz * kx - sn * ky, u * kz * ky + sn * kx, c + u * kz * kz
    for i in range(3):
        for j in range(3):
            out[i, j] = m[i, 0] * pose[0, j] + m[i, 1] * pose[1, j] + m[i, 2] * pose[2, j]
        out[i, 3] = pose[i, 3] + t * v[i]
        out[3, i] = 0.0
    out[3, 3] = 1.0


@njit(cache=True, nogil=True)
def _into_limits(theta, arm):
    """:func:`torchik.ik._torch.into_limits`: revolute joints outside their limits moved by −2π, else +2π, where that
    lands inside."""
    for q in range(theta.shape[0]):
        if arm.angular[q] and not arm.wrap[q]:
            t = theta[q]
            lo, hi = arm.lower[q], arm.upper[q]
            if not (lo <= t <= hi):
                if lo <= t - _TWO_PI <= hi:
                    theta[q] = t - _TWO_PI
                elif lo <= t + _TWO_PI <= hi:
                    theta[q] = t + _TWO_PI


def lifted(arm: Arm) -> Arm:
    """:func:`torchik.ik._torch.lifted`: ``arm`` with each revolute joint wrapped into (−π, π] instead of clipped."""
    rev = arm.angular & ~arm.wrap
    return arm._replace(lower=np.where(rev, -math.pi, arm.lower), upper=np.where(rev, math.pi, arm.upper),
                        wrap=arm.wrap | rev)


@njit(cache=True, nogil=True)
def _match(cand, found, nfound, sibling, sibling_ok, arm, claimed, gap, cols, best, arg):
    """Claim the siblings matched to the answers found: the closest (answer, sibling) pair first (squared joint
    distance, modulo 2π for angular joints, prismatic ones in reaches), then the closest of the rest, each answer and
    each valid sibling once (ties: the lower answer, then the lower sibling). ``best``/``arg [M]``: each answer's
    closest sibling still free."""
    angular, scale = arm.angular, arm.colscale
    nv = 0
    for j in range(sibling.shape[0]):
        claimed[j] = False
        if sibling_ok[j]:
            cols[nv] = j
            nv += 1
    dof = sibling.shape[1]
    for f in range(nfound):
        a = cand[found[f]]
        low, at = np.inf, -1
        for v in range(nv):
            z = sibling[cols[v]]
            acc = 0.0
            for q in range(dof):
                d = a[q] - z[q]
                d = _wrap(d) if angular[q] else d / scale[q]
                acc += d * d
            gap[f, v] = acc
            if acc < low:
                low, at = acc, v
        best[f], arg[f] = low, at
    for _ in range(min(nfound, nv)):
        low, bf = np.inf, -1
        for f in range(nfound):
            if best[f] < low:
                low, bf = best[f], f
        if bf < 0:
            return
        bv = arg[bf]
        claimed[cols[bv]] = True
        best[bf] = np.inf
        for f in range(nfound):
            gap[f, bv] = np.inf
        for f in range(nfound):  # the answers whose closest free sibling that was
            if arg[f] == bv and best[f] < np.inf:
                low, at = np.inf, -1
                for v in range(nv):
                    if gap[f, v] < low:
                        low, at = gap[f, v], v
                best[f], arg[f] = low, at


@njit(cache=True, nogil=True)
def _refine_all(theta, goal, mask, partial, arm, free, params, work, skip, separation, m, later, cand, found, tally,
                sol, sol_ok, sol_steps, sol_pos, sol_rot):
    """One seed of ``solve_all`` (``theta``, row ``m`` of ``cand``): skipped near an answer found, else LM with the
    limits lifted and moved into the limits. A converged answer distinct from those found, inside or not, is appended
    to ``found``; one inside the limits is also the next solution (``sol*``). ``tally``: distinct answers found, seeds
    refined, solutions kept, the consecutive failures of ``later`` seeds (those after the first source, of a full-pose
    target) and the LM steps taken."""
    nfound = tally[0]
    for j in range(nfound):
        if _close(theta, cand[found[j]], arm.angular, skip):
            return
    tally[1] += 1
    s = _lm(theta, goal, mask, partial, free, params, work, True)
    tally[4] += s if s >= 0 else -1 - s
    if s < 0:
        tally[3] += later
        return
    if later:
        tally[3] = 0
    _into_limits(theta, arm)
    for j in range(nfound):
        if _close(theta, cand[found[j]], arm.angular, separation):
            return
    found[nfound] = m
    tally[0] += 1
    for q in range(theta.shape[0]):
        if not arm.lower[q] <= theta[q] <= arm.upper[q]:
            return
    k = tally[2]
    for q in range(theta.shape[0]):
        sol[k, q] = theta[q]
    sol_ok[k] = True
    sol_steps[k] = s
    # the errors of the last pose evaluated: θ moved by 2π is the same pose
    sol_pos[k], sol_rot[k] = math.sqrt(work.last[0]), math.sqrt(work.last[1])
    tally[2] += 1


@njit(cache=True, nogil=True)
def _searching(tally, limit, cap, params):
    """Whether ``solve_all`` goes on: fewer than ``limit`` solutions kept, fewer than ``cap`` answers found (0: no
    cap) and, while the answers found are even in number, fewer than ``fail_streak`` later seeds failed in a row."""
    return (tally[2] < limit and (cap == 0 or tally[0] < cap)
            and (params.fail_streak == 0 or tally[3] < params.fail_streak or tally[0] % 2 == 1))


class _AllWork(NamedTuple):
    """``solve_all``'s scratch for one target, reused across the targets of one thread."""

    feat: np.ndarray  # [9]
    errs: np.ndarray  # [top, 6]
    order: np.ndarray  # [top]
    cand: np.ndarray  # [M, dof]: the seeds refined, by slot
    found: np.ndarray  # [M]: the rows of cand holding the distinct answers
    claimed: np.ndarray  # [S]
    gap: np.ndarray  # [M, S]
    cols: np.ndarray  # [S]
    best: np.ndarray  # [M]
    arg: np.ndarray  # [M]
    tally: np.ndarray  # [5]
    mid: np.ndarray  # [stages, 4, 4]
    v: np.ndarray  # [6]


@njit(cache=True, nogil=True)
def _all_work(tables, params, total):
    dof = tables.theta.shape[1]
    top = min(params.top_seeds, tables.cols.shape[1])
    slots = tables.sibling.shape[1]
    return _AllWork(np.empty(9), np.empty((top, 6)), np.empty(top, dtype=np.int64), np.empty((total, dof)),
                    np.empty(total, dtype=np.int64), np.zeros(slots, dtype=np.bool_), np.empty((total, slots)),
                    np.empty(slots, dtype=np.int64), np.empty(total), np.empty(total, dtype=np.int64),
                    np.zeros(5, dtype=np.int64),
                    np.empty((params.stages, 4, 4)), np.empty(6))


@njit(cache=True, nogil=True)
def _all_one(b, goals, masks, partials, tables, arm, free, params, skip, separation, limit, aw, work, stage, sol,
             sol_ok, sol_steps, sol_pos, sol_rot, used, spent, nearest):
    """``solve_all`` of target ``b`` (the spec's solve_all): its first ``limit`` solutions in the order found into
    ``sol[b] [limit, dof]`` with ``sol_ok``, their steps and errors, the number of seeds refined and the LM steps
    spent on them."""
    goal, mask, partial = goals[b], masks[b], partials[b]
    dof = tables.theta.shape[1]
    top = min(params.top_seeds, tables.cols.shape[1])
    near, nearest[b] = _prepare(goal, mask, partial, tables, params, aw.feat, aw.errs, aw.order)
    slots = tables.sibling.shape[1]
    sources = min(params.sibling_sources, top)
    stages = params.stages
    cand, found, claimed, tally, mid = aw.cand, aw.found, aw.claimed, aw.tally, aw.mid
    for i in range(5):
        tally[i] = 0
    if not goal[0, 3] * goal[0, 3] + goal[1, 3] * goal[1, 3] + goal[2, 3] * goal[2, 3] <= params.length ** 2:
        return  # unreachable: nothing refined
    out_b, ok_b, steps_b, pos_b, rot_b = sol[b], sol_ok[b], sol_steps[b], sol_pos[b], sol_rot[b]
    cap = 0 if partial else params.branches  # a partial target has a continuum of solutions, not branches
    for c in range(sources):
        if not _searching(tally, limit, cap, params):
            break
        k = near[c]
        if c > 0:
            _match(cand, found, tally[0], tables.sibling[k], tables.sibling_ok[k], arm, claimed, aw.gap, aw.cols,
                   aw.best, aw.arg)
        staged = False
        for j in range(slots):
            if not tables.sibling_ok[k, j] or (c > 0 and claimed[j]):
                continue
            if not _searching(tally, limit, cap, params):
                break
            m = c * slots + j
            theta = cand[m]
            for q in range(dof):
                theta[q] = tables.sibling[k, j, q]
            if stages and not staged:
                for h in range(stages):
                    _interpolate(goal, tables.pose[k], (h + 1.0) / (stages + 1.0), mid[h], aw.v)
                staged = True
            for h in range(stages):  # continuation: the branch followed from the prototype's pose to the target
                _lm(theta, mid[h], mask, partial, free, stage, work, False)
            _refine_all(theta, goal, mask, partial, arm, free, params, work, skip, separation, m,
                        c > 0 and not partial, cand, found, tally, out_b, ok_b, steps_b, pos_b, rot_b)
    m = sources * slots
    rank = np.empty(0, dtype=np.int64)
    for attempt in range(params.all_seeds):
        if not _searching(tally, limit, cap, params):
            break
        theta = cand[m]
        rank = _seed(attempt, goal, mask, partial, tables, params, aw.feat, near, aw.errs, aw.order, rank, theta)
        _project(theta, arm.lower, arm.upper, arm.wrap)
        _refine_all(theta, goal, mask, partial, arm, free, params, work, skip, separation, m, not partial, cand,
                    found, tally, out_b, ok_b, steps_b, pos_b, rot_b)
        m += 1
    used[b], spent[b] = tally[1], tally[4]


@njit(cache=True, nogil=True)
def _all_serial(goals, masks, partials, tables, arm, free, params, skip, separation, limit, total, sol, sol_ok,
                sol_steps, sol_pos, sol_rot, used, spent, nearest):
    aw = _all_work(tables, params, total)
    work = _workspace(tables.theta.shape[1], max(params.max_iter, params.stage_iter))
    stage = Params(params.stage_iter, -1.0, -1.0, params.damping, params.error_damping, params.stall_window,
                   params.stall_factor, params.length, params.top_seeds, params.max_seeds, params.sibling_sources,
                   params.all_seeds, params.stages, params.stage_iter, params.fail_streak, params.branches)
    for b in range(goals.shape[0]):
        _all_one(b, goals, masks, partials, tables, arm, free, params, skip, separation, limit, aw, work, stage, sol,
                 sol_ok, sol_steps, sol_pos, sol_rot, used, spent, nearest)


@njit(cache=True, nogil=True)
def _refine_one(b, seeds, use, goals, masks, partials, arm, params, stall, out, ok, steps, pos_err, rot_err):
    goal, mask, partial = goals[b], masks[b], partials[b]
    dof = seeds.shape[2]
    work = _workspace(dof, params.max_iter)
    reachable = goal[0, 3] * goal[0, 3] + goal[1, 3] * goal[1, 3] + goal[2, 3] * goal[2, 3] <= params.length ** 2
    for m in range(seeds.shape[1]):
        theta = out[b, m]
        theta[:] = seeds[b, m]
        _project(theta, arm.lower, arm.upper, arm.wrap)
        if reachable and use[b, m]:
            s = _lm(theta, goal, mask, partial, arm, params, work, stall)
            ok[b, m] = s >= 0
            steps[b, m] = s if s >= 0 else -1 - s
        else:
            ok[b, m] = False
            steps[b, m] = 0
        pos_err[b, m], rot_err[b, m] = _final_error(theta, goal, mask, partial, arm, params, work)


@njit(cache=True, nogil=True)
def _refine_serial(seeds, use, goals, masks, partials, arm, params, stall, out, ok, steps, pos_err, rot_err):
    for b in range(seeds.shape[0]):
        _refine_one(b, seeds, use, goals, masks, partials, arm, params, stall, out, ok, steps, pos_err, rot_err)


@njit(cache=True, nogil=True)
def _fk_jacobian(theta, arm, pose, jac):
    dof = theta.shape[1]
    rot, pos = np.empty((3, 3)), np.empty(3)
    zs, ps = np.zeros((dof, 3)), np.zeros((dof, 3))
    for b in range(theta.shape[0]):
        _forward(theta[b], arm.links, arm.order, arm.prismatic, rot, pos, zs, ps)
        _jacobian(pos, zs, ps, arm.prismatic, jac[b])
        pose[b, :3, :3] = rot
        pose[b, :3, 3] = pos
        pose[b, 3, :3] = 0.0
        pose[b, 3, 3] = 1.0


PARALLEL_MIN = 8
"""Targets from which a call splits its batch over threads (when more than one thread is allowed)."""

_POOL: list = []


def _forget_pool() -> None:  # a forked child has none of the parent's threads
    _POOL.clear()


if hasattr(os, "register_at_fork"):
    os.register_at_fork(after_in_child=_forget_pool)


def _run(kernel, n: int, args: tuple, batched: tuple) -> None:
    """``kernel(*args)``; from :data:`PARALLEL_MIN` targets on several threads, each on a contiguous part of the batch
    (the arguments at positions ``batched``, which share their first axis of length ``n``; the rest are shared)."""
    from torchik._numba import threads

    count = min(threads(), n // PARALLEL_MIN) if n >= PARALLEL_MIN else 1
    if count <= 1:
        kernel(*args)
        return
    if not _POOL or _POOL[0]._max_workers < count:
        _POOL[:] = [ThreadPoolExecutor(max_workers=count, thread_name_prefix="torchik-ik")]
    edges = [n * k // count for k in range(count + 1)]
    parts = []
    for lo, hi in zip(edges[:-1], edges[1:]):
        part = tuple(a[lo:hi] if i in batched else a for i, a in enumerate(args))
        parts.append(_POOL[0].submit(kernel, *part))
    for f in parts:
        f.result()


_SOLVE_BATCHED = (0, 1, 2, 6, 7, 8, 9, 10, 11, 12)


def solve(goals, masks, partials, tables: Tables, arm: Arm, params: Params, entry: list | None = None) -> tuple:
    """:meth:`PoseIK.solve` of float64 targets ``[B, 4, 4]``.

    ``entry``, a one-item list kept with the solver's record, holds the serial kernel's compiled entry point for these
    tables, found on the first call: below :data:`PARALLEL_MIN` targets the kernel is then called through it, since
    numba's dispatcher would type every argument again on each call (6 µs of a batch-1 solve). Only for goals that are
    C-contiguous float64 ``[B, 4, 4]`` and the solver's cached masks; another kind of array takes the dispatcher.

    Returns ``(theta [B, dof], converged, nearest squared feature distance, iterations, seeds, pos_err, rot_err)``.
    """
    b, dof = goals.shape[0], tables.theta.shape[1]
    out = np.empty((b, dof))
    ok = np.zeros(b, dtype=np.bool_)
    nearest, pos_err, rot_err = np.empty(b), np.empty(b), np.empty(b)
    iters, seeds = np.zeros(b, dtype=np.int64), np.zeros(b, dtype=np.int64)
    args = (goals, masks, partials, tables, arm, params, out, ok, nearest, iters, seeds, pos_err, rot_err)
    direct = entry is not None and b < PARALLEL_MIN and goals.flags.writeable and goals.flags.aligned
    if direct and entry[0] is not None:
        entry[0](*args)
    else:
        _run(_solve_serial, b, args, _SOLVE_BATCHED)
        if direct:
            entry[0] = _solve_serial.overloads[tuple(_solve_serial.typeof_pyval(a) for a in args)].entry_point
    return out, ok, nearest, iters, seeds, pos_err, rot_err


def solve_all(goals, masks, partials, tables: Tables, arm: Arm, params: Params, skip: float, separation: float,
              limit: int):
    """``solve_all``'s first ``limit`` solutions (at most the number of seeds) in the order found: ``(theta [B, S,
    dof] (NaN past the solutions), valid [B, S], steps, pos_err, rot_err [B, S], seeds refined [B], LM steps spent [B],
    nearest squared feature distance [B])``."""
    b = goals.shape[0]
    top = min(params.top_seeds, tables.cols.shape[1])
    total = min(params.sibling_sources, top) * tables.sibling.shape[1] + params.all_seeds
    s = max(1, min(int(limit), total))
    sol = np.full((b, s, tables.theta.shape[1]), np.nan)
    sol_ok = np.zeros((b, s), dtype=np.bool_)
    sol_steps = np.zeros((b, s), dtype=np.int64)
    sol_pos, sol_rot = np.full((b, s), np.nan), np.full((b, s), np.nan)
    used, spent = np.zeros(b, dtype=np.int64), np.zeros(b, dtype=np.int64)
    nearest = np.empty(b)
    _run(_all_serial, b, (goals, masks, partials, tables, arm, lifted(arm), params, float(skip), float(separation),
                          int(limit), total, sol, sol_ok, sol_steps, sol_pos, sol_rot, used, spent, nearest),
         (0, 1, 2, 11, 12, 13, 14, 15, 16, 17, 18))
    return sol, sol_ok, sol_steps, sol_pos, sol_rot, used, spent, nearest


def refine(seeds, goals, masks, partials, arm: Arm, params: Params, stall: bool, use=None) -> tuple:
    """Every seed ``seeds [B, M, dof]`` refined on its own (where ``use [B, M]``, default all).

    Returns ``(theta, converged, steps, pos_err, rot_err)``.
    """
    b, m, dof = seeds.shape
    if use is None:
        use = np.ones((b, m), dtype=np.bool_)
    out = np.empty((b, m, dof))
    ok = np.zeros((b, m), dtype=np.bool_)
    steps = np.zeros((b, m), dtype=np.int64)
    pos_err, rot_err = np.empty((b, m)), np.empty((b, m))
    _run(_refine_serial, b, (seeds, use, goals, masks, partials, arm, params, bool(stall), out, ok, steps, pos_err,
                             rot_err), (0, 1, 2, 3, 4, 8, 9, 10, 11, 12))
    return out, ok, steps, pos_err, rot_err


def fk_jacobian(theta, arm: Arm) -> tuple[np.ndarray, np.ndarray]:
    """Compiled forward kinematics: pose ``[B, 4, 4]`` and geometric Jacobian ``[B, 6, dof]`` (for tests)."""
    theta = np.ascontiguousarray(theta, dtype=np.float64)
    pose = np.empty((theta.shape[0], 4, 4))
    jac = np.empty((theta.shape[0], 6, theta.shape[1]))
    _fk_jacobian(theta, arm, pose, jac)
    return pose, jac


@njit(cache=True, nogil=True)
def _rigid_ok(goals, tol):
    """Whether every ``goals[b]`` is finite with an orthonormal, right-handed rotation and last row 0 0 0 1."""
    for b in range(goals.shape[0]):
        g = goals[b]
        for i in range(4):
            for j in range(4):
                if not math.isfinite(g[i, j]):
                    return False
        for i in range(3):
            for j in range(3):
                d = g[0, i] * g[0, j] + g[1, i] * g[1, j] + g[2, i] * g[2, j] - (1.0 if i == j else 0.0)
                if not abs(d) <= tol:
                    return False
        cx = g[1, 0] * g[2, 1] - g[2, 0] * g[1, 1]
        cy = g[2, 0] * g[0, 1] - g[0, 0] * g[2, 1]
        cz = g[0, 0] * g[1, 1] - g[1, 0] * g[0, 1]
        if not cx * g[0, 2] + cy * g[1, 2] + cz * g[2, 2] > 0.0:
            return False
        if not (abs(g[3, 0]) <= tol and abs(g[3, 1]) <= tol and abs(g[3, 2]) <= tol and abs(g[3, 3] - 1.0) <= tol):
            return False
    return True


def rigid_ok(goals, tol: float) -> bool:
    """Whether every pose ``[B, 4, 4]`` is a finite rigid transform within ``tol`` (the fast path's check; the
    message for a failure comes from :func:`torchik.ik.checks.check_pose_targets`)."""
    return bool(_rigid_ok(goals, float(tol)))
