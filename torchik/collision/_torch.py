"""The torch backend of the collision queries (CPU or CUDA, float32 or float64, differentiable in ``theta``).

Implements the specification of :mod:`torchik.collision` term by term: the link frames of the chain, the world
spheres, then every signed distance the clearance is the minimum of (sphere pairs of the allowed link pairs,
sphere-obstacle pairs). Unchecked: :class:`~torchik.collision.CollisionModel` validates at its edge.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from torchik.geometry import rotation_exp

__all__ = ["Arrays", "distances", "frames", "norm", "world_spheres"]


@dataclass(frozen=True)
class Arrays:
    """The model's constants in one dtype and on one device.

    Shape:
        - origins: ``[S, 4, 4]``; joint: S ints (-1: fixed); axis: ``[dof, 3]``; prismatic: dof bools
        - local: ``[N, 4]`` sphere centres in their frame and radii; frame: ``[N]``; link: ``[N]``
        - pair_i, pair_j: ``[Q]`` the sphere pairs of the allowed link pairs
    """

    origins: Tensor
    joint: tuple[int, ...]
    axis: Tensor
    prismatic: tuple[bool, ...]
    local: Tensor
    frame: Tensor
    link: Tensor
    pair_i: Tensor
    pair_j: Tensor


def norm(x: Tensor) -> Tensor:
    """Euclidean norm over the last dimension whose gradient stays finite at 0 (the value exceeds |x| by at most
    sqrt(tiny), ~1e-154 m in float64)."""
    return (x * x).sum(-1).clamp_min(torch.finfo(x.dtype).tiny).sqrt()


def frames(a: Arrays, theta: Tensor) -> tuple[Tensor, Tensor]:
    """Rotation ``[B, F, 3, 3]`` and origin ``[B, F, 3]`` of every frame of the chain (frame 0: the base, frame
    s + 1: after step s) for ``theta [B, dof]``: step s multiplies by its origin, then by its joint's motion."""
    n = theta.shape[0]
    rot = torch.eye(3, dtype=theta.dtype, device=theta.device).expand(n, 3, 3)
    pos = theta.new_zeros(n, 3)
    motion = rotation_exp(theta[..., None] * a.axis)  # [B, dof, 3, 3], used by the revolute joints
    rots, poss = [rot], [pos]
    for s, j in enumerate(a.joint):
        o = a.origins[s]
        pos = pos + rot @ o[:3, 3]
        rot = rot @ o[:3, :3]
        if j >= 0:
            if a.prismatic[j]:
                pos = pos + (rot @ a.axis[j]) * theta[:, j, None]
            else:
                rot = rot @ motion[:, j]
        rots.append(rot)
        poss.append(pos)
    return torch.stack(rots, 1), torch.stack(poss, 1)


def world_spheres(a: Arrays, theta: Tensor) -> Tensor:
    """World centres ``[B, N, 3]`` of the spheres for ``theta [B, dof]``."""
    rot, pos = frames(a, theta)
    r, p = rot[:, a.frame], pos[:, a.frame]
    return (r @ a.local[:, :3, None])[..., 0] + p


def _segment_distance(c: Tensor, seg: Tensor) -> Tensor:
    """Distance from centres ``[B, N, 3]`` to segments ``seg [C, 6]`` (a, b), ``[B, N, C]``."""
    a, b = seg[:, :3], seg[:, 3:6]
    ab = b - a
    length2 = (ab * ab).sum(-1)
    rel = c[:, :, None] - a
    t = ((rel * ab).sum(-1) / length2.clamp_min(torch.finfo(c.dtype).tiny)).clamp(0, 1)
    return norm(rel - t[..., None] * ab)


def distances(a: Arrays, scene, c: Tensor, links: int) -> tuple[Tensor, Tensor, Tensor]:
    """Every signed distance the clearance is the minimum of, for world centres ``c [B, N, 3]``.

    Returns:
        ``(d [B, X], link [X], other [X])``: column x is the distance between a sphere of link ``link[x]`` and
        either link ``other[x]`` (``other < links``) or the scene's entry ``other[x] - links``. The self pairs come
        first, then spheres (and points), capsules, boxes and half-spaces.
    """
    r = a.local[:, 3]
    parts = [norm(c[:, a.pair_i] - c[:, a.pair_j]) - r[a.pair_i] - r[a.pair_j]]
    link = [a.link[a.pair_i]]
    other = [a.link[a.pair_j]]
    if scene is not None:
        n = c.shape[1]
        obstacles = []
        if len(scene.spheres):
            d = norm(c[:, :, None] - scene.spheres[:, :3]) - scene.spheres[:, 3]
            obstacles.append((d, scene.sphere_owner))
        if len(scene.capsules):
            obstacles.append((_segment_distance(c, scene.capsules) - scene.capsules[:, 6], scene.capsule_owner))
        if len(scene.box_pos):
            local = ((c[:, :, None] - scene.box_pos)[..., None, :] * scene.box_rot.transpose(-1, -2)).sum(-1)
            u = local.abs() - scene.box_half
            d = norm(u.clamp_min(0)) + u.amax(-1).clamp_max(0)
            obstacles.append((d, scene.box_owner))
        if len(scene.halfspaces):
            d = c @ scene.halfspaces[:, :3].T - scene.halfspaces[:, 3]
            obstacles.append((d, scene.halfspace_owner))
        for d, owner in obstacles:
            parts.append((d - r[:, None]).flatten(1))
            link.append(a.link[:, None].expand(n, owner.shape[0]).flatten())
            other.append(owner.expand(n, owner.shape[0]).flatten() + links)
    return torch.cat(parts, 1), torch.cat(link), torch.cat(other)
