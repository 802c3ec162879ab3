"""Compiled CPU fast path of the pose solver (optional: numba, ``pip install torchik[fast]``).

One compiled kernel does a whole query (:func:`solve_ranked`): the nearest prototypes in the pose feature
(an exact search over K-means groups of prototypes), their first-order corrections ``θ_k + J_k⁺ e_k`` from
the local linear model stored with each prototype (:func:`seed_tables`), the serial-chain forward kinematics
and geometric Jacobian (from :meth:`torchik.robots.Robot.serial_chain_arrays`, the joint data the torch
kernel reads from pytorch-kinematics' parsed chain), the bounded Levenberg-Marquardt of
:mod:`torchik.ik.kernels` (same damping ``w |e|² + λ̄``, same 6×6 system ``(J Jᵀ + λ I) x = e``, here solved
by Cholesky, same wrap and clip after each step), and the seeds tried one after the other until one
converges. A query costs microseconds and no Python at all, where the NumPy and torch paths spend about
0.1 ms of interpreter and dispatch time per step at batch 1. Batches run in parallel over queries
(``prange``) on :func:`torch.get_num_threads` threads, so ``torch.set_num_threads(1)`` makes the whole solver
single-threaded. :func:`refine_groups` is the same LM for given seeds (:func:`torchik.ik.refine_pose`,
:meth:`torchik.ik.LearnedIK.solve_all`); from the same seed it takes the same steps as the NumPy loop.

:data:`ENABLED` is the switch: True when numba imports and the environment variable ``TORCHIK_NUMBA`` is not
``0``. Without numba (or with the switch off) the solver takes the NumPy and torch paths: the same LM, the
nearest prototypes uncorrected and in lockstep rounds, no early give-up of stalled seeds. Both return
converged, in-limit answers to the same tolerances, not necessarily the same seed's (or branch's). The path
is used for float64 CPU pose targets without autograd; float32, CUDA and differentiable calls stay on torch.

The kernels here are unchecked: the callers (:class:`torchik.ik.LearnedIK`, :func:`torchik.ik.refine_pose`)
validate shapes, dtypes and values first.
"""

from __future__ import annotations

import math

import numpy as np

from torchik._numba import AVAILABLE, ENV_ENABLED, njit, numba, prange, set_threads, threads

__all__ = [
    "AVAILABLE",
    "ENABLED",
    "fk_jacobian",
    "numpy_bounds",
    "refine_groups",
    "rigid_ok",
    "seed_tables",
    "solve_ranked",
    "threads",
]

ENABLED = ENV_ENABLED
"""Whether the pose solver takes the compiled path (tests switch it off to check the fallback)."""
PARALLEL_MIN = 8
"""Queries from which a call runs the parallel kernel (when more than one thread is allowed)."""
TOP_SEEDS = 8
"""Nearest prototypes whose corrections are ranked (a target that needs more seeds ranks all prototypes once)."""
STALL_WINDOW, STALL_FACTOR = 4, 0.9
"""A seed of :func:`solve_ranked` is given up when its last 4 squared errors all exceed 0.9 times its best one
before them. Measured from the first seeds of 1500 poses (15 steps): on the HP6 27 % of the seeds fail and this
saves 2.2 steps per target while 1 % of the seeds that would converge are given up (and the next seed tried);
UR5 1.0 step, 1 %."""
GROUP_SIZE = 16
"""Prototypes per group of the nearest-prototype search (UR5, 2048 prototypes: about 320 of them and the 128
group centres are scanned per query instead of all 2048)."""
RANK_DAMPING, SEED_DAMPING = 1e-3, 1e-2
"""λ of the damped pseudo-inverses ``Jᵀ (J Jᵀ + λ I)⁻¹`` that rank the candidates and correct the seeds (m²):
measured on the UR5 / iiwa 14 from the 8 nearest, 87 / 89 % of the first seeds converge instead of 81 / 83 %."""

_TWO_PI = 2 * math.pi
_TINY = np.finfo(np.float64).tiny


if AVAILABLE:

    @njit(cache=True, nogil=True)
    def _forward(theta, origins, joint, axis, prismatic, rot, pos, zs, ps, local, tmp):
        """Pose (``rot [3, 3]``, ``pos [3]``) and each joint's world axis ``zs [dof, 3]`` and origin ``ps [dof, 3]``.

        ``local`` and ``tmp`` are ``[3, 4]`` scratch arrays.
        """
        for i in range(3):
            for j in range(3):
                rot[i, j] = 1.0 if i == j else 0.0
            pos[i] = 0.0
        for s in range(origins.shape[0]):
            o = origins[s]
            q = joint[s]
            if q < 0:
                for i in range(3):
                    for j in range(4):
                        local[i, j] = o[i, j]
            else:
                kx, ky, kz = axis[q, 0], axis[q, 1], axis[q, 2]
                if prismatic[q]:
                    # origin times the translation q·k
                    t = theta[q]
                    for i in range(3):
                        for j in range(3):
                            local[i, j] = o[i, j]
                        local[i, 3] = o[i, 3] + t * (o[i, 0] * kx + o[i, 1] * ky + o[i, 2] * kz)
                else:
                    c, sn = math.cos(theta[q]), math.sin(theta[q])
                    v = 1.0 - c
                    # Rodrigues: c I + s [k]x + (1 - c) k kᵀ
                    m00, m01, m02 = c + v * kx * kx, v * kx * ky - sn * kz, v * kx * kz + sn * ky
                    m10, m11, m12 = v * ky * kx + sn * kz, c + v * ky * ky, v * ky * kz - sn * kx
                    m20, m21, m22 = v * kz * kx - sn * ky, v * kz * ky + sn * kx, c + v * kz * kz
                    for i in range(3):
                        a0, a1, a2 = o[i, 0], o[i, 1], o[i, 2]
                        local[i, 0] = a0 * m00 + a1 * m10 + a2 * m20
                        local[i, 1] = a0 * m01 + a1 * m11 + a2 * m21
                        local[i, 2] = a0 * m02 + a1 * m12 + a2 * m22
                        local[i, 3] = o[i, 3]
            # pose = pose @ local (affine)
            for i in range(3):
                r0, r1, r2 = rot[i, 0], rot[i, 1], rot[i, 2]
                for j in range(4):
                    tmp[i, j] = r0 * local[0, j] + r1 * local[1, j] + r2 * local[2, j]
                tmp[i, 3] += pos[i]
            for i in range(3):
                for j in range(3):
                    rot[i, j] = tmp[i, j]
                pos[i] = tmp[i, 3]
            if q >= 0:
                kx, ky, kz = axis[q, 0], axis[q, 1], axis[q, 2]
                for i in range(3):
                    zs[q, i] = rot[i, 0] * kx + rot[i, 1] * ky + rot[i, 2] * kz
                    ps[q, i] = pos[i]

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
    def _fk_jacobian_batch(theta, origins, joint, axis, prismatic, pose, jac):
        dof = theta.shape[1]
        rot = np.empty((3, 3))
        pos = np.empty(3)
        zs = np.zeros((dof, 3))
        ps = np.zeros((dof, 3))
        local, tmp = np.empty((3, 4)), np.empty((3, 4))
        for b in range(theta.shape[0]):
            _forward(theta[b], origins, joint, axis, prismatic, rot, pos, zs, ps, local, tmp)
            _jacobian(pos, zs, ps, prismatic, jac[b])
            for i in range(3):
                for j in range(3):
                    pose[b, i, j] = rot[i, j]
                pose[b, i, 3] = pos[i]
            pose[b, 3, 0], pose[b, 3, 1], pose[b, 3, 2], pose[b, 3, 3] = 0.0, 0.0, 0.0, 1.0

    @njit(cache=True, nogil=True)
    def _project(theta, lower, upper, wrap):
        for q in range(theta.shape[0]):
            t = theta[q]
            if wrap[q]:
                t = lower[q] + (t - lower[q]) % _TWO_PI
            theta[q] = min(max(t, lower[q]), upper[q])

    @njit(cache=True, nogil=True)
    def _pose_error(goal, rot, pos, err):
        """``err [6]``: the position difference and the rotation vector ``log(R* Rᵀ)`` from (rot, pos) to ``goal``.

        The rotation vector comes from the skew part ``2 sin φ · axis`` and the trace ``1 + 2 cos φ`` of
        ``M = R* Rᵀ`` (:func:`torchik.ik.kernels.rotation_log`).
        """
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
    def _lm(theta, goal, chain, bounds, settings, work, stall):
        """Bounded LM from ``theta`` (in place) towards ``goal [4, 4]``.

        With ``stall``, a seed whose squared error has not fallen below :data:`STALL_FACTOR` times its best
        before the last :data:`STALL_WINDOW` steps is given up (a seed stuck at a limit or between branches;
        the caller has further seeds).

        Returns the number of steps taken when it converged, else ``-1 - steps``.
        """
        origins, joint, axis, prismatic = chain
        lower, upper, wrap = bounds
        max_iter, tol2, rot_tol2, damping, w = settings
        rot, pos, zs, ps, jac, err, gram, x, dq, local, tmp = work
        dof = theta.shape[0]
        history = np.empty(max_iter + 1)
        for it in range(max_iter + 1):
            _forward(theta, origins, joint, axis, prismatic, rot, pos, zs, ps, local, tmp)
            _pose_error(goal, rot, pos, err)
            ep2 = err[0] * err[0] + err[1] * err[1] + err[2] * err[2]
            er2 = err[3] * err[3] + err[4] * err[4] + err[5] * err[5]
            if ep2 <= tol2 and er2 <= rot_tol2:
                return it
            if it == max_iter:
                return -1 - it
            history[it] = ep2 + er2
            if stall and it > STALL_WINDOW:
                old, recent = np.inf, np.inf
                for k in range(it + 1):
                    if k <= it - STALL_WINDOW:
                        old = min(old, history[k])
                    else:
                        recent = min(recent, history[k])
                if recent > STALL_FACTOR * old:
                    return -1 - it
            lam = w * (ep2 + er2) + damping
            _jacobian(pos, zs, ps, prismatic, jac)
            for i in range(6):
                for j in range(i + 1):
                    acc = 0.0
                    for q in range(dof):
                        acc += jac[i, q] * jac[j, q]
                    gram[i, j] = acc
                gram[i, i] += lam
            # Cholesky G = L Lᵀ in the lower triangle, then L y = e, Lᵀ x = y
            for j in range(6):
                d = gram[j, j]
                for k in range(j):
                    d -= gram[j, k] * gram[j, k]
                if not d > 0.0:
                    return -1 - it
                d = math.sqrt(d)
                gram[j, j] = d
                for i in range(j + 1, 6):
                    acc = gram[i, j]
                    for k in range(j):
                        acc -= gram[i, k] * gram[j, k]
                    gram[i, j] = acc / d
            for i in range(6):
                acc = err[i]
                for k in range(i):
                    acc -= gram[i, k] * x[k]
                x[i] = acc / gram[i, i]
            for i in range(5, -1, -1):
                acc = x[i]
                for k in range(i + 1, 6):
                    acc -= gram[k, i] * x[k]
                x[i] = acc / gram[i, i]
            finite = True
            for q in range(dof):
                step = 0.0
                for i in range(6):
                    step += jac[i, q] * x[i]
                dq[q] = step
                finite = finite and math.isfinite(step)
            if not finite:
                return -1 - it
            for q in range(dof):
                theta[q] += dq[q]
            _project(theta, lower, upper, wrap)
        return -1 - max_iter

    @njit(cache=True, nogil=True)
    def _workspace(dof):
        return (
            np.empty((3, 3)), np.empty(3), np.zeros((dof, 3)), np.zeros((dof, 3)), np.empty((6, dof)),
            np.empty(6), np.empty((6, 6)), np.empty(6), np.empty(dof), np.empty((3, 4)), np.empty((3, 4)),
        )

    @njit(cache=True, nogil=True)
    def _refine_group(g, seeds, goals, chain, bounds, settings, reach, out, converged):
        """Seeds ``seeds[g]`` in order until one converges; else the first seed's last iterate."""
        width, dof = seeds.shape[1], seeds.shape[2]
        goal = goals[g]
        work = _workspace(dof)
        theta = np.empty(dof)
        converged[g] = False
        for q in range(dof):
            out[g, q] = seeds[g, 0, q]
        _project(out[g], bounds[0], bounds[1], bounds[2])
        if not goal[0, 3] * goal[0, 3] + goal[1, 3] * goal[1, 3] + goal[2, 3] * goal[2, 3] <= reach * reach:
            return  # beyond the reach: no seed can get there
        for k in range(width):
            for q in range(dof):
                theta[q] = seeds[g, k, q]
            _project(theta, bounds[0], bounds[1], bounds[2])
            ok = _lm(theta, goal, chain, bounds, settings, work, False) >= 0
            if ok or k == 0:
                for q in range(dof):
                    out[g, q] = theta[q]
            if ok:
                converged[g] = True
                return

    @njit(cache=True, nogil=True)
    def _refine_serial(seeds, goals, chain, bounds, settings, reach, out, converged):
        for g in range(seeds.shape[0]):
            _refine_group(g, seeds, goals, chain, bounds, settings, reach, out, converged)

    @njit(cache=True, nogil=True, parallel=True)
    def _refine_parallel(seeds, goals, chain, bounds, settings, reach, out, converged):
        for g in prange(seeds.shape[0]):
            _refine_group(g, seeds, goals, chain, bounds, settings, reach, out, converged)

    @njit(cache=True, nogil=True)
    def _distances2(feat, cols, lo, hi, out):
        """``out[i - lo] = |feat − cols[:, i]|²`` for ``lo <= i < hi`` (columns: one vector loop per feature)."""
        for i in range(hi - lo):
            out[i] = 0.0
        for f in range(feat.shape[0]):
            x = feat[f]
            row = cols[f]
            for i in range(hi - lo):
                t = x - row[lo + i]
                out[i] += t * t

    @njit(cache=True, nogil=True)
    def _nearest(feat, cols, centres, radius, start, near, near_d, scratch):
        """The ``near.shape[0]`` prototypes nearest to ``feat`` (indices and squared distances, nearest first).

        Exact: the prototypes are stored group by group, and a group is skipped when the triangle-inequality
        bound ``(|x − centre| − radius)²`` exceeds the current k-th distance. The group with the smallest
        bound is scanned first, so the k-th distance is near its final value for the others.
        """
        top = near.shape[0]
        ng = centres.shape[1]
        bound = np.empty(ng)
        _distances2(feat, centres, 0, ng, bound)
        first, first_bound = 0, np.inf
        for g in range(ng):
            lb = math.sqrt(bound[g]) - radius[g]
            bound[g] = lb * lb if lb > 0.0 else 0.0
            if bound[g] < first_bound:
                first, first_bound = g, bound[g]
        filled = 0
        for gi in range(-1, ng):
            g = first if gi < 0 else gi
            if gi == first or (filled == top and bound[g] > near_d[top - 1] * (1.0 + 1e-9)):
                continue
            lo, hi = start[g], start[g + 1]
            _distances2(feat, cols, lo, hi, scratch)
            for i in range(lo, hi):
                d = scratch[i - lo]
                if filled == top and not d < near_d[top - 1]:
                    continue
                j = filled if filled < top else top - 1
                while j > 0 and (near_d[j - 1] > d or (near_d[j - 1] == d and near[j - 1] > i)):
                    near[j], near_d[j] = near[j - 1], near_d[j - 1]
                    j -= 1
                near[j], near_d[j] = i, d
                if filled < top:
                    filled += 1

    @njit(cache=True, nogil=True)
    def _solve_query(b, goals, length, protos, n_seeds, chain, bounds, settings, reach, out, converged, nearest_d2,
                     counts):
        """Seeds for target b from the prototypes, refined in order until one converges (see :func:`solve_ranked`)."""
        cols, proto_theta, proto_pose, rank_map, seed_map, centres, radius, start, largest, restarts = protos
        goal = goals[b]
        nf, nq = cols.shape
        dof = proto_theta.shape[1]
        feat = np.empty(nf)
        for i in range(3):
            feat[i] = goal[i, 3]
            feat[3 + i] = length * goal[i, 0]
            feat[6 + i] = length * goal[i, 1]
        top = min(TOP_SEEDS, nq)
        near = np.empty(top, dtype=np.int64)
        near_s = np.empty(top)
        _nearest(feat, cols, centres, radius, start, near, near_s, np.empty(largest))
        nearest_d2[b] = near_s[0]
        converged[b] = False
        # Each candidate's first-order correction d = J⁺ e from its stored pose and pseudo-inverse; the
        # candidates are tried by increasing |d| (the local linear model's predicted joint distance).
        errs = np.empty((top, 6))
        length2 = np.empty(top)
        for c in range(top):
            k = near[c]
            _pose_error(goal, proto_pose[k, :, :3], proto_pose[k, :, 3], errs[c])
            acc = 0.0
            for q in range(dof):
                d = 0.0
                for i in range(6):
                    d += rank_map[k, q, i] * errs[c, i]
                acc += d * d
            length2[c] = acc
        order = np.argsort(length2)
        work = _workspace(dof)
        theta = np.empty(dof)
        e = np.empty(6)
        rank = np.empty(0, dtype=np.int64)
        ranked = min(n_seeds, nq)
        for attempt in range(ranked + restarts.shape[0]):
            if attempt >= ranked:  # last resort: the fixed uniform draw
                for q in range(dof):
                    theta[q] = restarts[attempt - ranked, q]
            elif attempt < top:
                c = order[attempt]
                k = near[c]
                for i in range(6):
                    e[i] = errs[c, i]
            else:
                if attempt == top:  # rare: a target that needs more seeds ranks all prototypes once
                    dist = np.empty(nq)
                    _distances2(feat, cols, 0, nq, dist)
                    rank = np.argsort(dist, kind="mergesort")
                k = rank[attempt]
                _pose_error(goal, proto_pose[k, :, :3], proto_pose[k, :, 3], e)
            if attempt < ranked:
                for q in range(dof):
                    d = proto_theta[k, q]
                    for i in range(6):
                        d += seed_map[k, q, i] * e[i]
                    theta[q] = d
            _project(theta, bounds[0], bounds[1], bounds[2])
            if attempt == 0:
                for q in range(dof):
                    out[b, q] = theta[q]
                if not goal[0, 3] * goal[0, 3] + goal[1, 3] * goal[1, 3] + goal[2, 3] * goal[2, 3] <= reach * reach:
                    return  # beyond the reach: no seed can get there
            steps = _lm(theta, goal, chain, bounds, settings, work, True)
            ok = steps >= 0
            counts[b, 0] += 1
            counts[b, 1] += steps if ok else -1 - steps
            if ok or attempt == 0:
                for q in range(dof):
                    out[b, q] = theta[q]
            if ok:
                converged[b] = True
                return

    @njit(cache=True, nogil=True)
    def _solve_serial(goals, length, protos, n_seeds, chain, bounds, settings, reach, out, converged, nearest_d2,
                      counts):
        for b in range(goals.shape[0]):
            _solve_query(b, goals, length, protos, n_seeds, chain, bounds, settings, reach, out, converged,
                         nearest_d2, counts)

    @njit(cache=True, nogil=True, parallel=True)
    def _solve_parallel(goals, length, protos, n_seeds, chain, bounds, settings, reach, out, converged, nearest_d2,
                        counts):
        for b in prange(goals.shape[0]):
            _solve_query(b, goals, length, protos, n_seeds, chain, bounds, settings, reach, out, converged,
                         nearest_d2, counts)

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


def _chain(robot) -> tuple:
    return robot.serial_chain_arrays()


def numpy_bounds(bounds) -> tuple:
    """(lower, upper, wrap) float64/bool arrays of a :class:`torchik.ik.kernels.JointBounds`."""
    return (
        np.ascontiguousarray(bounds.lower.detach().cpu().numpy(), dtype=np.float64),
        np.ascontiguousarray(bounds.upper.detach().cpu().numpy(), dtype=np.float64),
        np.ascontiguousarray(bounds.wrap.cpu().numpy(), dtype=np.bool_),
    )


def _settings(max_iter: int, tol: float, rot_tol: float, damping: float, error_damping: float) -> tuple:
    return (int(max_iter), float(tol) ** 2, float(rot_tol) ** 2, float(damping), float(error_damping))


def _parallel(n: int) -> bool:
    return n >= PARALLEL_MIN and set_threads() > 1


def fk_jacobian(robot, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Compiled forward kinematics: pose ``[B, 4, 4]`` and geometric Jacobian ``[B, 6, dof]`` of ``theta [B, dof]``.

    Unchecked; float64. Equal to :meth:`torchik.robots.Robot.pose_and_jacobian` to rounding.
    """
    theta = np.ascontiguousarray(theta, dtype=np.float64)
    pose = np.empty((theta.shape[0], 4, 4))
    jac = np.empty((theta.shape[0], 6, robot.dof))
    _fk_jacobian_batch(theta, *_chain(robot), pose, jac)
    return pose, jac


def refine_groups(
    robot, seeds: np.ndarray, goals: np.ndarray, bounds, *, max_iter: int, tol: float, rot_tol: float,
    damping: float, error_damping: float, reach: float | None,
) -> tuple[np.ndarray, np.ndarray]:
    """Bounded LM of groups of seeds: ``seeds [G, W, dof]`` towards ``goals [G, 4, 4]``, seeds tried in order.

    A group's answer is its first seed that converges, else its first seed's last iterate (within the limits).
    Targets beyond ``reach`` are not refined (their answer is the first seed, projected onto the limits).
    ``error_damping`` is w of the damping ``w |e|² + damping``; the other settings are the LM's, per seed.

    Returns:
        ``(theta [G, dof], converged [G])``.
    """
    seeds = np.ascontiguousarray(seeds, dtype=np.float64)
    goals = np.ascontiguousarray(goals, dtype=np.float64)
    g, _, dof = seeds.shape
    out = np.empty((g, dof))
    converged = np.zeros(g, dtype=np.bool_)
    args = (
        seeds, goals, _chain(robot), numpy_bounds(bounds), _settings(max_iter, tol, rot_tol, damping, error_damping),
        np.inf if reach is None else float(reach), out, converged,
    )
    (_refine_parallel if _parallel(g) else _refine_serial)(*args)
    return out, converged


def seed_tables(robot, features: np.ndarray, theta: np.ndarray, restarts: np.ndarray, *, seed: int = 0) -> tuple:
    """The prototype tables :func:`solve_ranked` reads, from prototype features ``[Q, 9]`` and joints ``[Q, dof]``.

    Each prototype keeps its feature, its θ, its pose (forward kinematics of θ) and two damped
    pseudo-inverses of its Jacobian, ``Jᵀ (J Jᵀ + λ I)⁻¹`` with λ = :data:`RANK_DAMPING` and
    :data:`SEED_DAMPING`: the local linear model ``θ ≈ θ_k + J_k⁺ e`` of the inverse map around the
    prototype, whose correction ranks the candidates and moves the seed. For the nearest-prototype search
    the prototypes are grouped by K-means (Q / :data:`GROUP_SIZE` groups, :class:`torchik.quantizers.KMeans`
    with ``seed``) and
    stored group by group, with each group's centre and radius.

    ``restarts [R, dof]`` are the seeds tried after the prototypes, as they are.

    Returns:
        ``(features [9, Q], theta [Q, dof], pose [Q, 3, 4], rank map [Q, dof, 6], seed map [Q, dof, 6],
        centres [9, G], radii [G], group starts [G + 1], largest group size, restarts [R, dof])``, prototypes
        in group order (features and centres stored as columns, for vector loops over prototypes).
    """
    import torch

    from torchik.quantizers import KMeans

    theta = np.asarray(theta, dtype=np.float64)
    features = np.asarray(features, dtype=np.float64)
    q = features.shape[0]
    groups = max(1, q // GROUP_SIZE)
    if groups > 1:
        km = KMeans(groups, max_iter=20, seed=seed).fit(torch.from_numpy(features))
        labels = km.labels_.cpu().numpy()
    else:
        labels = np.zeros(q, dtype=np.int64)
    order = np.argsort(labels, kind="stable")
    labels, features, theta = labels[order], np.ascontiguousarray(features[order]), np.ascontiguousarray(theta[order])
    start = np.searchsorted(labels, np.arange(groups + 1)).astype(np.int64)
    centres = np.zeros((groups, features.shape[1]))
    radius = np.zeros(groups)
    for g in range(groups):
        member = features[start[g] : start[g + 1]]
        if len(member):
            centres[g] = member.mean(axis=0)
            radius[g] = np.sqrt(((member - centres[g]) ** 2).sum(-1)).max()
    # rounding of the radius: make it a strict upper bound
    radius = radius * (1 + 1e-12) + 1e-300
    pose, jac = fk_jacobian(robot, theta)
    jt = jac.transpose(0, 2, 1)
    gram = jac @ jt
    eye = np.eye(6)
    maps = [np.ascontiguousarray(jt @ np.linalg.inv(gram + lam * eye)) for lam in (RANK_DAMPING, SEED_DAMPING)]
    largest = int((start[1:] - start[:-1]).max())
    return (
        np.ascontiguousarray(features.T), theta, np.ascontiguousarray(pose[:, :3]), *maps,
        np.ascontiguousarray(centres.T), radius, start, largest,
        np.ascontiguousarray(restarts, dtype=np.float64).reshape(-1, theta.shape[1]),
    )


def solve_ranked(
    robot, goals: np.ndarray, length: float, tables: tuple, n_seeds: int, bounds, *, max_iter: int, tol: float,
    rot_tol: float, damping: float, error_damping: float, reach: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Pose IK from prototype seeds: each target tries up to ``n_seeds`` of them, in order, until one converges.

    The feature of a target is :func:`torchik.data.pose_feature` with ``length``; the :data:`TOP_SEEDS`
    prototypes nearest in it (squared distance ``|c|² − 2 x·c + |x|²``) are the first candidates. Each
    candidate k becomes the seed ``θ_k + J_k⁺ e_k`` (``e_k`` the error from its pose to the target, see
    :func:`seed_tables`), and they are tried by increasing length of that correction; further seeds follow
    in feature-distance order. The answer is the first seed that converges, else the first seed's last
    iterate (within the limits); targets beyond ``reach`` keep the first seed, unrefined.

    Args:
        robot: The robot.
        goals: Target poses. Shape ``[B, 4, 4]``.
        length: The feature's rotation scale.
        tables: :func:`seed_tables` of the prototypes.
        n_seeds: Seeds tried at most per target.
        bounds: The joint limits as :func:`numpy_bounds` gives them.
        max_iter, tol, rot_tol, damping: The LM's settings, per seed.
        error_damping: w of the damping ``w |e|² + damping`` (:data:`torchik.ik.kernels.ERROR_DAMPING`).
        reach: Targets farther from the base are not refined.

    Returns:
        ``(theta [B, dof], converged [B], nearest squared feature distance [B], counts [B, 2])`` with counts
        the seeds tried and the LM steps taken per target.
    """
    goals = np.ascontiguousarray(goals, dtype=np.float64)
    b = goals.shape[0]
    out = np.empty((b, tables[1].shape[1]))
    converged = np.zeros(b, dtype=np.bool_)
    nearest = np.empty(b)
    counts = np.zeros((b, 2), dtype=np.int64)
    args = (
        goals, float(length), tables, int(n_seeds), _chain(robot), bounds,
        _settings(max_iter, tol, rot_tol, damping, error_damping), float(reach), out, converged, nearest, counts,
    )
    (_solve_parallel if _parallel(b) else _solve_serial)(*args)
    return out, converged, nearest, counts


def rigid_ok(goals: np.ndarray, tol: float) -> bool:
    """Whether every pose ``[B, 4, 4]`` is a finite rigid transform within ``tol`` (compiled check)."""
    return bool(_rigid_ok(np.ascontiguousarray(goals, dtype=np.float64), float(tol)))
