"""The compiled backend's decoupled seeds (:mod:`torchik.ik.decoupled`, the spec's solve_all): every solution of a full
pose of a 6R arm whose last three axes meet in one point, or whose second, third and fourth axes are parallel, in
closed form and in the order of :func:`torchik.ik.decoupled.seeds`."""

from __future__ import annotations

import math

import numpy as np

from torchik._numba import njit
from torchik.ik.decoupled import GRID, ILLINOIS_STEPS, PARALLEL, ROOT_TOL, ROOTS, SPHERICAL

_GRID_COS = np.cos(-math.pi + np.arange(GRID + 1) * (2.0 * math.pi / GRID))
_GRID_SIN = np.sin(-math.pi + np.arange(GRID + 1) * (2.0 * math.pi / GRID))


# ---------------------------------------------------------------------------------------------------------------
# Two equations a x + b y = c, d x + e y = f in (x, y) with x² + y² = r², whose seven coefficients (r² the last) are
# trigonometric polynomials of degree 2 in q: coef [7, 5] holds 1, cos q, sin q, cos 2q, sin 2q parts


@njit(cache=True, nogil=True)
def _at(i, coef, c, s, c2, s2):
    """Coefficient ``i`` at the angle of ``(cos q, sin q, cos 2q, sin 2q) = (c, s, c2, s2)``, and its derivative."""
    return (coef[i, 0] + coef[i, 1] * c + coef[i, 2] * s + coef[i, 3] * c2 + coef[i, 4] * s2,
            coef[i, 2] * c - coef[i, 1] * s + 2.0 * (coef[i, 4] * c2 - coef[i, 3] * s2))


@njit(cache=True, nogil=True)
def _both(c, s, coef):
    """``(g, g', nc, ns, det)`` at the angle of cosine ``c`` and sine ``s`` (:func:`_g`)."""
    c2, s2 = c * c - s * s, 2.0 * s * c
    a, da = _at(0, coef, c, s, c2, s2)
    b, db = _at(1, coef, c, s, c2, s2)
    cc, dcc = _at(2, coef, c, s, c2, s2)
    d, dd = _at(3, coef, c, s, c2, s2)
    e, de = _at(4, coef, c, s, c2, s2)
    f, df = _at(5, coef, c, s, c2, s2)
    r2, dr2 = _at(6, coef, c, s, c2, s2)
    det = a * e - b * d
    nc = cc * e - b * f
    ns = a * f - cc * d
    ddet = da * e + a * de - db * d - b * dd
    dnc = dcc * e + cc * de - db * f - b * df
    dns = da * f + a * df - dcc * d - cc * dd
    g = nc * nc + ns * ns - det * det * r2
    return g, 2.0 * (nc * dnc + ns * dns - det * ddet * r2) - det * det * dr2, nc, ns, det


@njit(cache=True, nogil=True)
def _g(q, coef):
    """``g(q) = nc² + ns² − det² r²`` of the 2×2 system at ``q``: ``(g, nc, ns, det)``, with ``(x, y) = (nc, ns) /
    det`` where ``g = 0``."""
    g, _, nc, ns, det = _both(math.cos(q), math.sin(q), coef)
    return g, nc, ns, det


@njit(cache=True, nogil=True)
def _fit(at0, at90, at180, coef):
    """Rows 0-5 of ``coef [7, 5]``: six functions affine in ``(cos q, sin q)`` from their values at q = 0, π/2 and π
    (``at* [>= 6]``); row 6 (r²) 1."""
    for i in range(6):
        mid = 0.5 * (at0[i] + at180[i])
        coef[i, 0], coef[i, 1], coef[i, 2], coef[i, 3], coef[i, 4] = mid, 0.5 * (at0[i] - at180[i]), at90[i] - mid, \
            0.0, 0.0
    coef[6, 0], coef[6, 1], coef[6, 2], coef[6, 3], coef[6, 4] = 1.0, 0.0, 0.0, 0.0, 0.0


@njit(cache=True, nogil=True)
def _slope(q, coef):
    """``g'(q)`` (:func:`_g`)."""
    return _both(math.cos(q), math.sin(q), coef)[1]


@njit(cache=True, nogil=True)
def _value(q, coef, slope):
    return _slope(q, coef) if slope else _g(q, coef)[0]


@njit(cache=True, nogil=True)
def _illinois(lo, hi, glo, ghi, coef, slope):
    """A root of ``g`` (``g'`` where ``slope``) in ``lo < hi`` (its values there of opposite signs): the Illinois rule,
    the last point evaluated (:func:`torchik.ik.decoupled._illinois`, the same steps)."""
    side = 0
    x = 0.5 * (lo + hi)
    for _ in range(ILLINOIS_STEPS):
        if not hi - lo > ROOT_TOL:
            break
        x = (lo * ghi - hi * glo) / (ghi - glo)
        if not lo < x < hi:
            x = 0.5 * (lo + hi)
        gx = _value(x, coef, slope)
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
def _roots(coef, roots, others):
    """The roots ``q`` of ``g`` on the grid, each with ``p = atan2(ns / det, nc / det)``, into ``roots`` and ``others``
    in increasing ``q``; their number. A cell whose ends have ``g`` of one sign holds two roots when ``g'`` changes
    sign in it towards zero and ``g`` does at the extremum (a target beside a fold)."""
    step = 2.0 * math.pi / GRID
    grid, slopes = np.empty(GRID + 1), np.empty(GRID + 1)
    for i in range(GRID + 1):
        grid[i], slopes[i] = _both(_GRID_COS[i], _GRID_SIN[i], coef)[:2]
    found = np.empty(ROOTS)
    nroots = 0
    for i in range(GRID):  # cell i: [q_i, q_{i+1}]
        lo, hi = -math.pi + i * step, -math.pi + (i + 1) * step
        ga, gb = grid[i], grid[i + 1]
        if ga == 0.0:
            if nroots < ROOTS:
                found[nroots] = lo
                nroots += 1
        elif ga * gb < 0.0:
            if nroots < ROOTS:
                found[nroots] = _illinois(lo, hi, ga, gb, coef, False)
                nroots += 1
        elif slopes[i] * slopes[i + 1] < 0.0 and slopes[i] * ga < 0.0 and nroots + 2 <= ROOTS:
            q = _illinois(lo, hi, slopes[i], slopes[i + 1], coef, True)  # the extremum
            gq = _g(q, coef)[0]
            if gq * ga < 0.0:
                found[nroots] = _illinois(lo, q, ga, gq, coef, False)
                found[nroots + 1] = _illinois(q, hi, gq, gb, coef, False)
                nroots += 2
    out = 0
    for n in range(nroots):
        _, nc, ns, det = _g(found[n], coef)
        if det != 0.0:
            roots[out], others[out] = found[n], math.atan2(ns / det, nc / det)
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
def _turned(q, a, out):
    """``Rz(q) a`` for ``a [3, 3]`` into ``out``."""
    c, s = math.cos(q), math.sin(q)
    for j in range(3):
        x, y = a[0, j], a[1, j]
        out[0, j], out[1, j], out[2, j] = c * x - s * y, s * x + c * y, a[2, j]


@njit(cache=True, nogil=True)
def _then(a, q, r, out):
    """``a Rz(q) r`` (``[3, 3]`` each) into ``out``."""
    c, s = math.cos(q), math.sin(q)
    for i in range(3):
        x, y, z = c * a[i, 0] + s * a[i, 1], c * a[i, 1] - s * a[i, 0], a[i, 2]
        for j in range(3):
            out[i, j] = x * r[0, j] + y * r[1, j] + z * r[2, j]


@njit(cache=True, nogil=True)
def _put(th, order, out, ok, slot):
    for i in range(6):
        out[slot, order[i]] = th[i]
    ok[slot] = True
    return slot + 1


# ---------------------------------------------------------------------------------------------------------------
# The last three axes meet in a point


@njit(cache=True, nogil=True)
def _w(q, v, r2, t2, w):
    """``w(q2) = t2 + R2 Rz(q2) v`` into ``w``."""
    c, s = math.cos(q), math.sin(q)
    x, y, z = c * v[0] - s * v[1], s * v[0] + c * v[1], v[2]
    for i in range(3):
        w[i] = t2[i] + r2[i, 0] * x + r2[i, 1] * y + r2[i, 2] * z


@njit(cache=True, nogil=True)
def _centre_rows(q, v, r2, t2, k, m, c1, c2, w, row):
    """At ``q2 = q``: the height and distance equations in ``u = conj(W z)`` (``W = w_x + i w_y``, ``z = e^{i q1}``)
    into ``row[:6]``, then ``w_z`` and ``|w|²`` into ``row[6:8]``; ``w(q2)`` into ``w``."""
    _w(q, v, r2, t2, w)
    row[0], row[1], row[2] = k[0], -k[1], c1 - k[2] * w[2]
    row[3], row[4] = m[0], -m[1]
    ww = w[0] * w[0] + w[1] * w[1] + w[2] * w[2]
    row[5] = c2 - 0.5 * ww - m[2] * w[2]
    row[6], row[7] = w[2], ww


@njit(cache=True, nogil=True)
def _spherical(goal, links, order, dec, out, ok):
    r0, t0, r1, t1 = links[0, :, :3], links[0, :, 3], links[1, :, :3], links[1, :, 3]
    r2, t2, r3, t3 = links[2, :, :3], links[2, :, 3], links[3, :, :3], links[3, :, 3]
    r4, r5, r6 = links[4, :, :3], links[5, :, :3], links[6, :, :3]
    centre, tool, shift = dec.centre, dec.tool, dec.shift
    cp = np.empty(3)  # the centre in the first joint's frame, from P
    for i in range(3):
        cs = goal[i, 0] * tool[0] + goal[i, 1] * tool[1] + goal[i, 2] * tool[2] + goal[i, 3] - t0[i]
        for j in range(3):
            if i == 0:
                cp[j] = 0.0
            cp[j] += r0[i, j] * cs
    cp[2] -= shift
    v, k, m = np.empty(3), np.empty(3), np.empty(3)
    for i in range(3):
        v[i] = r3[i, 0] * centre[0] + r3[i, 1] * centre[1] + r3[i, 2] * centre[2] + t3[i]
        k[i] = r1[2, i]
        m[i] = r1[0, i] * t1[0] + r1[1, i] * t1[1] + r1[2, i] * (t1[2] - shift)  # R1ᵀ (t1 − P)
    c1 = cp[2] - t1[2] + shift
    c2 = 0.5 * (cp[0] * cp[0] + cp[1] * cp[1] + cp[2] * cp[2] - m[0] * m[0] - m[1] * m[1] - m[2] * m[2])
    w, row = np.empty(3), np.empty((3, 8))
    q2s, q1s = np.empty(ROOTS), np.empty(ROOTS)
    for i in range(3):
        _centre_rows(0.5 * math.pi * i, v, r2, t2, k, m, c1, c2, w, row[i])
    if dec.intersecting:  # the distance from P fixes q2 (f = 0, a sinusoid), the height then q1
        n = 0
        two = np.empty(2)
        mid = 0.5 * (row[0, 5] + row[2, 5])
        for j in range(_sinusoid(0.5 * (row[0, 5] - row[2, 5]), row[1, 5] - mid, -mid, two, 0)):
            _w(two[j], v, r2, t2, w)
            got = _sinusoid(k[0] * w[0] + k[1] * w[1], k[1] * w[0] - k[0] * w[1], c1 - k[2] * w[2], q1s, n)
            for a in range(got):
                q2s[n + a] = two[j]
            n += got
    else:  # |u|² = |W|² = |w|² − w_z²: degree 2 in q2
        coef = np.empty((7, 5))
        _fit(row[0], row[1], row[2], coef)
        z0, zc, zs = 0.5 * (row[0, 6] + row[2, 6]), 0.5 * (row[0, 6] - row[2, 6]), row[1, 6] - 0.5 * (row[0, 6] + row[2, 6])
        n0, nc, ns = 0.5 * (row[0, 7] + row[2, 7]), 0.5 * (row[0, 7] - row[2, 7]), row[1, 7] - 0.5 * (row[0, 7] + row[2, 7])
        coef[6, 0] = n0 - z0 * z0 - 0.5 * (zc * zc + zs * zs)
        coef[6, 1], coef[6, 2] = nc - 2.0 * z0 * zc, ns - 2.0 * z0 * zs
        coef[6, 3], coef[6, 4] = -0.5 * (zc * zc - zs * zs), -zc * zs
        n = _roots(coef, q2s, q1s)
        for r in range(n):  # z = conj(u) / W
            _w(q2s[r], v, r2, t2, w)
            q1s[r] = -q1s[r] - math.atan2(w[1], w[0])
    slot = 0
    rot, tmp, mm = np.empty((3, 3)), np.empty((3, 3)), np.empty((3, 3))
    th, q4s = np.empty(6), np.empty(2)
    ux, uy, uz = r5[0, 2], r5[1, 2], r5[2, 2]
    for r in range(n):
        q2, q1 = q2s[r], q1s[r]
        _w(q2, v, r2, t2, w)
        c, s = math.cos(q1), math.sin(q1)
        rw0, rw1 = c * w[0] - s * w[1], s * w[0] + c * w[1]
        u0 = t1[0] + r1[0, 0] * rw0 + r1[0, 1] * rw1 + r1[0, 2] * w[2]
        u1 = t1[1] + r1[1, 0] * rw0 + r1[1, 1] * rw1 + r1[1, 2] * w[2]
        q0 = math.atan2(cp[1], cp[0]) - math.atan2(u1, u0)
        _then(r0, q0, r1, rot)  # R_3 = R0 Rz(q0) R1 Rz(q1) R2 Rz(q2) R3
        _then(rot, q1, r2, tmp)
        _then(tmp, q2, r3, rot)
        for i in range(3):  # M = R_3ᵀ R R6ᵀ
            for j in range(3):
                acc = 0.0
                for a in range(3):
                    acc += rot[a, i] * (goal[a, 0] * r6[j, 0] + goal[a, 1] * r6[j, 1] + goal[a, 2] * r6[j, 2])
                mm[i, j] = acc
        alpha = r4[2, 0] * ux + r4[2, 1] * uy
        beta = r4[2, 1] * ux - r4[2, 0] * uy
        for q4 in q4s[: _sinusoid(alpha, beta, mm[2, 2] - r4[2, 2] * uz, q4s, 0)]:
            c, s = math.cos(q4), math.sin(q4)
            px, py = c * ux - s * uy, s * ux + c * uy
            y0 = r4[0, 0] * px + r4[0, 1] * py + r4[0, 2] * uz
            y1 = r4[1, 0] * px + r4[1, 1] * py + r4[1, 2] * uz
            q3 = math.atan2(mm[1, 2], mm[0, 2]) - math.atan2(y1, y0)
            _turned(q4, r5, tmp)  # Rz(q5) = (Rz(q3) R4 Rz(q4) R5)ᵀ M: its first column
            for i in range(3):
                for j in range(3):
                    rot[i, j] = r4[i, 0] * tmp[0, j] + r4[i, 1] * tmp[1, j] + r4[i, 2] * tmp[2, j]
            _turned(q3, rot, tmp)
            n0 = tmp[0, 0] * mm[0, 0] + tmp[1, 0] * mm[1, 0] + tmp[2, 0] * mm[2, 0]
            n1 = tmp[0, 1] * mm[0, 0] + tmp[1, 1] * mm[1, 0] + tmp[2, 1] * mm[2, 0]
            th[0], th[1], th[2], th[3], th[4], th[5] = q0, q1, q2, q3, q4, math.atan2(n1, n0)
            slot = _put(th, order, out, ok, slot)
    return slot


# ---------------------------------------------------------------------------------------------------------------
# The second, third and fourth axes are parallel


@njit(cache=True, nogil=True)
def _parallel_rows(q, qm, base, g5, t6, r5z, k1, rho_z, height, y, z, row):
    """At ``q5 = q``: ``y(q5)`` (the parallel axes' direction condition) and ``z(q5)`` (the fifth joint's origin, in
    the first joint's frame) into ``y``, ``z``, and their equations in ``(cos q0, sin q0)`` into ``row [6]``."""
    c, s = math.cos(q), math.sin(q)
    a0, a1, a2 = c * r5z[0] + s * r5z[1], c * r5z[1] - s * r5z[0], r5z[2]  # Rz(−q5) R5ᵀ e_z
    b0, b1, b2 = c * g5[0] + s * g5[1] - t6[0], c * g5[1] - s * g5[0] - t6[1], g5[2] - t6[2]  # Rz(−q5) g5 − t6
    for i in range(3):
        y[i] = qm[i, 0] * a0 + qm[i, 1] * a1 + qm[i, 2] * a2
        z[i] = base[i] + qm[i, 0] * b0 + qm[i, 1] * b1 + qm[i, 2] * b2
    row[0] = y[0] * k1[0] + y[1] * k1[1]
    row[1] = y[1] * k1[0] - y[0] * k1[1]
    row[2] = rho_z - y[2] * k1[2]
    row[3] = z[0] * k1[0] + z[1] * k1[1]
    row[4] = z[1] * k1[0] - z[0] * k1[1]
    row[5] = height - z[2] * k1[2]


@njit(cache=True, nogil=True)
def _parallel(goal, links, order, dec, out, ok):
    r0, t0, r1, t1 = links[0, :, :3], links[0, :, 3], links[1, :, :3], links[1, :, 3]
    r2, t2, r3, t3 = links[2, :, :3], links[2, :, 3], links[3, :, :3], links[3, :, 3]
    r4, t4, r5, t5 = links[4, :, :3], links[4, :, 3], links[5, :, :3], links[5, :, 3]
    r6, t6 = links[6, :, :3], links[6, :, 3]
    rho, height = dec.rho, dec.height
    qm = np.empty((3, 3))  # Q = R0ᵀ R R6ᵀ
    for i in range(3):
        for j in range(3):
            acc = 0.0
            for a in range(3):
                acc += r0[a, i] * (goal[a, 0] * r6[j, 0] + goal[a, 1] * r6[j, 1] + goal[a, 2] * r6[j, 2])
            qm[i, j] = acc
    base, g5, r5z, k1 = np.empty(3), np.empty(3), np.empty(3), np.empty(3)
    for i in range(3):
        base[i] = r0[0, i] * (goal[0, 3] - t0[0]) + r0[1, i] * (goal[1, 3] - t0[1]) + r0[2, i] * (goal[2, 3] - t0[2])
        g5[i] = -(r5[0, i] * t5[0] + r5[1, i] * t5[1] + r5[2, i] * t5[2])  # −R5ᵀ t5
        r5z[i] = r5[2, i]
        k1[i] = r1[i, 2]
    y, z, row, coef = np.empty(3), np.empty(3), np.empty((3, 6)), np.empty((7, 5))
    for i in range(3):
        _parallel_rows(0.5 * math.pi * i, qm, base, g5, t6, r5z, k1, rho[2], height, y, z, row[i])
    _fit(row[0], row[1], row[2], coef)
    q5s, q0s = np.empty(ROOTS), np.empty(ROOTS)
    n = _roots(coef, q5s, q0s)
    slot = 0
    pr, tmp, rot = np.empty((3, 3)), np.empty((3, 3)), np.empty((3, 3))
    th, q2s, o3, u = np.empty(6), np.empty(2), np.empty(3), np.empty(3)
    m2 = np.empty(3)
    for i in range(3):
        m2[i] = r2[0, i] * t2[0] + r2[1, i] * t2[1] + r2[2, i] * t2[2]  # R2ᵀ t2
    for r in range(n):
        q5, q0 = q5s[r], q0s[r]
        _parallel_rows(q5, qm, base, g5, t6, r5z, k1, rho[2], height, y, z, row[0])
        # q4: Rz(q4) b = rho with b = R5 Rz(q5) Qᵀ Rz(q0) k1
        c, s = math.cos(q0), math.sin(q0)
        e0, e1, e2 = c * k1[0] - s * k1[1], s * k1[0] + c * k1[1], k1[2]
        f = np.empty(3)
        for i in range(3):
            f[i] = qm[0, i] * e0 + qm[1, i] * e1 + qm[2, i] * e2
        c5, s5 = math.cos(q5), math.sin(q5)
        h0, h1, h2 = c5 * f[0] - s5 * f[1], s5 * f[0] + c5 * f[1], f[2]
        b0 = r5[0, 0] * h0 + r5[0, 1] * h1 + r5[0, 2] * h2
        b1 = r5[1, 0] * h0 + r5[1, 1] * h1 + r5[1, 2] * h2
        q4 = math.atan2(rho[1], rho[0]) - math.atan2(b1, b0)
        # P_R = R1ᵀ Rz(−q0) Q Rz(−q5) R5ᵀ Rz(−q4), and O3 = P_R (−R4ᵀ t4) + R1ᵀ (Rz(−q0) z − t1)
        for i in range(3):
            for j in range(3):
                tmp[i, j] = r5[j, i]  # R5ᵀ
        _turned(-q5, tmp, rot)
        for i in range(3):
            for j in range(3):
                tmp[i, j] = qm[i, 0] * rot[0, j] + qm[i, 1] * rot[1, j] + qm[i, 2] * rot[2, j]
        _turned(-q0, tmp, rot)
        for i in range(3):
            for j in range(3):
                tmp[i, j] = r1[0, i] * rot[0, j] + r1[1, i] * rot[1, j] + r1[2, i] * rot[2, j]
        c4, s4 = math.cos(q4), math.sin(q4)
        for i in range(3):  # times Rz(−q4)
            x, yy = tmp[i, 0], tmp[i, 1]
            pr[i, 0], pr[i, 1], pr[i, 2] = c4 * x - s4 * yy, s4 * x + c4 * yy, tmp[i, 2]
        z0, z1 = c * z[0] + s * z[1] - t1[0], c * z[1] - s * z[0] - t1[1]
        z2 = z[2] - t1[2]
        for i in range(3):
            g4 = -(r4[0, 0] * t4[0] + r4[1, 0] * t4[1] + r4[2, 0] * t4[2]) * pr[i, 0] \
                 - (r4[0, 1] * t4[0] + r4[1, 1] * t4[1] + r4[2, 1] * t4[2]) * pr[i, 1] \
                 - (r4[0, 2] * t4[0] + r4[1, 2] * t4[1] + r4[2, 2] * t4[2]) * pr[i, 2]
            o3[i] = g4 + r1[0, i] * z0 + r1[1, i] * z1 + r1[2, i] * z2
        # the planar elbow: |t2 + R2 Rz(q2) t3| = |O3|, then q1 turns it onto O3, then q3 closes the rotation
        alpha = m2[0] * t3[0] + m2[1] * t3[1]
        beta = m2[1] * t3[0] - m2[0] * t3[1]
        gamma = 0.5 * (o3[0] * o3[0] + o3[1] * o3[1] + o3[2] * o3[2] - t2[0] * t2[0] - t2[1] * t2[1] - t2[2] * t2[2]
                       - t3[0] * t3[0] - t3[1] * t3[1] - t3[2] * t3[2]) - m2[2] * t3[2]
        for q2 in q2s[: _sinusoid(alpha, beta, gamma, q2s, 0)]:
            c2, s2 = math.cos(q2), math.sin(q2)
            x, yy = c2 * t3[0] - s2 * t3[1], s2 * t3[0] + c2 * t3[1]
            for i in range(3):
                u[i] = t2[i] + r2[i, 0] * x + r2[i, 1] * yy + r2[i, 2] * t3[2]
            q1 = math.atan2(o3[1], o3[0]) - math.atan2(u[1], u[0])
            _turned(q1, r2, tmp)  # Rz(q1) R2 Rz(q2) R3
            _then(tmp, q2, r3, rot)
            # Rz(q3) = (Rz(q1) R2 Rz(q2) R3)ᵀ P_R R4ᵀ: its first column
            n0 = 0.0
            n1 = 0.0
            for a in range(3):
                col = pr[a, 0] * r4[0, 0] + pr[a, 1] * r4[0, 1] + pr[a, 2] * r4[0, 2]
                n0 += rot[a, 0] * col
                n1 += rot[a, 1] * col
            th[0], th[1], th[2], th[3], th[4], th[5] = q0, q1, q2, math.atan2(n1, n0), q4, q5
            slot = _put(th, order, out, ok, slot)
    return slot


@njit(cache=True, nogil=True)
def decoupled(goal, links, order, dec, out, ok):
    """The decoupled seeds of the full pose ``goal [4, 4]`` into ``out [SEEDS, dof]`` (by joint, ``order`` as in
    :class:`~torchik.ik._compiled.chain.Arm`) with ``ok [SEEDS]`` (:func:`torchik.ik.decoupled.seeds`, the same
    order); the number of slots written."""
    for j in range(ok.shape[0]):
        ok[j] = False
    if dec.kind == SPHERICAL:
        return _spherical(goal, links, order, dec, out, ok)
    if dec.kind == PARALLEL:
        return _parallel(goal, links, order, dec, out, ok)
    return 0
