"""Sphere covers of collision shapes: every surface point inside, the outward inflation measured.

See :mod:`torchik.collision` for the algorithm. Plain NumPy (float64), deterministic: no random choices.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from torchik.collision.urdf import Shape

__all__ = ["Cover", "cover_shapes", "point_triangle_distance", "sphere_directions"]

_LADDER = (1.5, 2.0, 3.0, 5.0)
"""Radii tried for an interior candidate of depth D, in budgets above D (the largest that keeps the budget wins)."""

_ACCEPT = 0.8
"""While fitting, a radius is accepted when its coarsely measured inflation is at most this share of the budget."""

_LADDER_SAMPLES = 32
"""Sample directions on which a candidate's inflation is measured while fitting."""

_REPORT_SAMPLES = 256
"""Sample directions on which the chosen spheres' inflation is measured for ``inflation_``."""

_NEIGHBOURS = 16
"""Balls of the volume (nearest centres) a sample point's distance is measured to."""

_SLACK = 1e-9
"""Metres added to every radius, far above the rounding of the subdivision and of the distances (~1e-16 m)."""


@dataclass(frozen=True)
class Cover:
    """A link's cover: ``spheres [K, 4]`` (centre x, y, z and radius, link frame) and its estimated inflation (m)."""

    spheres: np.ndarray
    inflation: float


def sphere_directions(n: int) -> np.ndarray:
    """``n`` unit vectors spread evenly over the sphere (Fibonacci lattice), ``[n, 3]``."""
    k = np.arange(n) + 0.5
    z = 1.0 - 2.0 * k / n
    phi = k * math.pi * (3.0 - math.sqrt(5.0))
    r = np.sqrt(1.0 - z * z)
    return np.stack((r * np.cos(phi), r * np.sin(phi), z), axis=1)


def point_triangle_distance(p: np.ndarray, tri: np.ndarray) -> np.ndarray:
    """Distance of each point to each triangle: to its closest point q (Ericson, *Real-Time Collision Detection*,
    5.1.5, by Voronoi regions).

    Shape:
        - p: ``[Q, 3]``; tri: ``[T, 3, 3]``
        - output: ``[Q, T]``
    """
    a, b, c = tri[None, :, 0], tri[None, :, 1], tri[None, :, 2]
    x = p[:, None, :]
    ab, ac, ap = b - a, c - a, x - a
    d1, d2 = (ab * ap).sum(-1), (ac * ap).sum(-1)
    bp = x - b
    d3, d4 = (ab * bp).sum(-1), (ac * bp).sum(-1)
    cp = x - c
    d5, d6 = (ab * cp).sum(-1), (ac * cp).sum(-1)
    va, vb, vc = d3 * d6 - d5 * d4, d5 * d2 - d1 * d6, d1 * d4 - d3 * d2
    with np.errstate(divide="ignore", invalid="ignore"):
        denom = va + vb + vc
        v = np.where(denom != 0, vb / denom, 0.0)
        w = np.where(denom != 0, vc / denom, 0.0)
        q = a + ab * v[..., None] + ac * w[..., None]  # interior
        t_ab = np.clip(d1 / (d1 - d3), 0, 1)
        t_ac = np.clip(d2 / (d2 - d6), 0, 1)
        t_bc = np.clip((d4 - d3) / ((d4 - d3) + (d5 - d6)), 0, 1)
    edge_ab = (vc <= 0) & (d1 >= 0) & (d3 <= 0)
    edge_ac = (vb <= 0) & (d2 >= 0) & (d6 <= 0)
    edge_bc = (va <= 0) & ((d4 - d3) >= 0) & ((d5 - d6) >= 0)
    q = np.where(edge_bc[..., None], b + (c - b) * np.nan_to_num(t_bc)[..., None], q)
    q = np.where(edge_ac[..., None], a + ac * np.nan_to_num(t_ac)[..., None], q)
    q = np.where(edge_ab[..., None], a + ab * np.nan_to_num(t_ab)[..., None], q)
    q = np.where(((d6 >= 0) & (d5 <= d6))[..., None], c, q)
    q = np.where(((d3 >= 0) & (d4 <= d3))[..., None], b, q)
    q = np.where(((d1 <= 0) & (d2 <= 0))[..., None], a, q)
    diff = x - q
    return np.sqrt((diff * diff).sum(-1))


def _interior(vertices: np.ndarray, faces: np.ndarray, pitch: float) -> np.ndarray:
    """Centres of the voxels (``pitch`` apart) inside the closed surface and not crossed by it."""
    import trimesh

    grid = trimesh.voxel.creation.voxelize(trimesh.Trimesh(vertices, faces, process=False), pitch=pitch)
    surface = grid.matrix.copy()
    inner = np.argwhere(grid.fill().matrix & ~surface)
    return grid.indices_to_points(inner) if len(inner) else np.empty((0, 3))


def _depth(points: np.ndarray, tri: np.ndarray) -> np.ndarray:
    """Exact distance from each point to the nearest triangle, ``[Q]``."""
    out = np.empty(len(points))
    step = max(1, 200_000 // max(len(tri), 1))
    for s in range(0, len(points), step):
        out[s:s + step] = point_triangle_distance(points[s:s + step], tri).min(1)
    return out


def _reach(centres: np.ndarray, radii: np.ndarray, tri: np.ndarray, todo: np.ndarray):
    """The (sphere, triangle) pairs of spheres ``(centres, radii)`` and triangles ``todo`` whose centroid is within
    the radius, with the triangle's farthest vertex from the centre: ``(rows, cols, far)``."""
    import itertools

    from scipy.spatial import cKDTree

    if len(centres) == 0 or len(todo) == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0)
    hits = cKDTree(tri[todo].mean(1)).query_ball_point(centres, radii)
    rows = np.repeat(np.arange(len(centres)), [len(h) for h in hits])
    cols = todo[np.fromiter(itertools.chain.from_iterable(hits), dtype=np.int64, count=len(rows))]
    far = np.linalg.norm(tri[cols] - centres[rows, None], axis=-1).max(1)
    return rows, cols, far


def _greedy(reach, radii: np.ndarray, count: int) -> list[tuple[int, np.ndarray]]:
    """Greedy set cover of triangles by spheres of ``radii`` over the pairs ``reach`` (:func:`_reach`, computed
    for radii at least these): a triangle is covered by a sphere that holds its three vertices (hence the whole
    triangle, a sphere being convex). Returns the chosen spheres, each with the triangles it was chosen for;
    triangles no sphere holds stay uncovered."""
    import heapq

    from scipy import sparse

    rows, cols, far = reach
    inside = far <= radii[rows]
    covers = sparse.csr_matrix((np.ones(int(inside.sum())), (rows[inside], cols[inside])), shape=(len(radii), count))
    indptr, indices = covers.indptr, covers.indices
    left = np.zeros(count, dtype=bool)
    left[indices] = True
    # Lazy greedy: a sphere's gain only shrinks as others are chosen, so a stale heap top is re-counted first.
    heap = [(-(indptr[k + 1] - indptr[k]), k) for k in range(len(radii)) if indptr[k + 1] > indptr[k]]
    heapq.heapify(heap)
    chosen = []
    while heap and left.any():
        _, k = heapq.heappop(heap)
        own = indices[indptr[k]:indptr[k + 1]]
        got = own[left[own]]
        if len(got) == 0:
            continue
        if heap and len(got) < -heap[0][0]:
            heapq.heappush(heap, (-len(got), k))
            continue
        left[got] = False
        chosen.append((k, got))
    return chosen


def _uncovered(count: int, chosen: list) -> np.ndarray:
    covered = np.zeros(count, dtype=bool)
    for entry in chosen:
        covered[entry[1]] = True
    return np.flatnonzero(~covered)


class _Volume:
    """The geometry's volume from inside: balls that it contains (interior points at their exact depth, and the
    surface's own points at depth 0). The distance from a point to their union bounds its distance to the geometry
    from above, so an inflation measured against them is never less than the true one."""

    def __init__(self, centres: np.ndarray, depth: np.ndarray) -> None:
        from scipy.spatial import cKDTree

        self.centres, self.depth = centres, depth
        self.tree = cKDTree(centres)

    def inflation(self, centres: np.ndarray, radii: np.ndarray, dirs: np.ndarray, own: np.ndarray) -> np.ndarray:
        """Largest distance from the sample points ``centre + r * dirs`` of each sphere to the balls, ``[K]``; each
        sphere's own centre is one of the balls, of depth ``own [K]`` (so the result is at most ``r - own``)."""
        points = (centres[:, None] + radii[:, None, None] * dirs).reshape(-1, 3)
        k = min(_NEIGHBOURS, len(self.centres))
        _, idx = self.tree.query(points, k=k)
        idx = idx.reshape(len(points), k)
        gap = np.linalg.norm(points[:, None] - self.centres[idx], axis=-1) - self.depth[idx]
        worst = np.maximum(gap.min(1), 0.0).reshape(len(centres), len(dirs)).max(1)
        return np.minimum(worst, radii - own)


def _choose(inner: np.ndarray, radii: np.ndarray, depth: np.ndarray, tri: np.ndarray, budget: float, reach):
    """The greedy cover of the small triangles: ``(spheres [K, 4], source [K], own [K])``, ``source`` the interior
    candidate of each sphere (-1 for one on the surface) and ``own`` the depth of its centre."""
    picked = _greedy(reach, radii, len(tri))
    chosen = [(inner[k], owned, k, depth[k]) for k, owned in picked]
    # Thin parts no interior sphere holds: spheres of radius budget on their vertices (a triangle's edges are
    # shorter than the budget, so the sphere on one of its vertices holds it).
    left = _uncovered(len(tri), chosen)
    if len(left):
        corners = np.unique(tri[left].reshape(-1, 3), axis=0)
        small = np.full(len(corners), budget - 2 * _SLACK)
        chosen += [(corners[k], owned, -1, 0.0)
                   for k, owned in _greedy(_reach(corners, small, tri, left), small, len(tri))]
    # Rounding can leave a triangle whose edge is the budget to the last bit: its own sphere, about its centroid.
    chosen += [(tri[t].mean(0), np.array([t]), -1, 0.0) for t in _uncovered(len(tri), chosen)]
    spheres = np.empty((len(chosen), 4))
    for i, (centre, owned, _, _) in enumerate(chosen):  # shrink each sphere to the triangles it was chosen for
        spheres[i, :3] = centre
        spheres[i, 3] = np.linalg.norm(tri[owned].reshape(-1, 3) - centre, axis=1).max() + _SLACK
    return spheres, np.array([c[2] for c in chosen], dtype=np.int64), np.array([c[3] for c in chosen])


def _cover_mesh(shape: Shape, budget: float) -> Cover:
    import trimesh

    exact = shape.vertices[shape.faces]
    v, f = trimesh.remesh.subdivide_to_size(shape.vertices, shape.faces, max_edge=0.99 * budget, max_iter=30)
    tri = v[f]
    inner = _interior(shape.vertices, shape.faces, budget)
    depth = _depth(inner, exact)
    inner, depth = inner[depth > 0], depth[depth > 0]
    volume = _Volume(np.vstack((inner, v)), np.concatenate((depth, np.zeros(len(v)))))
    # Each interior candidate takes the largest radius of the ladder whose inflation, measured on sample points
    # against the volume's balls, stays within the budget (D + budget always does: the ball of radius D is inside).
    safe = depth + budget - 2 * _SLACK
    radii = safe.copy()
    dirs = sphere_directions(_LADDER_SAMPLES)
    alive = np.arange(len(inner))
    for step in _LADDER:  # a candidate that fails one rung is not tried on the next, larger ones
        bigger = depth[alive] + step * budget
        ok = volume.inflation(inner[alive], bigger, dirs, depth[alive]) <= _ACCEPT * budget
        radii[alive[ok]] = bigger[ok]
        alive = alive[ok]
    report = sphere_directions(_REPORT_SAMPLES)
    reach = _reach(inner, radii, tri, np.arange(len(tri)))
    while True:
        spheres, source, own = _choose(inner, radii, depth, tri, budget, reach)
        inflation = volume.inflation(spheres[:, :3], spheres[:, 3], report, own)
        # a sphere the finer measure finds over the budget falls back to its safe radius, and the cover is redone
        bad = source[(inflation > budget) & (source >= 0)]
        if len(bad) == 0 or np.array_equal(radii[bad], safe[bad]):
            break
        radii[bad] = safe[bad]
    return Cover(spheres, float(inflation.max()))


def _cover_capsule(shape: Shape, budget: float) -> Cover:
    """Spheres of radius ``r + δ`` on the segment, spaced so that neighbours' overlap covers the capsule's side."""
    length = float(np.linalg.norm(shape.b - shape.a))
    delta = budget / 2
    big = shape.radius + delta
    half_gap = math.sqrt(big * big - shape.radius * shape.radius)
    count = 1 if length == 0 else max(2, math.ceil(length / (2 * half_gap)) + 1)
    t = np.linspace(0.0, 1.0, count)[:, None]
    return Cover(np.hstack((shape.a + t * (shape.b - shape.a), np.full((count, 1), big + _SLACK))), delta)


def cover_shapes(shapes: tuple[Shape, ...], budget: float) -> Cover:
    """The union of each shape's cover; its inflation is the largest of theirs (a point of the union's boundary
    lies on one shape's cover boundary, no farther from the union of shapes than from that shape)."""
    parts = []
    for shape in shapes:
        if shape.kind == "sphere":
            parts.append(Cover(np.append(shape.a, shape.radius + _SLACK)[None], 0.0))
        elif shape.kind == "capsule":
            parts.append(_cover_capsule(shape, budget))
        else:
            parts.append(_cover_mesh(shape, budget))
    return Cover(np.vstack([p.spheres for p in parts]), max(p.inflation for p in parts))
