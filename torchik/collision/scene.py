"""``Scene``: obstacles in the robot's base frame (boxes, spheres, capsules, half-spaces, point clouds)."""

from __future__ import annotations

import copy
import json
import os
from pathlib import Path

import torch
from torch import Tensor

from torchik._checks import check_float_dtype, resolve_device
from torchik._io import check_output_path, write_json

__all__ = ["SCENE_FORMAT", "Scene"]

SCENE_FORMAT = "torchik.Scene/1"
"""The ``format`` field of a scene file (:meth:`Scene.save`, :meth:`Scene.load`)."""

_KEYS = {
    "box": ("size", "pose"), "sphere": ("center", "radius"), "capsule": ("a", "b", "radius"),
    "halfspace": ("normal", "offset"), "points": ("xyz", "radius"),
}
"""The fields of each kind of entry of :meth:`Scene.to_dict` (``pose`` optional)."""

_FIELDS = ("spheres", "sphere_owner", "capsules", "capsule_owner", "box_rot", "box_pos", "box_half", "box_owner",
           "halfspaces", "halfspace_owner")


class Scene:
    """Obstacles in the robot's base frame, for :meth:`CollisionModel.distance` and friends.

    Each ``add_*`` validates its data (finite, non-negative sizes and radii), appends one named entry and returns
    the scene, so calls chain: ``Scene().add_halfspace([0, 0, 1], -0.02).add_box([0.2, 0.2, 0.2], pose)``.
    A point cloud is one entry of many spheres of one radius.

    Args:
        dtype: Floating-point dtype of the obstacle data (the queries' ``theta`` must have the same).
        device: Device of the obstacle data.

    Attributes:
        names: One name per entry, in order: ``"box0"``, ``"sphere1"``, ``"points2"``... (the kind and the index).
        spheres: ``[M, 4]`` centres and radii (spheres and the points of every cloud); ``sphere_owner [M]``.
        capsules: ``[C, 7]`` end points a, b and radius; ``capsule_owner [C]``.
        box_rot, box_pos, box_half: ``[K, 3, 3]``, ``[K, 3]``, ``[K, 3]`` (orientation, centre, half sizes);
            ``box_owner [K]``.
        halfspaces: ``[H, 4]`` unit normal n and offset d of the solid ``{x : n·x <= d}``; ``halfspace_owner [H]``.

    Example:
        >>> import torch
        >>> scene = Scene().add_halfspace([0.0, 0.0, 1.0], -0.02).add_sphere([0.5, 0.0, 0.3], 0.1)
        >>> scene.names
        ('halfspace0', 'sphere1')
    """

    def __init__(self, *, dtype: torch.dtype = torch.float64, device: torch.device | str = "cpu") -> None:
        self.dtype = check_float_dtype("Scene", "dtype", dtype)
        self.device = resolve_device("Scene", "device", device)
        self.names: tuple[str, ...] = ()
        z = {"dtype": self.dtype, "device": self.device}
        i = {"dtype": torch.int64, "device": self.device}
        self.spheres, self.sphere_owner = torch.zeros(0, 4, **z), torch.zeros(0, **i)
        self.capsules, self.capsule_owner = torch.zeros(0, 7, **z), torch.zeros(0, **i)
        self.box_rot, self.box_pos = torch.zeros(0, 3, 3, **z), torch.zeros(0, 3, **z)
        self.box_half, self.box_owner = torch.zeros(0, 3, **z), torch.zeros(0, **i)
        self.halfspaces, self.halfspace_owner = torch.zeros(0, 4, **z), torch.zeros(0, **i)

    def __repr__(self) -> str:
        entries = ", ".join(self.names) or "empty"
        return f"Scene({len(self.names)} entries: {entries}; dtype={self.dtype}, device={self.device})"

    def _tensor(self, method: str, name: str, value, shape: tuple[int | None, ...]) -> Tensor:
        t = torch.as_tensor(value, dtype=self.dtype, device=self.device)
        if t.ndim != len(shape) or any(s is not None and s != n for s, n in zip(shape, t.shape)):
            want = "[" + ", ".join("N" if s is None else str(s) for s in shape) + "]"
            raise ValueError(f"Scene.{method}: {name} must have shape {want}, got {tuple(t.shape)}")
        if not bool(torch.isfinite(t).all()):
            raise ValueError(f"Scene.{method}: {name} must be finite, got NaN or inf")
        return t

    def _radius(self, method: str, name: str, value) -> Tensor:
        r = self._tensor(method, name, value, ())
        if float(r) < 0:
            raise ValueError(f"Scene.{method}: {name} must be >= 0, got {float(r)}")
        return r

    def _entry(self, kind: str) -> Tensor:
        index = len(self.names)
        self.names = (*self.names, f"{kind}{index}")
        return torch.tensor([index], dtype=torch.int64, device=self.device)

    def add_box(self, size, pose=None) -> Scene:
        """Add a box of edge lengths ``size [3]`` (m) at ``pose [4, 4]`` (its centre and axes; identity if None).

        Raises:
            ValueError: For a wrong shape, NaN or inf, a negative size, or a pose whose rotation is not orthonormal.
        """
        size = self._tensor("add_box", "size", size, (3,))
        if bool((size < 0).any()):
            raise ValueError(f"Scene.add_box: size must be >= 0, got {size.tolist()}")
        pose = torch.eye(4, dtype=self.dtype, device=self.device) if pose is None else pose
        pose = self._tensor("add_box", "pose", pose, (4, 4))
        rot = pose[:3, :3]
        eye = torch.eye(3, dtype=self.dtype, device=self.device)
        if float((rot.T @ rot - eye).abs().max()) > 1e-6:
            raise ValueError("Scene.add_box: pose[:3, :3] must be a rotation (orthonormal), got a deviation > 1e-6")
        owner = self._entry("box")
        self.box_rot = torch.cat((self.box_rot, rot[None]))
        self.box_pos = torch.cat((self.box_pos, pose[None, :3, 3]))
        self.box_half = torch.cat((self.box_half, size[None] / 2))
        self.box_owner = torch.cat((self.box_owner, owner))
        return self

    def add_sphere(self, center, radius) -> Scene:
        """Add a sphere of ``radius`` (m) at ``center [3]``.

        Raises:
            ValueError: For a wrong shape, NaN or inf, or a negative radius.
        """
        c = self._tensor("add_sphere", "center", center, (3,))
        r = self._radius("add_sphere", "radius", radius)
        owner = self._entry("sphere")
        self.spheres = torch.cat((self.spheres, torch.cat((c, r[None]))[None]))
        self.sphere_owner = torch.cat((self.sphere_owner, owner))
        return self

    def add_capsule(self, a, b, radius) -> Scene:
        """Add a capsule: the points within ``radius`` (m) of the segment from ``a [3]`` to ``b [3]``.

        Raises:
            ValueError: For a wrong shape, NaN or inf, or a negative radius.
        """
        a = self._tensor("add_capsule", "a", a, (3,))
        b = self._tensor("add_capsule", "b", b, (3,))
        r = self._radius("add_capsule", "radius", radius)
        owner = self._entry("capsule")
        self.capsules = torch.cat((self.capsules, torch.cat((a, b, r[None]))[None]))
        self.capsule_owner = torch.cat((self.capsule_owner, owner))
        return self

    def add_halfspace(self, normal, offset) -> Scene:
        """Add the solid half-space ``{x : n·x <= offset}``, ``n = normal / |normal|`` (a floor: normal +z).

        Raises:
            ValueError: For a wrong shape, NaN or inf, or a zero normal.
        """
        n = self._tensor("add_halfspace", "normal", normal, (3,))
        d = self._tensor("add_halfspace", "offset", offset, ())
        length = float(n.norm())
        if length == 0:
            raise ValueError("Scene.add_halfspace: normal must be non-zero, got [0, 0, 0]")
        owner = self._entry("halfspace")
        self.halfspaces = torch.cat((self.halfspaces, torch.cat((n / length, d[None] / length))[None]))
        self.halfspace_owner = torch.cat((self.halfspace_owner, owner))
        return self

    def add_points(self, xyz, radius) -> Scene:
        """Add a point cloud ``xyz [P, 3]`` (a depth camera's, say), each point a sphere of ``radius`` (m).

        Raises:
            ValueError: For a wrong shape, NaN or inf, or a negative radius.
        """
        xyz = self._tensor("add_points", "xyz", xyz, (None, 3))
        r = self._radius("add_points", "radius", radius)
        owner = self._entry("points")
        self.spheres = torch.cat((self.spheres, torch.cat((xyz, r.expand(len(xyz), 1)), 1)))
        self.sphere_owner = torch.cat((self.sphere_owner, owner.expand(len(xyz))))
        return self

    def to(self, device: torch.device | str | None = None, dtype: torch.dtype | None = None) -> Scene:
        """A copy of the scene on ``device`` in ``dtype`` (``None`` keeps the current one).

        Raises:
            TypeError: If ``dtype`` is not a floating-point dtype.
            ValueError: If ``device`` is not available.
        """
        new = copy.copy(self)
        new.dtype = self.dtype if dtype is None else check_float_dtype("Scene.to", "dtype", dtype)
        new.device = self.device if device is None else resolve_device("Scene.to", "device", device)
        for name in _FIELDS:
            t = getattr(self, name)
            setattr(new, name, t.to(device=new.device, dtype=new.dtype if t.is_floating_point() else t.dtype))
        return new

    # ----------------------------------------------------------------- files
    def to_dict(self) -> dict:
        """The scene as plain Python: ``{"format": SCENE_FORMAT, "entries": [{"kind": "box", "size": [3], "pose":
        [4][4]}, {"kind": "sphere", "center": [3], "radius": r}, {"kind": "capsule", "a", "b", "radius"},
        {"kind": "halfspace", "normal": [3], "offset": d}, {"kind": "points", "xyz": [P][3], "radius": r}]}``, in
        entry order (the half-space's normal as stored: unit length)."""
        entries = []
        for index, name in enumerate(self.names):
            kind = name.rstrip("0123456789")
            if kind == "box":
                k = int((self.box_owner == index).nonzero()[0])
                pose = torch.eye(4, dtype=torch.float64)
                pose[:3, :3], pose[:3, 3] = self.box_rot[k].double().cpu(), self.box_pos[k].double().cpu()
                entries.append({"kind": kind, "size": (2 * self.box_half[k]).tolist(), "pose": pose.tolist()})
            elif kind in ("sphere", "points"):
                rows = self.spheres[(self.sphere_owner == index).cpu()].double().cpu()
                if kind == "sphere":
                    entries.append({"kind": kind, "center": rows[0, :3].tolist(), "radius": float(rows[0, 3])})
                else:
                    radius = float(rows[0, 3]) if len(rows) else 0.0
                    entries.append({"kind": kind, "xyz": rows[:, :3].tolist(), "radius": radius})
            elif kind == "capsule":
                row = self.capsules[(self.capsule_owner == index).cpu()][0].double().cpu()
                entries.append({"kind": kind, "a": row[:3].tolist(), "b": row[3:6].tolist(), "radius": float(row[6])})
            else:
                row = self.halfspaces[(self.halfspace_owner == index).cpu()][0].double().cpu()
                entries.append({"kind": kind, "normal": row[:3].tolist(), "offset": float(row[3])})
        return {"format": SCENE_FORMAT, "entries": entries}

    @classmethod
    def from_dict(cls, state: dict, *, dtype: torch.dtype = torch.float64, device: torch.device | str = "cpu",
                  where: str = "Scene.from_dict") -> Scene:
        """The scene :meth:`to_dict` describes (each entry checked by its ``add_*``).

        Raises:
            ValueError: If ``state`` is not such a dict: another format, an unknown kind, a missing or unknown
                field, or a value its ``add_*`` refuses; the message names the entry.
        """
        if not isinstance(state, dict) or state.get("format") != SCENE_FORMAT:
            got = state.get("format") if isinstance(state, dict) else type(state).__name__
            raise ValueError(f"{where}: expected a scene of format {SCENE_FORMAT!r}, got {got!r}")
        entries = state.get("entries")
        if not isinstance(entries, list):
            raise ValueError(f"{where}: 'entries' must be a list of obstacles, got {type(entries).__name__}")
        scene = cls(dtype=dtype, device=device)
        for i, entry in enumerate(entries):
            kind = entry.get("kind") if isinstance(entry, dict) else None
            if kind not in _KEYS:
                raise ValueError(f"{where}: entry {i} must be a dict with 'kind' one of {list(_KEYS)}, got {entry!r}")
            keys = set(entry) - {"kind"}
            need = set(_KEYS[kind]) - ({"pose"} if kind == "box" else set())
            if not need <= keys <= set(_KEYS[kind]):
                raise ValueError(f"{where}: entry {i} ({kind}) must have the fields {sorted(need)}"
                                 f"{' and optionally pose' if kind == 'box' else ''}, got {sorted(keys)}")
            args = [entry.get(k) for k in _KEYS[kind]]
            try:
                getattr(scene, f"add_{kind}")(*args)
            except (TypeError, ValueError, RuntimeError) as err:
                raise ValueError(f"{where}: entry {i} ({kind}): {err}") from None
        return scene

    def save(self, path: str | os.PathLike, *, overwrite: bool = False) -> Path:
        """Write the scene as JSON (:meth:`to_dict`), atomically.

        Raises:
            ValueError: If ``path`` exists and ``overwrite`` is False, or its folder does not exist.
        """
        owner = "Scene.save"
        return write_json(check_output_path(path, overwrite, owner), self.to_dict(), owner=owner)

    @classmethod
    def load(cls, path: str | os.PathLike, *, dtype: torch.dtype = torch.float64,
             device: torch.device | str = "cpu") -> Scene:
        """Read a scene file written by :meth:`save` (or by hand, in its format).

        Raises:
            ValueError: If the file is missing, not JSON, or not a valid scene (the message names the file and
                the entry).
        """
        where = f"Scene.load: {os.fspath(path)!r}"
        try:
            state = json.loads(Path(path).read_text(encoding="utf-8"))
        except OSError as err:
            raise ValueError(f"{where}: cannot read it: {err.strerror}") from None
        except (UnicodeDecodeError, json.JSONDecodeError) as err:
            raise ValueError(f"{where}: not a JSON scene file: {err}") from None
        return cls.from_dict(state, dtype=dtype, device=device, where=where)
