"""``plot_arm``: a static matplotlib 3-D figure of an arm at one configuration, for papers and the docs."""

from __future__ import annotations

import os

import numpy as np
import torch
from torch import Tensor

from torchik.collision import CollisionModel, Scene
from torchik.collision.plot import draw_mesh, draw_scene, draw_spheres, frame_box
from torchik.robots import Robot
from torchik.viz.geometry import ArmGeometry, chain_frames, read_arm, world_parts

__all__ = ["plot_arm"]


def plot_arm(robot: Robot, theta: Tensor, *, ax=None, cover: bool | CollisionModel = False, scene: Scene | None = None,
             arm: ArmGeometry | None = None, urdf: str | os.PathLike | None = None, package_dirs=(),
             frames: bool = True, colour=None, alpha: float = 0.85, title: str | None = None):
    """Draw the arm at ``theta``: its link frames (x red, y green, z blue) joined by the chain, its shapes (visual
    meshes, collision meshes or capsules, as :func:`~torchik.viz.geometry.read_arm` finds them), the sphere cover
    and a scene.

    Draw several configurations on one axes by passing the ``ax`` a first call returned (``fig.axes[0]``), a
    ``colour`` and a lower ``alpha`` for the others.

    Args:
        robot: The robot.
        theta: Joint values ``[dof]``.
        ax: A 3-D matplotlib axes to draw on (default: a new figure).
        cover: True for the spheres of a :class:`~torchik.collision.CollisionModel` built from the robot's URDF
            (``urdf``, ``package_dirs``), or such a model.
        scene: Obstacles to draw.
        arm: The arm's shapes, read once for several figures (default: read from ``urdf``).
        urdf: The URDF to read the shapes from (default: the robot's own).
        package_dirs: Folders for ``package://`` mesh paths.
        frames: Whether to draw the link frames.
        colour: One matplotlib colour for every shape (default: each part's own).
        alpha: Opacity of the shapes.
        title: The axes' title (default: the robot's name).

    Returns:
        The matplotlib figure (save it with ``fig.savefig``).

    Raises:
        TypeError: If ``robot`` is not a :class:`~torchik.robots.Robot` or ``cover`` neither a bool nor a model.
        ValueError: For ``theta`` of the wrong shape or not finite, or a ``cover=True`` whose URDF has no collision
            geometry.
    """
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    if not isinstance(robot, Robot):
        raise TypeError(f"plot_arm: robot must be a torchik.robots.Robot, got {type(robot).__name__}")
    theta = torch.as_tensor(theta, dtype=torch.float64)
    if theta.shape != (robot.dof,):
        raise ValueError(f"plot_arm: theta must have shape [{robot.dof}], got {tuple(theta.shape)}")
    if not isinstance(cover, (bool, CollisionModel)):
        raise TypeError(f"plot_arm: cover must be a bool or a CollisionModel, got {type(cover).__name__}")
    if cover is True:
        cover = CollisionModel.from_urdf(robot.geometric, urdf or robot.urdf_path, package_dirs=package_dirs)
    if arm is None:
        arm = read_arm(robot, urdf, package_dirs=package_dirs)
    fresh = ax is None
    if fresh:
        fig = plt.figure(figsize=(6, 6))
        ax = fig.add_subplot(projection="3d")
    pose = chain_frames(robot, theta)
    points = [pose[:, :3, 3]]
    for part, vertices in world_parts(arm, pose):
        draw_mesh(ax, vertices, part.faces, colour or np.array(part.colour) / 255, alpha)
        points.append(vertices)
    if frames:
        origin = pose[:, :3, 3]
        ax.plot(origin[:, 0], origin[:, 1], origin[:, 2], color="0.2", linewidth=1.0, marker="o", markersize=2)
        length = max(0.02, robot.reach / 15)
        for f in pose:
            for axis, c in zip(range(3), ("tab:red", "tab:green", "tab:blue")):
                tip = f[:3, 3] + length * f[:3, axis]
                ax.plot(*zip(f[:3, 3], tip), color=c, linewidth=1.2)
    if isinstance(cover, CollisionModel):
        cmap = plt.get_cmap("tab10")
        for k, link in enumerate(cover.link_names_):
            f, rel = cover.anchors_[link]
            world = pose[f] @ rel
            s = cover.spheres_[link]
            draw_spheres(ax, s[:, :3] @ world[:3, :3].T + world[:3, 3], s[:, 3], cmap(k % 10), alpha=0.35)
    if scene is not None:
        draw_scene(ax, scene)
    if fresh:
        frame_box(ax, np.vstack(points))
    else:  # the cube that holds what the axes showed and this arm
        corners = np.array(np.meshgrid(ax.get_xlim(), ax.get_ylim(), ax.get_zlim())).reshape(3, -1).T
        frame_box(ax, np.vstack([corners, *points]), pad=0.0, floor=-np.inf)
    ax.set_title(title if title is not None else robot.name)
    return ax.figure
