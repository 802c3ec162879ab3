"""Collision checking from a URDF's own collision geometry: sphere covers, self-collision pairs and a scene.

:class:`CollisionModel` covers each link's ``<collision>`` geometry (meshes, boxes, cylinders, spheres, capsules)
by spheres that contain it, chooses the link pairs to check (:mod:`torchik.collision.pairs`), and answers batched
queries over ``theta [..., dof]``: :meth:`~CollisionModel.distance`, :meth:`~CollisionModel.in_collision` and
:meth:`~CollisionModel.closest`, against itself and a :class:`Scene` of obstacles in the base frame.

The cover (:mod:`torchik.collision.cover`), for a budget δ (``budget``, 1 cm by default):

1. A mesh is subdivided (each triangle split into coplanar smaller ones, the surface unchanged) until every edge
   is below δ. A box is its 12 triangles; a cylinder a 48-sided prism that circumscribes it.
2. Candidate centres are the centres of the voxels (δ apart) inside the closed surface and not crossed by it, each
   with its exact depth D (distance to the nearest triangle). The ball of radius D about a candidate lies inside
   the geometry; so do the balls of radius 0 on the surface's points. The distance from a point to the union of
   these balls bounds its distance to the geometry from above, and a sphere's inflation is measured as the
   largest such distance over sample points of its surface (a Fibonacci lattice).
3. Each candidate gets the largest radius of the ladder D + (1, 1.5, 2, 3, 5) δ whose inflation, measured on 32
   directions, stays within 0.8 δ; D + δ always qualifies (the sphere lies within δ of the ball of radius D).
4. Greedy set cover: the candidate holding the most not yet covered small triangles is chosen, until no candidate
   holds another. A triangle is held when its three vertices are inside the sphere: a sphere is convex, so the
   whole triangle is, and the cover contains every vertex and every surface point exactly (not on samples).
5. Thin parts no interior sphere holds (thinner than about 2δ) get spheres of radius δ on their vertices, chosen the
   same greedy way (a sphere on one vertex of a small triangle holds it, its edges being below δ).
6. Each chosen sphere shrinks to the farthest vertex of the triangles it was chosen for (plus 1e-9 m); its
   inflation is measured again on 256 directions, and a sphere found over δ falls back to its radius D + δ and
   the cover is redone, until every sphere keeps the budget.

The reported inflation of a link (``inflation_``) is the largest of its spheres' (at most ``r - D``, the bound of
step 3): the largest distance from the cover's surface to the geometry, estimated on the sample points. A sphere
is exact (inflation 0); a capsule gets spheres of radius r + δ/2 along its segment, close enough to cover its side.
Containment (hence the soundness of the queries) does not depend on the estimate; tightness does.

Clearance (the specification that both backends implement): the spheres of link l are fixed in the frame of
the chain link it moves with (the robot's own chain, :meth:`~torchik.robots.Robot.serial_chain_arrays`) and the
clearance is the least signed distance over (a) the sphere pairs of the checked link pairs,
``|c_i - c_j| - r_i - r_j``, and (b) every sphere against every obstacle: a sphere or a point ``|c - s| - r - r_s``,
a capsule ``dist(c, segment) - r - r_s``, a box its signed distance function at c minus r, a half-space
``n·c - d - r``. Because the covers contain the geometry, a positive clearance never exceeds the true clearance.
The compiled backend (numba, float64 CPU) skips the link pairs whose bounding spheres cannot hold the minimum;
the torch backend (CPU or CUDA, autograd) evaluates every term.
"""

from torchik.collision.model import BACKENDS, Closest, CollisionModel
from torchik.collision.scene import Scene

__all__ = ["BACKENDS", "Closest", "CollisionModel", "Scene"]
