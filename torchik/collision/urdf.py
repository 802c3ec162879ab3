"""What :class:`~torchik.collision.CollisionModel` reads from a URDF and an SRDF: the link tree, each link's
``<collision>`` geometry in its link frame, and the SRDF's ``<disable_collisions>``.

The XML is parsed by :func:`torchik.robots.parse_urdf_xml` (no entities, no network, no DTD); meshes are read by
trimesh. Everything returned is plain NumPy (float64) in frozen records.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from torchik.robots import parse_urdf_xml

__all__ = ["Joint", "Shape", "UrdfTree", "read_srdf", "read_tree"]

_OWNER = "CollisionModel.from_urdf"


@dataclass(frozen=True)
class Shape:
    """One ``<collision>`` element in its link's frame.

    ``kind`` is ``"mesh"`` (``vertices [V, 3]``, ``faces [F, 3]``: boxes, cylinders and meshes), ``"sphere"``
    (``centre [3]``, ``radius``) or ``"capsule"`` (segment ``a [3]``, ``b [3]``, ``radius``).
    """

    kind: str
    vertices: np.ndarray | None = None
    faces: np.ndarray | None = None
    a: np.ndarray | None = None
    b: np.ndarray | None = None
    radius: float = 0.0


@dataclass(frozen=True)
class Joint:
    """A URDF joint: ``origin [4, 4]`` (parent link to joint frame), ``axis [3]``, type, limits and mimic."""

    name: str
    kind: str
    parent: str
    child: str
    origin: np.ndarray
    axis: np.ndarray
    lower: float
    upper: float
    mimic: tuple[str, float, float] | None


@dataclass(frozen=True)
class UrdfTree:
    """The link tree of a URDF and each link's collision shapes (link frame)."""

    path: Path
    links: tuple[str, ...]
    joints: dict[str, Joint]
    by_child: dict[str, Joint]
    shapes: dict[str, tuple[Shape, ...]]


def _floats(text: str | None, n: int, default: tuple[float, ...], where: str) -> np.ndarray:
    if text is None:
        return np.array(default, dtype=np.float64)
    try:
        values = np.array([float(v) for v in text.split()], dtype=np.float64)
    except ValueError:
        raise ValueError(f"{_OWNER}: {where}: expected {n} numbers, got {text!r}") from None
    if values.shape != (n,) or not np.isfinite(values).all():
        raise ValueError(f"{_OWNER}: {where}: expected {n} finite numbers, got {text!r}")
    return values


def rpy_matrix(rpy: np.ndarray) -> np.ndarray:
    """URDF fixed-axis roll, pitch, yaw: ``Rz(yaw) @ Ry(pitch) @ Rx(roll)``."""
    r, p, y = rpy
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    return np.array([
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
        [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
        [-sp, cp * sr, cp * cr],
    ])


def _origin(element, where: str) -> np.ndarray:
    node = element.find("origin")
    xyz = _floats(None if node is None else node.get("xyz"), 3, (0.0, 0.0, 0.0), f"{where} <origin xyz>")
    rpy = _floats(None if node is None else node.get("rpy"), 3, (0.0, 0.0, 0.0), f"{where} <origin rpy>")
    t = np.eye(4)
    t[:3, :3], t[:3, 3] = rpy_matrix(rpy), xyz
    return t


def resolve_mesh(filename: str, urdf_dir: Path, package_dirs: tuple[Path, ...], link: str) -> Path:
    """The file a mesh ``filename`` names: ``package://pkg/rest`` under ``dir/pkg/rest`` or ``dir/rest`` for each
    of ``package_dirs``; ``file://`` and absolute paths as they are; relative paths against the URDF's folder.

    Raises:
        ValueError: If no candidate exists; the message names the file and every folder searched.
    """
    if filename.startswith("package://"):
        rest = filename[len("package://"):]
        package, _, inner = rest.partition("/")
        candidates = [d / package / inner for d in package_dirs] + [d / inner for d in package_dirs]
        searched = [str(d) for d in package_dirs]
    else:
        plain = filename[len("file://"):] if filename.startswith("file://") else filename
        candidates = [Path(plain)] if os.path.isabs(plain) else [urdf_dir / plain]
        searched = [str(Path(plain).parent)] if os.path.isabs(plain) else [str(urdf_dir)]
    for c in candidates:
        if c.is_file():
            return c
    raise ValueError(
        f"{_OWNER}: mesh {filename!r} of link {link!r} not found; searched {searched or '[] (no package_dirs)'}"
        + ("; pass package_dirs=[folder holding the package]" if filename.startswith("package://") else "")
    )


def _mesh(file: Path, scale: np.ndarray, link: str) -> tuple[np.ndarray, np.ndarray]:
    import trimesh

    try:
        mesh = trimesh.load(str(file), force="mesh")
    except Exception as err:  # trimesh raises many types for a corrupt or unsupported file
        raise ValueError(f"{_OWNER}: mesh {str(file)!r} of link {link!r} cannot be read: {err}") from None
    vertices = np.asarray(getattr(mesh, "vertices", np.empty((0, 3))), dtype=np.float64)
    faces = np.asarray(getattr(mesh, "faces", np.empty((0, 3))), dtype=np.int64)
    if len(faces) == 0 or not np.isfinite(vertices).all():
        raise ValueError(f"{_OWNER}: mesh {str(file)!r} of link {link!r} has no triangles or non-finite vertices")
    return vertices * scale, faces


def _transform(t: np.ndarray, x: np.ndarray) -> np.ndarray:
    return x @ t[:3, :3].T + t[:3, 3]


def _positive(element, attribute: str, where: str) -> float:
    text = element.get(attribute)
    try:
        value = float(text)
    except (TypeError, ValueError):
        raise ValueError(f"{_OWNER}: {where}: {attribute} must be a number, got {text!r}") from None
    if not math.isfinite(value) or value < 0:
        raise ValueError(f"{_OWNER}: {where}: {attribute} must be finite and >= 0, got {text!r}")
    return value


def _shape(collision, link: str, urdf_dir: Path, package_dirs: tuple[Path, ...], index: int) -> Shape | None:
    import trimesh

    where = f"link {link!r} <collision> {index}"
    t = _origin(collision, where)
    geometry = collision.find("geometry")
    node = None if geometry is None else next((c for c in geometry if isinstance(c.tag, str)), None)
    if node is None:
        return None
    if node.tag == "mesh":
        file = resolve_mesh(node.get("filename", ""), urdf_dir, package_dirs, link)
        scale = _floats(node.get("scale"), 3, (1.0, 1.0, 1.0), f"{where} <mesh scale>")
        vertices, faces = _mesh(file, scale, link)
        return Shape("mesh", vertices=_transform(t, vertices), faces=faces)
    if node.tag == "box":
        size = _floats(node.get("size"), 3, (0.0, 0.0, 0.0), f"{where} <box size>")
        if (size < 0).any():
            raise ValueError(f"{_OWNER}: {where} <box size> must be >= 0, got {node.get('size')!r}")
        box = trimesh.creation.box(extents=size)
        return Shape("mesh", vertices=_transform(t, np.asarray(box.vertices)), faces=np.asarray(box.faces))
    if node.tag == "cylinder":
        radius, length = _positive(node, "radius", where), _positive(node, "length", where)
        sections = 48
        # The prism circumscribes the cylinder (its flat sides touch it), so a cover of the prism contains it.
        prism = trimesh.creation.cylinder(radius=radius / math.cos(math.pi / sections), height=length,
                                          sections=sections)
        return Shape("mesh", vertices=_transform(t, np.asarray(prism.vertices)), faces=np.asarray(prism.faces))
    if node.tag == "sphere":
        return Shape("sphere", a=t[:3, 3].copy(), b=t[:3, 3].copy(), radius=_positive(node, "radius", where))
    if node.tag == "capsule":
        radius, length = _positive(node, "radius", where), _positive(node, "length", where)
        half = t[:3, 2] * (length / 2)
        return Shape("capsule", a=t[:3, 3] - half, b=t[:3, 3] + half, radius=radius)
    raise ValueError(f"{_OWNER}: {where}: unsupported geometry <{node.tag}>")


def read_tree(path: Path, package_dirs: tuple[Path, ...]) -> UrdfTree:
    """The links, joints and collision shapes of the URDF at ``path``.

    Raises:
        ValueError: If the file cannot be read or parsed, a mesh is missing or unreadable, or a size is negative.
    """
    try:
        data = path.read_bytes()
    except OSError as err:
        raise ValueError(f"{_OWNER}: cannot read URDF {str(path)!r}: {err.strerror}") from None
    root = parse_urdf_xml(data, path)
    links = tuple(node.get("name") for node in root.findall("link"))
    joints: dict[str, Joint] = {}
    for node in root.findall("joint"):
        name = node.get("name")
        limit = node.find("limit")
        mimic = node.find("mimic")
        joints[name] = Joint(
            name=name,
            kind=node.get("type", "fixed"),
            parent=node.find("parent").get("link"),
            child=node.find("child").get("link"),
            origin=_origin(node, f"joint {name!r}"),
            axis=_floats(None if node.find("axis") is None else node.find("axis").get("xyz"), 3, (1.0, 0.0, 0.0),
                         f"joint {name!r} <axis>"),
            lower=float(limit.get("lower", 0.0)) if limit is not None else 0.0,
            upper=float(limit.get("upper", 0.0)) if limit is not None else 0.0,
            mimic=None if mimic is None else (mimic.get("joint"), float(mimic.get("multiplier", 1.0)),
                                              float(mimic.get("offset", 0.0))),
        )
    shapes: dict[str, tuple[Shape, ...]] = {}
    for node in root.findall("link"):
        found = [_shape(c, node.get("name"), path.parent, package_dirs, i)
                 for i, c in enumerate(node.findall("collision"))]
        found = [s for s in found if s is not None]
        if found:
            shapes[node.get("name")] = tuple(found)
    by_child = {j.child: j for j in joints.values()}
    return UrdfTree(path=path, links=links, joints=joints, by_child=by_child, shapes=shapes)


def read_srdf(path: str | os.PathLike, links: tuple[str, ...]) -> dict[tuple[str, str], str]:
    """The ``<disable_collisions>`` of an SRDF: ``{(link1, link2) sorted: reason}``.

    Raises:
        ValueError: If the file cannot be read or parsed, or names a link that ``links`` lacks.
    """
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as err:
        raise ValueError(f"{_OWNER}: cannot read SRDF {str(path)!r}: {err.strerror}") from None
    root = parse_urdf_xml(data, path)
    disabled: dict[tuple[str, str], str] = {}
    known = set(links)
    for node in root.findall("disable_collisions"):
        a, b = node.get("link1"), node.get("link2")
        unknown = [x for x in (a, b) if x not in known]
        if unknown:
            raise ValueError(
                f"{_OWNER}: SRDF {str(path)!r} <disable_collisions> names link(s) {unknown} that the URDF lacks"
            )
        disabled[tuple(sorted((a, b)))] = (node.get("reason") or "srdf").lower()
    return disabled
