"""The compiled backend's wrist-centre decoupling (:mod:`torchik.ik.decoupled`, the spec's solve_all, Decoupling):
the closed-form seeds of a full pose of a 6R arm whose last three axes meet in one point."""

from __future__ import annotations

import math

import numpy as np

from torchik._numba import njit
from torchik.ik.decoupled import GRID, ILLINOIS_STEPS, ROOT_TOL, ROOTS, TANGENT_STEPS

GOLDEN = (math.sqrt(5.0) - 1.0) / 2.0


@njit(cache=True, nogil=True)
def _g(q, v, r2, t2, k, m, c1, c2, w):
    """``g(q2)`` (:mod:`torchik.ik.decoupled`) with ``w(q2)`` into ``w [3]``: ``(g, nc, ns, det)``."""
    c, s = math.cos(q), math.sin(q)
    x, y, z = c * v[0] - s * v[1], s * v[0] + c * v[1], v[2]
    for i in range(3):
        w[i] = t2[i] + r2[i, 0] * x + r2[i, 1] * y + r2[i, 2] * z
    a = k[0] * w[0] + k[1] * w[1]
    b = k[1] * w[0] - k[0] * w[1]
    cc = c1 - k[2] * w[2]
    d = m[0] * w[0] + m[1] * w[1]
    e = m[1] * w[0] - m[0] * w[1]
    f = c2 - 0.5 * (w[0] * w[0] + w[1] * w[1] + w[2] * w[2]) - m[2] * w[2]
    det = a * e - b * d
    nc = cc * e - b * f
    ns = a * f - cc * d
    return nc * nc + ns * ns - det * det, nc, ns, det


@njit(cache=True, nogil=True)
def _illinois(lo, hi, glo, ghi, v, r2, t2, k, m, c1, c2, w):
    """A root of ``g`` in ``lo < hi`` (``g(lo)``, ``g(hi)`` of opposite signs): the Illinois rule, the last point
    evaluated (:func:`torchik.ik.decoupled._illinois`, the same steps)."""
    side = 0
    x = 0.5 * (lo + hi)
    for _ in range(ILLINOIS_STEPS):
        if not hi - lo > ROOT_TOL:
            break
        x = (lo * ghi - hi * glo) / (ghi - glo)
        if not lo < x < hi:
            x = 0.5 * (lo + hi)
        gx = _g(x, v, r2, t2, k, m, c1, c2, w)[0]
        if gx == 0.0:
            break
        if gx * ghi > 0.0:  # the root lies in [lo, x]
            if side < 0:
                glo *= 0.5
            hi, ghi, side = x, gx, -1
        else:
            if side > 0:
                ghi *= 0.5
            lo, glo, side = x, gx, 1
    return x


@njit(cache=True, nogil=True)
def _extremum(lo, hi, sign, v, r2, t2, k, m, c1, c2, w):
    """The minimum of ``sign · g`` on ``[lo, hi]`` by golden sections: ``(q, g(q))``."""
    a, b = lo, hi
    x1, x2 = b - GOLDEN * (b - a), a + GOLDEN * (b - a)
    f1 = sign * _g(x1, v, r2, t2, k, m, c1, c2, w)[0]
    f2 = sign * _g(x2, v, r2, t2, k, m, c1, c2, w)[0]
    for _ in range(TANGENT_STEPS):
        if f1 < f2:
            b, x2, f2 = x2, x1, f1
            x1 = b - GOLDEN * (b - a)
            f1 = sign * _g(x1, v, r2, t2, k, m, c1, c2, w)[0]
        else:
            a, x1, f1 = x1, x2, f2
            x2 = a + GOLDEN * (b - a)
            f2 = sign * _g(x2, v, r2, t2, k, m, c1, c2, w)[0]
    x = 0.5 * (a + b)
    return x, _g(x, v, r2, t2, k, m, c1, c2, w)[0]


@njit(cache=True, nogil=True)
def _rz_times(q, a, out):
    """``Rz(q) a`` for ``a [3, 3]`` into ``out``."""
    c, s = math.cos(q), math.sin(q)
    for j in range(3):
        x, y = a[0, j], a[1, j]
        out[0, j], out[1, j], out[2, j] = c * x - s * y, s * x + c * y, a[2, j]


@njit(cache=True, nogil=True)
def _skew(v, r2, t2, k, m, c1, c2, w, roots, q1s):
    """The positions of skew first two axes: the roots of ``g`` on the grid (a local minimum of ``|g|`` checked for
    two roots between grid points), each ``q1`` from the 2×2 system; into ``roots`` (``q2``) and ``q1s``, in
    increasing ``q2``; their number."""
    step = 2.0 * math.pi / GRID
    grid = np.empty(GRID + 1)
    for i in range(GRID + 1):
        grid[i] = _g(-math.pi + i * step, v, r2, t2, k, m, c1, c2, w)[0]
    found = np.empty(ROOTS)
    nroots = 0
    for i in range(GRID):  # cell i: [q_i, q_{i+1}]
        lo, hi = -math.pi + i * step, -math.pi + (i + 1) * step
        ga, gb = grid[i], grid[i + 1]
        if ga == 0.0:
            if nroots < ROOTS:
                found[nroots] = lo
                nroots += 1
            continue
        if ga * gb < 0.0:
            if nroots < ROOTS:
                found[nroots] = _illinois(lo, hi, ga, gb, v, r2, t2, k, m, c1, c2, w)
                nroots += 1
            continue
        # a local minimum of |g| at q_i with no sign change on either side: two roots may lie within a cell of it
        before = grid[i - 1] if i > 0 else grid[GRID - 1]
        if abs(ga) < abs(before) and abs(ga) < abs(gb) and before * ga > 0.0:
            sign = 1.0 if ga > 0.0 else -1.0
            q, gq = _extremum(lo - step, hi, sign, v, r2, t2, k, m, c1, c2, w)
            if sign * gq < 0.0 and nroots + 2 <= ROOTS:
                found[nroots] = _illinois(lo - step, q, before, gq, v, r2, t2, k, m, c1, c2, w)
                found[nroots + 1] = _illinois(q, hi, gq, gb, v, r2, t2, k, m, c1, c2, w)
                nroots += 2
    out = 0
    for n in range(nroots):
        _, nc, ns, det = _g(found[n], v, r2, t2, k, m, c1, c2, w)
        if det != 0.0:
            roots[out], q1s[out] = found[n], math.atan2(ns / det, nc / det)
            out += 1
    return out


@njit(cache=True, nogil=True)
def _sinusoid(a, b, c, out, at):
    """The solutions of ``a cos x + b sin x = c`` into ``out[at:]``, ``+acos`` first (a tangency within 1e-9 as one
    double root, written twice); their number (0 or 2)."""
    rho = math.hypot(a, b)
    if not rho > 0.0:
        return 0
    x = c / rho
    if abs(x) > 1.0:
        if abs(x) > 1.0 + 1e-9:
            return 0
        x = 1.0 if x > 0.0 else -1.0
    phi, spread = math.atan2(b, a), math.acos(x)
    out[at], out[at + 1] = phi + spread, phi - spread
    return 2


@njit(cache=True, nogil=True)
def _meeting(v, r2, t2, k, m, c1, c2, w, roots, q1s):
    """The positions of first two axes that meet in ``P``: ``|c' − P|`` fixes ``q2`` (a sinusoid, ``f(q2) = c2 −
    |w|²/2 − m_z w_z = 0``), the height along the first axis then ``q1``; into ``roots`` (``q2``) and ``q1s``."""
    f = np.empty(3)
    for i, q in enumerate((0.0, 0.5 * math.pi, math.pi)):
        _g(q, v, r2, t2, k, m, c1, c2, w)
        f[i] = c2 - 0.5 * (w[0] * w[0] + w[1] * w[1] + w[2] * w[2]) - m[2] * w[2]
    mid = 0.5 * (f[0] + f[2])
    q2s = np.empty(2)
    n2 = _sinusoid(0.5 * (f[0] - f[2]), f[1] - mid, -mid, q2s, 0)
    out = 0
    for i in range(n2):
        _g(q2s[i], v, r2, t2, k, m, c1, c2, w)
        a = k[0] * w[0] + k[1] * w[1]
        b = k[1] * w[0] - k[0] * w[1]
        n1 = _sinusoid(a, b, c1 - k[2] * w[2], q1s, out)
        for j in range(n1):
            roots[out + j] = q2s[i]
        out += n1
    return out


@njit(cache=True, nogil=True)
def decoupled(goal, links, order, wrist, out, ok):
    """The decoupled seeds of the full pose ``goal [4, 4]`` into ``out [SEEDS, dof]`` (by joint, ``order`` as in
    :class:`~torchik.ik._compiled.chain.Arm`) with ``ok [SEEDS]``: for each root of ``g`` in increasing ``q2``, the
    wrist with ``q4 = φ + acos`` then ``φ − acos``; the number of slots written."""
    for j in range(ok.shape[0]):
        ok[j] = False
    r0, t0, r1, t1 = links[0, :, :3], links[0, :, 3], links[1, :, :3], links[1, :, 3]
    r2, t2, r3, t3 = links[2, :, :3], links[2, :, 3], links[3, :, :3], links[3, :, 3]
    r4, r5, r6 = links[4, :, :3], links[5, :, :3], links[6, :, :3]
    centre, tool = wrist.centre, wrist.tool
    cstar = np.empty(3)
    for i in range(3):
        cstar[i] = goal[i, 0] * tool[0] + goal[i, 1] * tool[1] + goal[i, 2] * tool[2] + goal[i, 3]
    cp = np.empty(3)  # the centre in the first joint's frame
    for i in range(3):
        cp[i] = r0[0, i] * (cstar[0] - t0[0]) + r0[1, i] * (cstar[1] - t0[1]) + r0[2, i] * (cstar[2] - t0[2])
    v = np.empty(3)
    for i in range(3):
        v[i] = r3[i, 0] * centre[0] + r3[i, 1] * centre[1] + r3[i, 2] * centre[2] + t3[i]
    k = np.empty(3)
    m = np.empty(3)  # R1ᵀ (t1 − P): P the point of the first axis the distances are taken from
    shift = wrist.shift
    for i in range(3):
        k[i] = r1[2, i]
        m[i] = r1[0, i] * t1[0] + r1[1, i] * t1[1] + r1[2, i] * (t1[2] - shift)
    cp[2] -= shift
    c1 = cp[2] - t1[2] + shift
    c2 = 0.5 * (cp[0] * cp[0] + cp[1] * cp[1] + cp[2] * cp[2] - m[0] * m[0] - m[1] * m[1] - m[2] * m[2])
    w = np.empty(3)
    roots = np.empty(ROOTS)
    q1s = np.empty(ROOTS)
    if wrist.intersecting:
        nroots = _meeting(v, r2, t2, k, m, c1, c2, w, roots, q1s)
    else:
        nroots = _skew(v, r2, t2, k, m, c1, c2, w, roots, q1s)
    # ... each root: q1 from the 2x2 system, q0 by a turn about the first axis, then the wrist
    slot = 0
    rot = np.empty((3, 3))
    tmp = np.empty((3, 3))
    mm = np.empty((3, 3))
    th = np.empty(6)
    for n in range(nroots):
        q2, q1 = roots[n], q1s[n]
        _g(q2, v, r2, t2, k, m, c1, c2, w)
        c, s = math.cos(q1), math.sin(q1)
        rw0, rw1 = c * w[0] - s * w[1], s * w[0] + c * w[1]
        u0 = t1[0] + r1[0, 0] * rw0 + r1[0, 1] * rw1 + r1[0, 2] * w[2]
        u1 = t1[1] + r1[1, 0] * rw0 + r1[1, 1] * rw1 + r1[1, 2] * w[2]
        q0 = math.atan2(cp[1], cp[0]) - math.atan2(u1, u0)  # P lies on the first axis: cp's xy are c''s
        # R_3 = R0 Rz(q0) R1 Rz(q1) R2 Rz(q2) R3
        for i in range(3):
            for j in range(3):
                rot[i, j] = r0[i, j]
        for q, r in ((q0, r1), (q1, r2), (q2, r3)):
            c, s = math.cos(q), math.sin(q)
            for i in range(3):
                x, y = rot[i, 0], rot[i, 1]
                rot[i, 0], rot[i, 1] = c * x + s * y, c * y - s * x
            for i in range(3):
                for j in range(3):
                    tmp[i, j] = rot[i, 0] * r[0, j] + rot[i, 1] * r[1, j] + rot[i, 2] * r[2, j]
            for i in range(3):
                for j in range(3):
                    rot[i, j] = tmp[i, j]
        # M = R_3ᵀ R R6ᵀ
        for i in range(3):
            for j in range(3):
                acc = 0.0
                for a in range(3):
                    acc += rot[a, i] * (goal[a, 0] * r6[j, 0] + goal[a, 1] * r6[j, 1] + goal[a, 2] * r6[j, 2])
                mm[i, j] = acc
        ux, uy, uz = r5[0, 2], r5[1, 2], r5[2, 2]
        alpha = r4[2, 0] * ux + r4[2, 1] * uy
        beta = r4[2, 1] * ux - r4[2, 0] * uy
        gamma = mm[2, 2] - r4[2, 2] * uz
        rho = math.hypot(alpha, beta)
        x = gamma / rho
        if abs(x) > 1.0:
            if abs(x) > 1.0 + 1e-9:
                continue
            x = 1.0 if x > 0.0 else -1.0
        phi, spread = math.atan2(beta, alpha), math.acos(x)
        for q4 in (phi + spread, phi - spread):
            c, s = math.cos(q4), math.sin(q4)
            px, py = c * ux - s * uy, s * ux + c * uy
            y0 = r4[0, 0] * px + r4[0, 1] * py + r4[0, 2] * uz
            y1 = r4[1, 0] * px + r4[1, 1] * py + r4[1, 2] * uz
            q3 = math.atan2(mm[1, 2], mm[0, 2]) - math.atan2(y1, y0)
            # Rz(q5) = (Rz(q3) R4 Rz(q4) R5)ᵀ M: its first column
            _rz_times(q4, r5, tmp)
            for i in range(3):
                for j in range(3):
                    rot[i, j] = r4[i, 0] * tmp[0, j] + r4[i, 1] * tmp[1, j] + r4[i, 2] * tmp[2, j]
            _rz_times(q3, rot, tmp)
            n0 = tmp[0, 0] * mm[0, 0] + tmp[1, 0] * mm[1, 0] + tmp[2, 0] * mm[2, 0]
            n1 = tmp[0, 1] * mm[0, 0] + tmp[1, 1] * mm[1, 0] + tmp[2, 1] * mm[2, 0]
            q5 = math.atan2(n1, n0)
            th[0], th[1], th[2], th[3], th[4], th[5] = q0, q1, q2, q3, q4, q5
            for i in range(6):
                out[slot, order[i]] = th[i]
            ok[slot] = True
            slot += 1
    return slot
