"""The compiled (numba) counterparts of :mod:`torchik.geometry`: the same formulas, written as scalar loops.

One function here for each torch function a compiled kernel needs, under the same name; each works on one pose (or one
joint vector) in place or into a caller's buffer, so a kernel's hot loop allocates nothing. Unchecked and float64.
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
