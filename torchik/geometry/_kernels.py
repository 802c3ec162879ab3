"""The compiled (numba) counterparts of :mod:`torchik.geometry`: the same formulas, written as scalar loops.

One function here for each torch function a compiled kernel needs, under the same name (:func:`axis_error` and
:func:`axis_rows` are the swing and twist halves of :func:`torchik.geometry.partial_error` and
:func:`torchik.geometry.partial_jacobian`, which the kernels call after :func:`to_target_frame`); each works on one pose
(or one joint vector) in place or into a caller's buffer, so a kernel's hot loop allocates nothing. Unchecked and
float64.
Nothing here is imported without numba (:mod:`torchik._numba`); nothing is compiled until the first call.

Shapes, as in :mod:`torchik.geometry`: ``goal [4, 4]`` (or ``[3, 4]``) a target, ``rot [3, 3]`` and ``pos [3]`` a pose,
``mask [6]`` the constrained components, ``vec [6, n]`` an error (``n = 1``) or the rows of a Jacobian.
"""

from __future__ import annotations

import math

import numpy as np

from torchik._numba import njit

TWO_PI = 2 * math.pi
_TINY = np.finfo(np.float64).tiny


@njit(cache=True, nogil=True)
def wrap(theta, upper):
    """:func:`torchik.geometry.wrap`: ``theta`` modulo 2π into ``(upper − 2π, upper]`` (a floor instead of the slower
    float modulo)."""
    x = upper - theta
    wrapped = upper - (x - TWO_PI * math.floor(x / TWO_PI))
    # the subtraction can round to exactly upper − 2π for inputs just above the window: the window's open end
    return wrapped if wrapped > upper - TWO_PI else wrapped + TWO_PI


@njit(cache=True, nogil=True)
def close(a, b, angular, radius):
    """Whether every joint of ``a [dof]`` is within ``radius`` of ``b [dof]``: ``max |joint_difference(a, b)| <=
    radius`` (:func:`torchik.geometry.joint_difference`, modulo 2π for ``angular [dof]`` joints)."""
    for q in range(a.shape[0]):
        d = a[q] - b[q]
        if angular[q]:
            d = wrap(d, math.pi)
        if abs(d) > radius:
            return False
    return True


@njit(cache=True, nogil=True)
def project(theta, lower, upper, continuous):
    """:func:`torchik.geometry.project` of ``theta [dof]`` in place: ``continuous [dof]`` joints wrapped into
    ``(upper − 2π, upper]``, then every joint clipped to ``[lower, upper]``."""
    for q in range(theta.shape[0]):
        t = theta[q]
        if continuous[q]:
            t = wrap(t, upper[q])
        theta[q] = min(max(t, lower[q]), upper[q])


@njit(cache=True, nogil=True)
def pose_error(goal, rot, pos, err):
    """:func:`torchik.geometry.pose_error` into ``err [6]``: ``p* − p`` and the rotation vector of ``R* Rᵀ``
    (unscaled, base frame; only the skew part and the trace of ``R* Rᵀ`` are formed)."""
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
def to_target_frame(goal, mask, vec, tmp):
    """:func:`torchik.geometry.to_target_frame` in place: both 3-row halves of ``vec [6, n]`` rotated into the target
    frame by ``R*ᵀ``, then masked. ``tmp [3]``: scratch."""
    n = vec.shape[1]
    for h in range(2):
        for c in range(n):
            for i in range(3):
                tmp[i] = goal[0, i] * vec[3 * h, c] + goal[1, i] * vec[3 * h + 1, c] + goal[2, i] * vec[3 * h + 2, c]
            for i in range(3):
                vec[3 * h + i, c] = tmp[i] * mask[3 * h + i]


@njit(cache=True, nogil=True)
def from_target_frame(goal, mask, vec, tmp):
    """:func:`torchik.geometry.from_target_frame` in place: ``vec [6, n]`` masked, then both halves rotated back into
    the base frame by ``R*``. ``tmp [3]``: scratch."""
    n = vec.shape[1]
    for h in range(2):
        for c in range(n):
            x = vec[3 * h, c] * mask[3 * h]
            y = vec[3 * h + 1, c] * mask[3 * h + 1]
            z = vec[3 * h + 2, c] * mask[3 * h + 2]
            for i in range(3):
                tmp[i] = goal[i, 0] * x + goal[i, 1] * y + goal[i, 2] * z
            for i in range(3):
                vec[3 * h + i, c] = tmp[i]


SWING, TWIST = 1, 2


@njit(cache=True, nogil=True)
def rotation_mode(mask):
    """:func:`torchik.geometry.rotation_mode` of one ``mask [6]``: ``(mode, axis)``."""
    n = 0
    for i in range(3):
        if mask[3 + i] != 0.0:
            n += 1
    if n == 2:
        for i in range(3):
            if mask[3 + i] == 0.0:
                return SWING, i
    if n == 1:
        for i in range(3):
            if mask[3 + i] != 0.0:
                return TWIST, i
    return 0, 0


@njit(cache=True, nogil=True)
def _e(goal, rot, a, c):
    """``(R*ᵀ R)[a, c]``: the target's axis ``a`` dotted with the current axis ``c``."""
    return goal[0, a] * rot[0, c] + goal[1, a] * rot[1, c] + goal[2, a] * rot[2, c]


@njit(cache=True, nogil=True)
def axis_error(goal, rot, mode, axis, mask, err):
    """The swing or twist of :func:`torchik.geometry.partial_error` (``mode`` of :func:`rotation_mode`, not 0) into
    ``err[3:6]``, target frame, masked."""
    k, i, j = axis, (axis + 1) % 3, (axis + 2) % 3
    if mode == SWING:
        # u = R*ᵀ R e_k; u × e_k has components u_j (row i), −u_i (row j), 0 (row k)
        ui, uj, uk = _e(goal, rot, i, k), _e(goal, rot, j, k), _e(goal, rot, k, k)
        sin = math.sqrt(ui * ui + uj * uj)
        if sin == 0.0 and uk < 0.0:
            err[3 + i], err[3 + j] = math.pi, 0.0
        else:
            f = math.atan2(sin, uk) / max(sin, _TINY)
            err[3 + i], err[3 + j] = uj * f, -ui * f
        err[3 + k] = 0.0
    else:
        psi = math.atan2(_e(goal, rot, i, j) - _e(goal, rot, j, i), _e(goal, rot, i, i) + _e(goal, rot, j, j))
        err[3 + i], err[3 + j], err[3 + k] = 0.0, 0.0, psi
    for c in range(3):
        err[3 + c] *= mask[3 + c]


@njit(cache=True, nogil=True)
def axis_rows(goal, rot, mode, axis, mask, vec):
    """The rotation rows of :func:`torchik.geometry.partial_jacobian` in place: ``vec [6, n]``'s rows 3-5 hold the
    angular rows in the target frame, unmasked (:func:`to_target_frame` with ones there); they become the swing's or
    the twist's rows, masked."""
    k, i, j = axis, (axis + 1) % 3, (axis + 2) % 3
    n = vec.shape[1]
    if mode == SWING:
        u0, u1, u2 = _e(goal, rot, 0, k), _e(goal, rot, 1, k), _e(goal, rot, 2, k)
        for c in range(n):
            d = u0 * vec[3, c] + u1 * vec[4, c] + u2 * vec[5, c]
            vec[3, c] = (vec[3, c] - u0 * d) * mask[3]
            vec[4, c] = (vec[4, c] - u1 * d) * mask[4]
            vec[5, c] = (vec[5, c] - u2 * d) * mask[5]
        return
    # x, y: the current axes i, j in the target frame; g as in partial_jacobian
    x = (_e(goal, rot, 0, i), _e(goal, rot, 1, i), _e(goal, rot, 2, i))
    y = (_e(goal, rot, 0, j), _e(goal, rot, 1, j), _e(goal, rot, 2, j))
    num = y[i] - x[j]
    den = x[i] + y[j]
    scale = 1.0 / max(num * num + den * den, _TINY)
    g0 = _twist_gradient(0, x, y, i, j, num, den) * scale
    g1 = _twist_gradient(1, x, y, i, j, num, den) * scale
    g2 = _twist_gradient(2, x, y, i, j, num, den) * scale
    for c in range(n):
        t = -(g0 * vec[3, c] + g1 * vec[4, c] + g2 * vec[5, c])
        vec[3, c], vec[4, c], vec[5, c] = 0.0, 0.0, 0.0
        vec[3 + k, c] = t * mask[3 + k]


@njit(cache=True, nogil=True)
def _cross_axis(v, a, r):
    """``(v × e_a)_r``: ``−v_{r+2}`` if ``a = r + 1``, ``v_{r+1}`` if ``a = r + 2`` (indices mod 3), else 0."""
    if a == (r + 1) % 3:
        return -v[(r + 2) % 3]
    if a == (r + 2) % 3:
        return v[(r + 1) % 3]
    return 0.0


@njit(cache=True, nogil=True)
def _twist_gradient(r, x, y, i, j, num, den):
    """Component ``r`` of ``d (y × e_i − x × e_j) − n (x × e_i + y × e_j)`` (unnormalised ``g``)."""
    return den * (_cross_axis(y, i, r) - _cross_axis(x, j, r)) - num * (_cross_axis(x, i, r) + _cross_axis(y, j, r))


@njit(cache=True, nogil=True)
def pose_feature(goal, length, feat):
    """:func:`torchik.geometry.pose_feature` into ``feat [9]``: ``[p; length · r1; length · r2]``."""
    for i in range(3):
        feat[i] = goal[i, 3]
        feat[3 + i] = length * goal[i, 0]
        feat[6 + i] = length * goal[i, 1]


@njit(cache=True, nogil=True)
def all_rigid(goals, tol):
    """:func:`torchik.geometry.is_rigid` of every pose ``goals [B, 4, 4]`` at once: whether each is finite, with
    ``|RᵀR − I| <= tol``, ``det R > 0`` and last row ``0 0 0 1`` within ``tol`` (stops at the first that is not)."""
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
