"""The compiled (numba) backend of the collision queries: float64 on the CPU, the same specification as
:mod:`torchik.collision._torch` (the same frames, spheres and signed distances, term by term).

It differs only in what it skips, never in a value: a link pair, a sphere against a link, or a link against an
obstacle whose bounding spheres are farther apart than the best distance found so far (``distance``) or than the
margin (``in_collision``) cannot hold the minimum, and ``in_collision`` stops at the first pair within the margin.
Imported only when numba is available.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from torchik._numba import njit, prange

__all__ = ["Model", "Obstacles", "query"]

_TINY = np.finfo(np.float64).tiny


class Model(NamedTuple):
    """The model's arrays: the chain, the spheres sorted by link, each link's bounding sphere, the allowed pairs.

    Shape:
        origins ``[S, 4, 4]``, joint ``[S]`` (-1: fixed), axis ``[dof, 3]``, prismatic ``[dof]``, local ``[N, 4]``,
        frame ``[N]``, start ``[L + 1]`` (link l owns spheres ``start[l]:start[l + 1]``), link_frame ``[L]``,
        bound ``[L, 4]`` (in the link's frame), pairs ``[P, 2]``.
    """

    origins: np.ndarray
    joint: np.ndarray
    axis: np.ndarray
    prismatic: np.ndarray
    local: np.ndarray
    frame: np.ndarray
    start: np.ndarray
    link_frame: np.ndarray
    bound: np.ndarray
    pairs: np.ndarray


class Obstacles(NamedTuple):
    """A scene's arrays (see :class:`torchik.collision.Scene`), float64 and int64."""

    spheres: np.ndarray
    sphere_owner: np.ndarray
    capsules: np.ndarray
    capsule_owner: np.ndarray
    box_rot: np.ndarray
    box_pos: np.ndarray
    box_half: np.ndarray
    box_owner: np.ndarray
    halfspaces: np.ndarray
    halfspace_owner: np.ndarray


@njit(cache=True)
def _norm3(x, y, z):
    return math.sqrt(max(x * x + y * y + z * z, _TINY))


@njit(cache=True)
def _frames(theta, m, rot, pos):
    """Every frame of the chain (as :func:`torchik.collision._torch.frames`) into ``rot [F, 3, 3]``, ``pos [F, 3]``."""
    rot[0] = np.eye(3)
    pos[0] = 0.0
    r = np.eye(3)
    p = np.zeros(3)
    for s in range(m.joint.shape[0]):
        o = m.origins[s]
        p = p + r @ np.ascontiguousarray(o[:3, 3])  # contiguous operands: numba's fast matrix product
        r = r @ np.ascontiguousarray(o[:3, :3])
        j = m.joint[s]
        if j >= 0:
            k = m.axis[j]
            q = theta[j]
            if m.prismatic[j]:
                p = p + (r @ k) * q
            else:
                c, sn = math.cos(q), math.sin(q)
                kx, ky, kz = k[0], k[1], k[2]
                # Rodrigues for the unit axis k: cos q I + sin q [k]x + (1 - cos q) k k^T
                t = 1.0 - c
                mot = np.array([
                    [c + t * kx * kx, t * kx * ky - sn * kz, t * kx * kz + sn * ky],
                    [t * ky * kx + sn * kz, c + t * ky * ky, t * ky * kz - sn * kx],
                    [t * kz * kx - sn * ky, t * kz * ky + sn * kx, c + t * kz * kz],
                ])
                r = r @ mot
        rot[s + 1] = r
        pos[s + 1] = p


@njit(cache=True)
def _to_world(rot, pos, f, x, y, z, out, i):
    for d in range(3):
        out[i, d] = rot[f, d, 0] * x + rot[f, d, 1] * y + rot[f, d, 2] * z + pos[f, d]


@njit(cache=True)
def _obstacle(cx, cy, cz, r, ob, kind, k):
    """Signed distance from the sphere (c, r) to obstacle k of a kind (0 sphere, 1 capsule, 2 box, 3 half-space)."""
    if kind == 0:
        s = ob.spheres[k]
        return _norm3(cx - s[0], cy - s[1], cz - s[2]) - s[3] - r
    if kind == 1:
        s = ob.capsules[k]
        abx, aby, abz = s[3] - s[0], s[4] - s[1], s[5] - s[2]
        rx, ry, rz = cx - s[0], cy - s[1], cz - s[2]
        t = (rx * abx + ry * aby + rz * abz) / max(abx * abx + aby * aby + abz * abz, _TINY)
        t = min(max(t, 0.0), 1.0)
        return _norm3(rx - t * abx, ry - t * aby, rz - t * abz) - s[6] - r
    if kind == 2:
        rot, p, h = ob.box_rot[k], ob.box_pos[k], ob.box_half[k]
        dx, dy, dz = cx - p[0], cy - p[1], cz - p[2]
        ux = abs(rot[0, 0] * dx + rot[1, 0] * dy + rot[2, 0] * dz) - h[0]
        uy = abs(rot[0, 1] * dx + rot[1, 1] * dy + rot[2, 1] * dz) - h[1]
        uz = abs(rot[0, 2] * dx + rot[1, 2] * dy + rot[2, 2] * dz) - h[2]
        outside = _norm3(max(ux, 0.0), max(uy, 0.0), max(uz, 0.0))
        return outside + min(max(ux, max(uy, uz)), 0.0) - r
    n = ob.halfspaces[k]
    return cx * n[0] + cy * n[1] + cz * n[2] - n[3] - r


@njit(cache=True)
def _one(theta, m, ob, collide, margin):
    """(clearance, link, other) of one configuration; with ``collide``, stops at the first distance <= margin."""
    frames = m.joint.shape[0] + 1
    rot = np.empty((frames, 3, 3))
    pos = np.empty((frames, 3))
    _frames(theta, m, rot, pos)
    n = m.local.shape[0]
    links = m.start.shape[0] - 1
    c = np.empty((n, 3))
    for i in range(n):
        _to_world(rot, pos, m.frame[i], m.local[i, 0], m.local[i, 1], m.local[i, 2], c, i)
    bc = np.empty((links, 3))
    for link in range(links):
        _to_world(rot, pos, m.link_frame[link], m.bound[link, 0], m.bound[link, 1], m.bound[link, 2], bc, link)
    best, best_a, best_o = np.inf, -1, -1
    # the obstacles first, then the pairs: the minimum is the same, found sooner
    counts = (ob.spheres.shape[0], ob.capsules.shape[0], ob.box_pos.shape[0], ob.halfspaces.shape[0])
    for kind in (3, 2, 0, 1):  # half-spaces first: a floor under the base sets a small bound at once
        for k in range(counts[kind]):
            if kind == 0:
                owner = ob.sphere_owner[k]
            elif kind == 1:
                owner = ob.capsule_owner[k]
            elif kind == 2:
                owner = ob.box_owner[k]
            else:
                owner = ob.halfspace_owner[k]
            for a in range(links):
                bound = _obstacle(bc[a, 0], bc[a, 1], bc[a, 2], m.bound[a, 3], ob, kind, k)
                if (bound > margin) if collide else (bound >= best):
                    continue
                for i in range(m.start[a], m.start[a + 1]):
                    d = _obstacle(c[i, 0], c[i, 1], c[i, 2], m.local[i, 3], ob, kind, k)
                    if d < best:
                        best, best_a, best_o = d, a, links + owner
                        if collide and best <= margin:
                            return best, best_a, best_o
    for p in range(m.pairs.shape[0]):
        a, b = m.pairs[p, 0], m.pairs[p, 1]
        bound = _norm3(bc[a, 0] - bc[b, 0], bc[a, 1] - bc[b, 1], bc[a, 2] - bc[b, 2]) - m.bound[a, 3] - m.bound[b, 3]
        if (bound > margin) if collide else (bound >= best):
            continue
        for i in range(m.start[a], m.start[a + 1]):
            # the same test for sphere i against link b's bounding sphere
            near = _norm3(c[i, 0] - bc[b, 0], c[i, 1] - bc[b, 1], c[i, 2] - bc[b, 2]) - m.local[i, 3] - m.bound[b, 3]
            if (near > margin) if collide else (near >= best):
                continue
            for j in range(m.start[b], m.start[b + 1]):
                d = _norm3(c[i, 0] - c[j, 0], c[i, 1] - c[j, 1], c[i, 2] - c[j, 2]) - m.local[i, 3] - m.local[j, 3]
                if d < best:
                    best, best_a, best_o = d, a, b
                    if collide and best <= margin:
                        return best, best_a, best_o
    return best, best_a, best_o


@njit(cache=True, parallel=True)
def query(theta, m, ob, collide, margin, dist, link, other):
    """:func:`_one` for each row of ``theta [B, dof]`` into ``dist [B]``, ``link [B]``, ``other [B]``."""
    for b in prange(theta.shape[0]):
        d, a, o = _one(theta[b], m, ob, collide, margin)
        dist[b] = d
        link[b] = a
        other[b] = o
