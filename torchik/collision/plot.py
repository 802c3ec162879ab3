"""A 3-D picture of a :class:`CollisionModel`'s sphere cover over the links' meshes, and a :class:`Scene` (matplotlib)."""

from __future__ import annotations

import os

import numpy as np
import torch
from torch import Tensor

from torchik.collision.model import CollisionModel
from torchik.collision.scene import Scene

__all__ = ["plot_cover"]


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
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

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
    u, v = np.meshgrid(np.linspace(0, 2 * np.pi, 13), np.linspace(0, np.pi, 7))
    unit = np.stack([np.cos(u) * np.sin(v), np.sin(u) * np.sin(v), np.cos(v)], -1)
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
                    ax.add_collection3d(Poly3DCollection(vert[shape.faces], facecolor="0.5", edgecolor="none",
                                                         alpha=0.45))
                    points.append(vert)
        s = model.spheres_[link]
        centres = s[:, :3] @ world[:3, :3].T + world[:3, 3]
        for c, r in zip(centres, s[:, 3]):
            x = c + r * unit
            ax.plot_wireframe(x[..., 0], x[..., 1], x[..., 2], color=colours(k % 10), linewidth=0.4, alpha=0.5)
        points.append(centres)
    if scene is not None:
        _draw_scene(ax, scene, Poly3DCollection, unit)
    allp = np.vstack(points)
    centre, half = allp.mean(0), (allp.max(0) - allp.min(0)).max() / 2 + 0.1
    ax.set_xlim(centre[0] - half, centre[0] + half)
    ax.set_ylim(centre[1] - half, centre[1] + half)
    ax.set_zlim(max(centre[2] - half, -0.1), centre[2] + half)
    ax.set_box_aspect((1, 1, 1))
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")
    ax.set_title(title or f"{model.robot.name}: {sum(len(s) for s in model.spheres_.values())} spheres, "
                 f"budget {model.budget * 100:g} cm")
    return fig


def _draw_scene(ax, scene: Scene, poly, unit: np.ndarray) -> None:
    signs = np.array([[i, j, k] for i in (-1, 1) for j in (-1, 1) for k in (-1, 1)], dtype=np.float64)
    faces = [[0, 1, 3, 2], [4, 5, 7, 6], [0, 1, 5, 4], [2, 3, 7, 6], [0, 2, 6, 4], [1, 3, 7, 5]]
    rot, pos, half = (scene.box_rot.detach().cpu().numpy(), scene.box_pos.detach().cpu().numpy(),
                      scene.box_half.detach().cpu().numpy())
    for r, p, h in zip(rot, pos, half):
        corners = (signs * h) @ r.T + p
        ax.add_collection3d(poly([corners[f] for f in faces], facecolor="tab:red", edgecolor="darkred", alpha=0.3))
    spheres = scene.spheres.detach().cpu().numpy()
    if len(spheres) > 50:  # a point cloud: dots
        ax.scatter(spheres[:, 0], spheres[:, 1], spheres[:, 2], s=2, color="tab:red")
    else:
        for c in spheres:
            x = c[:3] + c[3] * unit
            ax.plot_surface(x[..., 0], x[..., 1], x[..., 2], color="tab:red", alpha=0.3)
    for h in scene.halfspaces.detach().cpu().numpy():
        n, d = h[:3], h[3]
        if abs(n[2]) > 0.9:  # a floor or a ceiling (the plane n·x = d): a square under the arm
            e = 0.8
            xy = np.array([[-e, -e], [e, -e], [e, e], [-e, e]])
            z = (d - n[0] * xy[:, 0] - n[1] * xy[:, 1]) / n[2]
            ax.add_collection3d(poly([np.column_stack((xy, z))], facecolor="tan", alpha=0.3))
