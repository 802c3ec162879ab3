"""A 3-D picture of a :class:`CollisionModel`'s sphere cover over the links' meshes, and a :class:`Scene` (matplotlib).

The drawing helpers (:func:`draw_mesh`, :func:`draw_spheres`, :func:`draw_scene`, :func:`frame_box`) are shared with
:func:`torchik.viz.plot_arm`.
"""

from __future__ import annotations

import os

import numpy as np
import torch
from torch import Tensor

from torchik.collision.model import CollisionModel
from torchik.collision.scene import Scene

__all__ = ["draw_mesh", "draw_scene", "draw_spheres", "frame_box", "plot_cover"]


def plot_cover(model: CollisionModel, theta: Tensor, scene: Scene | None = None, *, urdf: str | os.PathLike | None = None,
               package_dirs=(), ax=None, title: str | None = None):
    """Draw the cover's spheres at ``theta [dof]`` over the links' collision meshes (with ``urdf``), and the scene's
    boxes, spheres, points and half-spaces (a floor as a square patch under the arm).

    Returns:
        The matplotlib figure (save it with ``fig.savefig``).

    Raises:
        ValueError: For ``theta`` of the wrong shape.
    """
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    from torchik.collision import _torch

    theta = torch.as_tensor(theta, dtype=torch.float64)
    if theta.shape != (model.robot.dof,):
        raise ValueError(f"plot_cover: theta must have shape [{model.robot.dof}], got {tuple(theta.shape)}")
    if ax is None:
        fig = plt.figure(figsize=(7, 7))
        ax = fig.add_subplot(projection="3d")
    fig = ax.figure
    rot, pos = _torch.frames(model._tensors(torch.float64, torch.device("cpu")), theta[None])
    rot, pos = rot[0].numpy(), pos[0].numpy()
    tree = None
    if urdf is not None:
        from pathlib import Path

        from torchik.collision.urdf import read_tree

        tree = read_tree(Path(urdf), tuple(Path(d) for d in package_dirs))
    colours = plt.get_cmap("tab10")
    points = []
    for k, link in enumerate(model.link_names_):
        f, rel = model.anchors_[link]
        world = np.eye(4)
        world[:3, :3], world[:3, 3] = rot[f], pos[f]
        world = world @ rel
        if tree is not None:
            for shape in tree.shapes.get(link, []):
                if shape.kind == "mesh":
                    vert = shape.vertices @ world[:3, :3].T + world[:3, 3]
                    draw_mesh(ax, vert, shape.faces, "0.5", 0.45)
                    points.append(vert)
        s = model.spheres_[link]
        centres = s[:, :3] @ world[:3, :3].T + world[:3, 3]
        draw_spheres(ax, centres, s[:, 3], colours(k % 10))
        points.append(centres)
    if scene is not None:
        draw_scene(ax, scene)
    frame_box(ax, np.vstack(points))
    ax.set_title(title or f"{model.robot.name}: {sum(len(s) for s in model.spheres_.values())} spheres, "
                 f"budget {model.budget * 100:g} cm")
    return fig


def _unit_sphere(n: int = 13) -> np.ndarray:
    u, v = np.meshgrid(np.linspace(0, 2 * np.pi, n), np.linspace(0, np.pi, (n + 1) // 2))
    return np.stack([np.cos(u) * np.sin(v), np.sin(u) * np.sin(v), np.cos(v)], -1)


def draw_mesh(ax, vertices: np.ndarray, faces: np.ndarray, colour, alpha: float = 1.0) -> None:
    """Draw the triangles ``vertices [V, 3]``, ``faces [F, 3]`` on a 3-D axes."""
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    ax.add_collection3d(Poly3DCollection(vertices[faces], facecolor=colour, edgecolor="none", alpha=alpha))


def draw_spheres(ax, centres: np.ndarray, radii: np.ndarray, colour, alpha: float = 0.5) -> None:
    """Draw spheres (``centres [N, 3]``, ``radii [N]``) as wireframes on a 3-D axes."""
    unit = _unit_sphere()
    for c, r in zip(centres, radii):
        x = c + r * unit
        ax.plot_wireframe(x[..., 0], x[..., 1], x[..., 2], color=colour, linewidth=0.4, alpha=alpha)


def frame_box(ax, points: np.ndarray, *, pad: float = 0.1, floor: float = -0.1) -> None:
    """Fit a 3-D axes' equal-aspect cube around ``points [N, 3]`` (``pad`` m beyond them, not below ``floor``),
    labelled in metres."""
    low, high = points.min(0), points.max(0)
    centre, half = (low + high) / 2, (high - low).max() / 2 + pad
    ax.set_xlim(centre[0] - half, centre[0] + half)
    ax.set_ylim(centre[1] - half, centre[1] + half)
    ax.set_zlim(max(centre[2] - half, floor), centre[2] + half)
    ax.set_box_aspect((1, 1, 1))
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")


def draw_scene(ax, scene: Scene) -> None:
    """Draw a :class:`Scene` on a 3-D axes: boxes, spheres and capsules (red), point clouds (dots), and each floor or
    ceiling half-space as a square patch under the arm."""
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection as poly

    unit = _unit_sphere()
    signs = np.array([[i, j, k] for i in (-1, 1) for j in (-1, 1) for k in (-1, 1)], dtype=np.float64)
    faces = [[0, 1, 3, 2], [4, 5, 7, 6], [0, 1, 5, 4], [2, 3, 7, 6], [0, 2, 6, 4], [1, 3, 7, 5]]
    rot, pos, half = (scene.box_rot.detach().cpu().double().numpy(), scene.box_pos.detach().cpu().double().numpy(),
                      scene.box_half.detach().cpu().double().numpy())
    for r, p, h in zip(rot, pos, half):
        corners = (signs * h) @ r.T + p
        ax.add_collection3d(poly([corners[f] for f in faces], facecolor="tab:red", edgecolor="darkred", alpha=0.3))
    spheres = scene.spheres.detach().cpu().double().numpy()
    if len(spheres) > 50:  # a point cloud: dots
        ax.scatter(spheres[:, 0], spheres[:, 1], spheres[:, 2], s=2, color="tab:red")
    else:
        for c in spheres:
            x = c[:3] + c[3] * unit
            ax.plot_surface(x[..., 0], x[..., 1], x[..., 2], color="tab:red", alpha=0.3)
    for c in scene.capsules.detach().cpu().double().numpy():
        a, b, r = c[:3], c[3:6], c[6]
        for t in np.linspace(0.0, 1.0, 5):  # spheres along the segment: the capsule's outline
            x = a + t * (b - a) + r * unit
            ax.plot_surface(x[..., 0], x[..., 1], x[..., 2], color="tab:red", alpha=0.15)
    for h in scene.halfspaces.detach().cpu().double().numpy():
        n, d = h[:3], h[3]
        if abs(n[2]) > 0.9:  # a floor or a ceiling (the plane n·x = d): a square under the arm
            e = 0.8
            xy = np.array([[-e, -e], [e, -e], [e, e], [-e, e]])
            z = (d - n[0] * xy[:, 0] - n[1] * xy[:, 1]) / n[2]
            ax.add_collection3d(poly([np.column_stack((xy, z))], facecolor="tan", alpha=0.3))
