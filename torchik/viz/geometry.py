"""The arm's shapes, read once from its URDF, and the frames that place them: pure NumPy, no viser, no matplotlib.

:func:`read_arm` reads every link's ``<visual>`` geometry (meshes through trimesh, boxes, cylinders and spheres),
takes its ``<collision>`` geometry where a link has no visual one, and draws a capsule along the chain where a link
has neither (or its files are missing: :attr:`ArmGeometry.missing` names them). Each :class:`Part` is fixed in the
chain frame it moves with, as in :class:`~torchik.collision.CollisionModel`: frame 0 is the base link, frame s + 1
the frame after step s of :meth:`~torchik.robots.Robot.serial_chain_arrays`; links off the chain (a hand, its
fingers) ride on their nearest chain ancestor, their joints held at 0 clamped into their limits.

:func:`chain_frames` computes those frames at ``theta`` with the robot's own forward-kinematics kernel
(:meth:`~torchik.robots.Robot.fk_pose_with_origins`), so what is drawn is what torchik computes.
"""

from __future__ import annotations

import math
import os
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from torch import Tensor

from torchik.collision.urdf import resolve_mesh, rpy_matrix
from torchik.robots import Robot, parse_urdf_xml

__all__ = ["COLOURS", "ArmGeometry", "Part", "chain_frames", "read_arm", "rotation_z_to", "world_parts"]

COLOURS = {
    "visual": (170, 175, 185),
    "collision": (230, 150, 60),
    "capsule": (80, 140, 220),
}
"""Default RGB (0-255) of each kind of :class:`Part` when the URDF gives no material colour."""


@dataclass(frozen=True)
class Part:
    """One shape of one link, as triangles fixed in a chain frame.

    Attributes:
        link: The URDF link it belongs to.
        kind: ``"visual"``, ``"collision"`` (the link has no visual geometry) or ``"capsule"`` (no geometry at all).
        frame: Index of the chain frame it moves with (0: base; s + 1: after step s).
        vertices: ``[V, 3]`` in that frame (m).
        faces: ``[F, 3]`` vertex indices.
        colour: RGB, 0-255.
    """

    link: str
    kind: str
    frame: int
    vertices: np.ndarray
    faces: np.ndarray
    colour: tuple[int, int, int]


@dataclass(frozen=True)
class ArmGeometry:
    """Every :class:`Part` of an arm, and the mesh files that could not be read.

    Attributes:
        robot: The robot's name.
        parts: The shapes, in URDF link order.
        missing: ``"file (link): why"`` for every mesh file not found or not readable.
        frames: Number of chain frames (steps + 1).
        links: ``{link: kind}``, what each link is drawn from (``"visual"``, ``"collision"`` or ``"capsule"``).
    """

    robot: str
    parts: tuple[Part, ...]
    missing: tuple[str, ...] = ()
    frames: int = 0
    links: dict[str, str] = field(default_factory=dict)


def _floats(text: str | None, default: tuple[float, ...]) -> np.ndarray:
    if text is None:
        return np.array(default, dtype=np.float64)
    try:
        values = np.array([float(v) for v in text.split()], dtype=np.float64)
    except ValueError:
        values = np.zeros(0)
    if values.shape != (len(default),) or not np.isfinite(values).all():
        raise ValueError(f"read_arm: expected {len(default)} finite numbers, got {text!r}")
    return values


def _origin(element) -> np.ndarray:
    node = element.find("origin")
    t = np.eye(4)
    if node is not None:
        t[:3, :3] = rpy_matrix(_floats(node.get("rpy"), (0.0, 0.0, 0.0)))
        t[:3, 3] = _floats(node.get("xyz"), (0.0, 0.0, 0.0))
    return t


def _motion(kind: str, axis: np.ndarray, value: float) -> np.ndarray:
    """A joint's transform at ``value`` (Rodrigues' rotation about, or translation along, the unit ``axis``)."""
    t = np.eye(4)
    if value == 0.0 or kind == "fixed":
        return t
    k = axis / np.linalg.norm(axis)
    if kind == "prismatic":
        t[:3, 3] = k * value
    else:
        skew = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
        t[:3, :3] = np.eye(3) + math.sin(value) * skew + (1 - math.cos(value)) * skew @ skew
    return t


def _rest_value(joint) -> float:
    """An off-chain joint's held value: 0, clamped into its limits."""
    limit = joint.find("limit")
    if joint.get("type") in ("continuous", "fixed") or limit is None:
        return 0.0
    lower, upper = _floats(limit.get("lower"), (0.0,))[0], _floats(limit.get("upper"), (0.0,))[0]
    return min(max(0.0, lower), upper)


def _shape(element, link: str, urdf_dir: Path, package_dirs: tuple[Path, ...], missing: list[str]):
    """``(vertices [V, 3], faces [F, 3])`` of a ``<visual>`` or ``<collision>`` in the link frame, or None."""
    import trimesh

    geometry = element.find("geometry")
    node = None if geometry is None else next((c for c in geometry if isinstance(c.tag, str)), None)
    if node is None:
        return None
    if node.tag == "mesh":
        name = node.get("filename", "")
        try:
            file = resolve_mesh(name, urdf_dir, package_dirs, link)
        except ValueError:
            missing.append(f"{name} ({link}): not found")
            return None
        try:
            mesh = trimesh.load(str(file), force="mesh")
            vertices, faces = np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.faces, dtype=np.int64)
        except Exception as err:  # trimesh raises many types for a corrupt or unsupported file
            missing.append(f"{name} ({link}): unreadable ({type(err).__name__}: {err})")
            return None
        if len(faces) == 0:
            missing.append(f"{name} ({link}): no triangles")
            return None
        vertices = vertices * _floats(node.get("scale"), (1.0, 1.0, 1.0))
    elif node.tag == "box":
        box = trimesh.creation.box(extents=_floats(node.get("size"), (0.0, 0.0, 0.0)))
        vertices, faces = np.asarray(box.vertices), np.asarray(box.faces)
    elif node.tag == "cylinder":
        cyl = trimesh.creation.cylinder(radius=_floats(node.get("radius"), (0.0,))[0],
                                        height=_floats(node.get("length"), (0.0,))[0], sections=24)
        vertices, faces = np.asarray(cyl.vertices), np.asarray(cyl.faces)
    elif node.tag == "sphere":
        ball = trimesh.creation.icosphere(subdivisions=2, radius=_floats(node.get("radius"), (0.0,))[0])
        vertices, faces = np.asarray(ball.vertices), np.asarray(ball.faces)
    else:
        return None
    t = _origin(element)
    return vertices @ t[:3, :3].T + t[:3, 3], faces


def _colour(visual, root) -> tuple[int, int, int] | None:
    """A ``<visual>``'s ``<material>`` colour (inline or named at the top level), or None."""
    material = visual.find("material")
    if material is None:
        return None
    colour = material.find("color")
    if colour is None and material.get("name"):
        named = next((m for m in root.findall("material") if m.get("name") == material.get("name")), None)
        colour = None if named is None else named.find("color")
    if colour is None or colour.get("rgba") is None:
        return None
    rgba = _floats(colour.get("rgba"), (0.0, 0.0, 0.0, 1.0))
    return tuple(int(round(255 * min(max(c, 0.0), 1.0))) for c in rgba[:3])


def rotation_z_to(direction: np.ndarray) -> np.ndarray:
    """A rotation ``[3, 3]`` taking +z to the direction of ``direction [3]`` (non-zero)."""
    z = np.asarray(direction, dtype=np.float64) / np.linalg.norm(direction)
    x = np.cross(z, [1.0, 0.0, 0.0] if abs(z[0]) < 0.9 else [0.0, 1.0, 0.0])
    x /= np.linalg.norm(x)
    return np.column_stack((x, np.cross(z, x), z))


def _capsule(a: np.ndarray, b: np.ndarray, radius: float) -> tuple[np.ndarray, np.ndarray]:
    """A capsule mesh from ``a`` to ``b`` (link frame)."""
    import trimesh

    mesh = trimesh.creation.capsule(height=float(np.linalg.norm(b - a)), radius=radius, count=(12, 12))
    rot = rotation_z_to(b - a)
    v = np.asarray(mesh.vertices)
    v = v - np.array([0.0, 0.0, v[:, 2].min() + radius])  # the segment from z = 0 to z = length
    return v @ rot.T + a, np.asarray(mesh.faces)


def read_arm(robot: Robot, urdf: str | os.PathLike | bytes | None = None, *, package_dirs=(),
             capsule_radius: float | None = None, warn: bool = True) -> ArmGeometry:
    """Read the arm's shapes from its URDF (see the module docstring for the rules).

    Args:
        robot: The robot (its chain places the links; a calibrated robot's corrected chain).
        urdf: The URDF file or its text; default: the robot's own (a calibration's stored text, else
            :attr:`~torchik.robots.Robot.urdf_path`).
        package_dirs: Folders that ``package://name/...`` mesh paths are looked up in (``dir/name/...``, then
            ``dir/...``); relative paths are read against the URDF's folder.
        capsule_radius: Radius of the fallback capsules (m); default: 3 % of the reach, at least 1 cm.
        warn: Whether to warn (``UserWarning``) naming the mesh files that could not be read.

    Returns:
        The :class:`ArmGeometry`.

    Raises:
        TypeError: If ``robot`` is not a :class:`~torchik.robots.Robot`.
        ValueError: If the URDF cannot be read or parsed, or lacks the robot's joints.
    """
    if not isinstance(robot, Robot):
        raise TypeError(f"read_arm: robot must be a torchik.robots.Robot, got {type(robot).__name__}")
    label, text = Path(robot.urdf_path), None
    if urdf is None:
        text = getattr(robot, "urdf_text", None)  # a calibration holds its URDF's text
        urdf = robot.urdf_path if text is None else None
    if isinstance(urdf, bytes):
        text = urdf
    elif urdf is not None:
        label = Path(urdf)
        try:
            text = label.read_bytes()
        except OSError as err:
            raise ValueError(f"read_arm: cannot read URDF {str(label)!r}: {err.strerror}") from None
    if isinstance(package_dirs, (str, os.PathLike)):
        package_dirs = (package_dirs,)
    package_dirs = tuple(Path(d) for d in package_dirs)
    root = parse_urdf_xml(bytes(text), label)
    joints = {j.get("name"): j for j in root.findall("joint")}
    by_child = {j.find("child").get("link"): j for j in joints.values()}
    steps = robot.step_names
    lacking = [s for s in steps if s not in joints]
    if lacking:
        raise ValueError(f"read_arm: the URDF {str(label)!r} lacks the robot's joints {lacking}")
    chain = {robot.base_link or joints[steps[0]].find("parent").get("link"): 0}
    chain.update({joints[s].find("child").get("link"): i + 1 for i, s in enumerate(steps)})

    def anchor(link: str) -> tuple[int, np.ndarray] | None:
        """The chain frame ``link`` moves with and its pose in that frame (None: not below the base)."""
        rel = np.eye(4)
        while link not in chain:
            joint = by_child.get(link)
            if joint is None:
                return None
            axis = _floats(None if joint.find("axis") is None else joint.find("axis").get("xyz"), (1.0, 0.0, 0.0))
            rel = _origin(joint) @ _motion(joint.get("type", "fixed"), axis, _rest_value(joint)) @ rel
            link = joint.find("parent").get("link")
        return chain[link], rel

    missing: list[str] = []
    parts: list[Part] = []
    kinds: dict[str, str] = {}
    for node in root.findall("link"):
        name = node.get("name")
        placed = anchor(name)
        if placed is None:
            continue
        frame, rel = placed
        for kind, tag in (("visual", "visual"), ("collision", "collision")):
            found = []
            for element in node.findall(tag):
                shape = _shape(element, name, label.parent, package_dirs, missing)
                if shape is not None:
                    colour = (_colour(element, root) if kind == "visual" else None) or COLOURS[kind]
                    found.append((shape, colour))
            if found:
                for (vertices, faces), colour in found:
                    parts.append(Part(name, kind, frame, vertices @ rel[:3, :3].T + rel[:3, 3], faces, colour))
                kinds[name] = kind
                break
    radius = capsule_radius if capsule_radius is not None else max(0.01, 0.03 * robot.reach)
    origins = robot.serial_chain_arrays()[0]
    frame_link = {f: link for link, f in chain.items()}
    for s, origin in enumerate(origins):
        # Step s's origin is fixed in frame s: the segment from that frame's origin to the next joint's.
        link = frame_link[s]
        offset = origin[:3, 3]
        if link in kinds and kinds[link] != "capsule" or float(np.linalg.norm(offset)) < 1e-6:
            continue
        vertices, faces = _capsule(np.zeros(3), offset, radius)
        parts.append(Part(link, "capsule", s, vertices, faces, COLOURS["capsule"]))
        kinds[link] = "capsule"
    if missing and warn:
        warnings.warn(f"read_arm: {len(missing)} mesh file(s) of {robot.name!r} could not be read, drawn from "
                      f"other geometry or as capsules: {'; '.join(missing)}", UserWarning, stacklevel=2)
    return ArmGeometry(robot=robot.name, parts=tuple(parts), missing=tuple(missing), frames=len(origins) + 1,
                       links=kinds)


def chain_frames(robot: Robot, theta: Tensor) -> np.ndarray:
    """The pose of every chain frame at ``theta``: frame 0 the base, frame s + 1 the frame after step s.

    Frame k is the end pose of the chain cut after step k - 1 (the later steps' origins set to the identity and
    their joints to 0), so it comes from the robot's own kernel. A calibrated robot's frames are its corrected
    chain's at the joints of its learned correction, ``θ + Δq(θ)``.

    Args:
        robot: The robot.
        theta: Joint values.

    Returns:
        ``[..., S + 1, 4, 4]`` float64 NumPy.

    Shape:
        - theta: ``[..., dof]``

    Raises:
        ValueError: For ``theta`` of the wrong shape or not finite.
    """
    theta = torch.as_tensor(theta, dtype=torch.float64)
    if theta.ndim == 0 or theta.shape[-1] != robot.dof:
        raise ValueError(f"chain_frames: theta must have shape [..., {robot.dof}], got {tuple(theta.shape)}")
    if not bool(torch.isfinite(theta).all()):
        raise ValueError("chain_frames: theta must be finite, got NaN or inf")
    lead = theta.shape[:-1]
    flat = theta.reshape(-1, robot.dof)
    if robot.joint_map is not None:
        flat = robot.joint_map.joint_map(flat)
    chain = robot.geometric
    origins, joint, _, _ = chain.serial_chain_arrays()
    steps = len(origins)
    base = torch.as_tensor(np.array(origins), dtype=torch.float64)
    out = [torch.eye(4, dtype=torch.float64).expand(flat.shape[0], 4, 4)]
    for k in range(1, steps + 1):
        cut = base.clone()
        cut[k:] = torch.eye(4, dtype=torch.float64)
        later = [int(j) for j in joint[k:] if j >= 0]
        q = flat.clone()
        q[:, later] = 0.0
        out.append(chain.fk_pose_with_origins(q, cut[None])[0])
    return torch.stack(out, 1).reshape(*lead, steps + 1, 4, 4).detach().numpy()


def world_parts(arm: ArmGeometry, frames: np.ndarray) -> list[tuple[Part, np.ndarray]]:
    """Each part with its vertices in the base frame, for the frames ``[S + 1, 4, 4]`` of one configuration."""
    return [(p, p.vertices @ frames[p.frame, :3, :3].T + frames[p.frame, :3, 3]) for p in arm.parts]
