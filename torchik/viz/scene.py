"""What the page receives, as plain records: every mesh, sphere, box, line and point of a view, with its scene-tree
name, pose and colour. Pure functions of the arm, the frames, a :class:`~torchik.collision.Scene` and a
:class:`~torchik.collision.CollisionModel`; :class:`~torchik.viz.Viewer` hands each :class:`Node` to viser as it is.

Scene-tree names follow viser's ``/parent/child`` convention: an arm under ``prefix`` has one frame node per chain
frame (``prefix/f0``, ``prefix/f1``, ...) and its parts below them (``prefix/f3/panda_link2_0``), so moving the arm
moves only the frame nodes (:func:`frame_updates`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from torchik.viz.geometry import ArmGeometry, rotation_z_to

__all__ = ["FREE", "HIT", "JUMP", "Node", "arm_nodes", "cover_nodes", "error_nodes", "frame_updates", "path_nodes",
           "scene_nodes", "wxyz"]

FREE = (60, 180, 90)
"""Colour of a branch or path step that is free (clearance above the margin)."""
HIT = (220, 50, 50)
"""Colour of a branch or path step in collision, and of the obstacles."""
JUMP = (240, 160, 0)
"""Colour of a path step where :meth:`~torchik.ik.PoseIK.solve_path` jumped to another branch."""
_PATH = (40, 110, 230)
_LINKS = [(31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189), (140, 86, 75),
          (227, 119, 194), (127, 127, 127), (188, 189, 34), (23, 190, 207)]


@dataclass(frozen=True, eq=False)
class Node:
    """One object of the page.

    Attributes:
        name: Its scene-tree name (``/arm/f2/link3_0``).
        kind: ``"frame"`` (a coordinate frame, parent of the parts), ``"mesh"`` (``vertices``, ``faces``),
            ``"sphere"`` (``radius``), ``"box"`` (``size``), ``"points"`` (``points``, ``radius``: the dot size) or
            ``"segments"`` (``points [N, 2, 3]`` and ``colours [N, 2, 3]``).
        position: ``[3]`` in its parent's frame (m).
        wxyz: ``[4]`` its orientation in its parent's frame, a unit quaternion, scalar first.
        colour: RGB, 0-255 (per point for ``"points"``: ``colours``).
        opacity: 1 opaque, 0 invisible.
        visible: Whether it is shown at first (the cover's spheres wait for their toggle).
    """

    name: str
    kind: str
    position: np.ndarray
    wxyz: np.ndarray
    colour: tuple[int, int, int] = (200, 200, 200)
    opacity: float = 1.0
    vertices: np.ndarray | None = None
    faces: np.ndarray | None = None
    radius: float = 0.0
    size: np.ndarray | None = None
    points: np.ndarray | None = None
    colours: np.ndarray | None = None
    visible: bool = True


def wxyz(rot: np.ndarray) -> np.ndarray:
    """The unit quaternion ``[..., 4]`` (w, x, y, z; w >= 0) of rotations ``[..., 3, 3]``."""
    q = Rotation.from_matrix(np.asarray(rot, dtype=np.float64).reshape(-1, 3, 3)).as_quat()  # x, y, z, w
    q = np.concatenate((q[:, 3:], q[:, :3]), 1)
    q *= np.where(q[:, :1] < 0, -1.0, 1.0)
    return q.reshape(*np.shape(rot)[:-2], 4)


_ORIGIN, _IDENTITY = np.zeros(3), np.array([1.0, 0.0, 0.0, 0.0])


def frame_updates(prefix: str, frames: np.ndarray) -> list[tuple[str, np.ndarray, np.ndarray]]:
    """``(name, wxyz [4], position [3])`` of the frame nodes of an arm under ``prefix`` at frames ``[S + 1, 4, 4]``."""
    q = wxyz(frames[:, :3, :3])
    return [(f"{prefix}/f{k}", q[k], frames[k, :3, 3].copy()) for k in range(len(frames))]


def arm_nodes(arm: ArmGeometry, frames: np.ndarray, prefix: str = "/arm", *, colour: tuple[int, int, int] | None = None,
              opacity: float = 1.0) -> list[Node]:
    """The arm at frames ``[S + 1, 4, 4]``: its frame nodes, then every part below its frame.

    Args:
        arm: The arm's shapes (:func:`~torchik.viz.geometry.read_arm`).
        frames: :func:`~torchik.viz.geometry.chain_frames` of one configuration.
        prefix: The arm's scene-tree name.
        colour: One colour for every part (a ghost arm), or None: each part's own.
        opacity: Of every part.
    """
    nodes = [Node(name, "frame", p, q) for name, q, p in frame_updates(prefix, frames)]
    count: dict[str, int] = {}
    for part in arm.parts:
        i = count[part.link] = count.get(part.link, -1) + 1
        nodes.append(Node(f"{prefix}/f{part.frame}/{part.link}_{i}", "mesh", _ORIGIN, _IDENTITY,
                          colour or part.colour, opacity, vertices=part.vertices, faces=part.faces))
    return nodes


def cover_nodes(model, frames: np.ndarray, prefix: str = "/cover", *, visible: bool = False) -> list[Node]:
    """The spheres of a :class:`~torchik.collision.CollisionModel` at frames ``[S + 1, 4, 4]``: one frame node per
    chain frame (``prefix/f3``, hidden until the cover's toggle unless ``visible``) and below each the spheres that
    move with it, centred in its frame, one colour per link."""
    nodes = [Node(name, "frame", p, q, visible=visible) for name, q, p in frame_updates(prefix, frames)]
    for k, link in enumerate(model.link_names_):
        f, rel = model.anchors_[link]
        s = model.spheres_[link]
        centres = s[:, :3] @ rel[:3, :3].T + rel[:3, 3]
        for i, (c, r) in enumerate(zip(centres, s[:, 3])):
            nodes.append(Node(f"{prefix}/f{f}/{link}_{i}", "sphere", c, _IDENTITY, _LINKS[k % len(_LINKS)], 0.35,
                              radius=float(r)))
    return nodes


def scene_nodes(scene, prefix: str = "/scene", *, extent: float = 1.0) -> list[Node]:
    """The obstacles of a :class:`~torchik.collision.Scene`: boxes, spheres, capsules (meshes), half-spaces (a
    square of side ``2 * extent`` on the plane, about the point of the plane nearest the base) and point clouds."""
    import trimesh

    nodes = []
    sph = scene.spheres.detach().cpu().double().numpy()
    owner = scene.sphere_owner.cpu().numpy()
    for index, name in enumerate(scene.names):
        kind = name.rstrip("0123456789")
        path = f"{prefix}/{name}"
        if kind == "box":
            k = int(np.flatnonzero(scene.box_owner.cpu().numpy() == index)[0])
            rot = scene.box_rot[k].detach().cpu().double().numpy()
            nodes.append(Node(path, "box", scene.box_pos[k].detach().cpu().double().numpy(), wxyz(rot), HIT, 0.45,
                              size=2 * scene.box_half[k].detach().cpu().double().numpy()))
        elif kind == "sphere":
            c = sph[owner == index][0]
            nodes.append(Node(path, "sphere", c[:3], _IDENTITY, HIT, 0.45, radius=float(c[3])))
        elif kind == "points":
            rows = sph[owner == index]
            nodes.append(Node(path, "points", _ORIGIN, _IDENTITY, HIT, 1.0, points=rows[:, :3],
                              radius=float(rows[0, 3]) if len(rows) else 0.0))
        elif kind == "capsule":
            k = int(np.flatnonzero(scene.capsule_owner.cpu().numpy() == index)[0])
            a, b, r = np.split(scene.capsules[k].detach().cpu().double().numpy(), [3, 6])
            length = float(np.linalg.norm(b - a))
            mesh = trimesh.creation.capsule(height=length, radius=float(r[0]), count=(12, 12))
            rot = rotation_z_to(b - a) if length > 0 else np.eye(3)
            nodes.append(Node(path, "mesh", (a + b) / 2, wxyz(rot), HIT, 0.45,
                              vertices=np.asarray(mesh.vertices), faces=np.asarray(mesh.faces)))
        else:
            k = int(np.flatnonzero(scene.halfspace_owner.cpu().numpy() == index)[0])
            h = scene.halfspaces[k].detach().cpu().double().numpy()
            nodes.append(Node(path, "box", h[:3] * h[3], wxyz(rotation_z_to(h[:3])), (190, 170, 130), 0.5,
                              size=np.array([2 * extent, 2 * extent, 0.002])))
    return nodes


def path_nodes(tool: np.ndarray, jump: np.ndarray, collision: np.ndarray | None = None,
               prefix: str = "/path") -> list[Node]:
    """The tool's path ``tool [N, 3]`` as line segments, the segment into each step where the path jumped
    (``jump [N]``) in :data:`JUMP` and each step without a free answer (``collision [N]``) in :data:`HIT`; one
    dot per jump."""
    tool = np.asarray(tool, dtype=np.float64)
    jump = np.asarray(jump, dtype=bool)
    n = len(tool)
    colours = np.tile(np.array(_PATH, dtype=np.uint8), (max(n - 1, 0), 2, 1))
    if n > 1:
        colours[jump[1:]] = JUMP
        if collision is not None:
            colours[np.asarray(collision, dtype=bool)[1:]] = HIT
    segments = np.stack((tool[:-1], tool[1:]), 1) if n > 1 else np.zeros((0, 2, 3))
    nodes = [Node(f"{prefix}/line", "segments", _ORIGIN, _IDENTITY, _PATH, points=segments, colours=colours)]
    if jump.any():
        nodes.append(Node(f"{prefix}/jumps", "points", _ORIGIN, _IDENTITY, JUMP, points=tool[jump], radius=0.015))
    return nodes


def error_nodes(positions: np.ndarray, errors: np.ndarray, prefix: str = "/calibration/errors", *,
                scale: float | None = None) -> list[Node]:
    """The measured positions ``[N, 3]`` as dots coloured by their error ``[N]`` (m): green at 0, red at ``scale``
    (default: the largest error) and beyond."""
    positions = np.asarray(positions, dtype=np.float64)
    errors = np.nan_to_num(np.asarray(errors, dtype=np.float64), nan=0.0)
    top = float(scale if scale is not None else (errors.max() if len(errors) else 0.0)) or 1.0
    t = np.clip(errors / top, 0.0, 1.0)[:, None]
    colours = np.round((1 - t) * np.array(FREE) + t * np.array(HIT)).astype(np.uint8)
    return [Node(prefix, "points", _ORIGIN, _IDENTITY, FREE, points=positions, colours=colours, radius=0.008)]
