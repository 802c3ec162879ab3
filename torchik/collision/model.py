"""``CollisionModel``: a robot's links as sphere covers, its self-collision pairs, and the batched queries."""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch import Tensor

from torchik import _numba
from torchik._checks import check_int, check_number, check_seed
from torchik.collision import _torch
from torchik.collision.cover import cover_shapes
from torchik.collision.pairs import adjacent_pairs, generate_pairs
from torchik.collision.scene import Scene
from torchik.collision.urdf import read_srdf, read_tree
from torchik.robots import Robot

__all__ = ["BACKENDS", "Closest", "CollisionModel"]

BACKENDS = _numba.BACKENDS
"""``"compiled"``: numba (float64, CPU); ``"torch"``: tensors (CPU or CUDA, autograd); ``"auto"``: compiled for
float64 CPU queries without gradient when numba is installed and ``TORCHIK_NUMBA`` is not ``0``, else torch."""

FORMAT = "torchik.CollisionModel/1"

_CHUNK = 1 << 24
"""Distances per chunk of the torch backend (the batch is split so that one chunk holds at most this many)."""


@dataclass(frozen=True)
class Closest:
    """The closest pair of each configuration.

    Attributes:
        distance: ``[...]`` the clearance (m; negative: penetration).
        link: ``[...]`` index into ``links`` of the robot link of the pair.
        other: ``[...]`` index into ``links`` + the scene's ``names``: the other link, or the obstacle.
        links: the model's link names, then the scene's entry names.
    """

    distance: Tensor
    link: Tensor
    other: Tensor
    links: tuple[str, ...]

    def names(self) -> list[tuple[str, str]]:
        """The pair of each configuration (flattened batch) as ``(link, other)`` names; ``("", "")`` for none."""
        return [(self.links[a], self.links[o]) if a >= 0 else ("", "")
                for a, o in zip(self.link.flatten().tolist(), self.other.flatten().tolist())]


def _joint_motion(kind: str, axis: np.ndarray, value: float) -> np.ndarray:
    t = np.eye(4)
    if kind == "prismatic":
        t[:3, 3] = axis * value
    elif kind in ("revolute", "continuous"):
        k = axis / np.linalg.norm(axis)
        skew = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
        t[:3, :3] = math.cos(value) * np.eye(3) + math.sin(value) * skew + (1 - math.cos(value)) * np.outer(k, k)
    return t


class CollisionModel:
    """A robot's links covered by spheres, its self-collision pairs and the clearance queries.

    Build it with :meth:`from_urdf`. The spheres of each link are fixed in the frame of the chain link it moves
    with (links off the chain, a hand, ride on their nearest chain ancestor; their joints are held at 0, clamped
    into their limits). See :mod:`torchik.collision` for the cover, the pairs and the queries' specification.

    Attributes:
        robot: The :class:`~torchik.robots.Robot` whose chain places the links.
        link_names_: The links with spheres, in URDF order.
        spheres_: ``{link: [K, 4]}`` the cover (and attached spheres) in the link's frame: centre and radius.
        inflation_: ``{link: m}`` the cover's bound on its outward inflation (attached spheres not included).
        pairs_: The checked link pairs (sorted names).
        disabled_: ``{pair: reason}`` the pairs left out (``"adjacent"``, ``"default"``, ``"always"``, ``"never"``,
            an SRDF's reason, ``"attached"``).
        budget: The inflation budget the cover was fitted to (m).
        backend: One of :data:`BACKENDS`.
    """

    def __init__(self, robot: Robot, state: dict) -> None:
        self.robot = robot
        self.budget = float(state["budget"])
        self.backend = state["backend"]
        self.link_names_ = tuple(state["links"])
        self.spheres_ = {k: np.asarray(v, dtype=np.float64).reshape(-1, 4) for k, v in state["spheres"].items()}
        self.inflation_ = {k: float(v) for k, v in state["inflation"].items()}
        self.anchors_ = {k: (int(f), np.asarray(rel, dtype=np.float64)) for k, (f, rel) in state["anchors"].items()}
        self.parents_ = dict(state["parents"])
        self.pairs_ = tuple(tuple(p) for p in state["pairs"])
        self.disabled_ = {tuple(p[:2]): p[2] for p in state["disabled"]}
        self._changed()

    def __repr__(self) -> str:
        return (f"CollisionModel(robot={self.robot.name!r}, links={len(self.link_names_)}, "
                f"spheres={sum(len(s) for s in self.spheres_.values())}, pairs={len(self.pairs_)}, "
                f"budget={self.budget}, backend={self.backend!r})")

    # ----------------------------------------------------------------- building
    @classmethod
    def from_urdf(
        cls,
        robot: Robot,
        urdf: str | os.PathLike,
        *,
        package_dirs=(),
        srdf: str | os.PathLike | None = None,
        budget: float = 0.01,
        pair_samples: int = 10000,
        seed: int = 0,
        backend: str = "auto",
    ) -> CollisionModel:
        """Cover each link's ``<collision>`` geometry by spheres and choose the self-collision pairs.

        Args:
            robot: The robot loaded from the same URDF (its chain places the links).
            urdf: The URDF file.
            package_dirs: Folders that ``package://name/...`` mesh paths are looked up in (``dir/name/...``,
                then ``dir/...``); relative paths are read against the URDF's folder.
            srdf: An SRDF whose ``<disable_collisions>`` pairs are left out (and the adjacent pairs, which touch
                at their joint); without it the pairs are generated (see :mod:`torchik.collision.pairs`).
            budget: The largest outward inflation of a link's cover (m), > 0.
            pair_samples: Random configurations the generated pairs are chosen on (without ``srdf``).
            seed: Seed of those configurations.
            backend: One of :data:`BACKENDS`.

        Returns:
            The model.

        Raises:
            TypeError: For arguments of the wrong type.
            ValueError: For a missing or unreadable URDF, SRDF or mesh (the message names the file and the folders
                searched), an SRDF naming links the URDF lacks, a URDF whose joints do not match ``robot``, a
                non-positive budget or an unknown backend.
        """
        owner = "CollisionModel.from_urdf"
        if not isinstance(robot, Robot):
            raise TypeError(f"{owner}: robot must be a torchik.robots.Robot, got {type(robot).__name__}")
        budget = check_number(owner, "budget", budget)
        pair_samples = check_int(owner, "pair_samples", pair_samples, minimum=0)
        seed = check_seed(owner, "seed", seed)
        backend = _numba.check_backend(owner, backend)
        if isinstance(package_dirs, (str, os.PathLike)):
            package_dirs = (package_dirs,)
        tree = read_tree(Path(urdf), tuple(Path(d) for d in package_dirs))
        steps = robot.step_names
        missing = [s for s in steps if s not in tree.joints]
        if missing:
            raise ValueError(
                f"{owner}: the URDF {str(urdf)!r} lacks the robot's joints {missing}: is it the robot's URDF?"
            )
        base = tree.joints[steps[0]].parent
        chain = {base: 0, **{tree.joints[s].child: i + 1 for i, s in enumerate(steps)}}
        anchors = _anchors(tree, chain, base, {tree.joints[s].name for s in steps})
        links = tuple(k for k in tree.links if k in tree.shapes and k in anchors)
        covers = {k: cover_shapes(tree.shapes[k], budget) for k in links}
        state = {
            "budget": budget, "backend": backend, "links": links,
            "spheres": {k: c.spheres for k, c in covers.items()},
            "inflation": {k: c.inflation for k, c in covers.items()},
            "anchors": anchors,
            "parents": {k: (tree.by_child[k].parent if k in tree.by_child else None) for k in tree.links},
            "pairs": [], "disabled": [],
        }
        model = cls(robot, state)
        if srdf is not None:
            disabled = read_srdf(srdf, tree.links)
        else:
            model.pairs_ = tuple((a, b) for i, a in enumerate(sorted(links)) for b in sorted(links)[i + 1:])
            model._changed()
            disabled = generate_pairs(model, pair_samples, seed or 0)
        every = [tuple(sorted((a, b))) for i, a in enumerate(links) for b in links[i + 1:]]
        # Links joined by a joint touch by design: left out even where an SRDF forgets them (the UR5's ee_link).
        disabled = {**{p: "adjacent" for p in adjacent_pairs(links, model.parents_)}, **disabled}
        model.disabled_ = {p: r for p, r in disabled.items() if p[0] in links and p[1] in links}
        model.pairs_ = tuple(sorted(p for p in every if p not in model.disabled_))
        model._changed()
        return model

    def attach(self, link: str, spheres, *, disable=()) -> CollisionModel:
        """Add spheres (a gripper, a held object) to ``link``, in its frame; returns the model.

        A link that had no spheres becomes a collision link, checked against every other link but its nearest
        ancestor and descendants with spheres (``"adjacent"``) and those named in ``disable`` (``"attached"``).

        Args:
            link: A link of the URDF (on the chain or riding on it).
            spheres: ``[K, 4]`` centres (m, link frame) and radii.
            disable: Links the new spheres are never checked against (a link they touch by design).

        Raises:
            ValueError: For an unknown link, a wrong shape, NaN or inf, or a negative radius.
        """
        owner = "CollisionModel.attach"
        if link not in self.anchors_:
            raise ValueError(f"{owner}: link {link!r} is not a link of {self.robot.name!r} that moves with its chain")
        s = np.asarray(spheres.detach().cpu() if isinstance(spheres, Tensor) else spheres, dtype=np.float64)
        if s.ndim != 2 or s.shape[1] != 4:
            raise ValueError(f"{owner}: spheres must have shape [K, 4], got {tuple(s.shape)}")
        if not np.isfinite(s).all():
            raise ValueError(f"{owner}: spheres must be finite, got NaN or inf")
        if (s[:, 3] < 0).any():
            raise ValueError(f"{owner}: sphere radii must be >= 0, got {s[:, 3].min()}")
        unknown = [d for d in disable if d not in self.anchors_]
        if unknown:
            raise ValueError(f"{owner}: disable names links {unknown} that {self.robot.name!r} lacks")
        if link in self.spheres_:
            self.spheres_[link] = np.vstack((self.spheres_[link], s))
        else:
            self.spheres_[link] = s
            self.link_names_ = (*self.link_names_, link)
            adjacent = adjacent_pairs(self.link_names_, self.parents_)
            for other in self.link_names_[:-1]:
                p = tuple(sorted((link, other)))
                if p in adjacent:
                    self.disabled_[p] = "adjacent"
                elif other in disable:
                    self.disabled_[p] = "attached"
                else:
                    self.pairs_ = (*self.pairs_, p)
            self.pairs_ = tuple(sorted(self.pairs_))
        self._changed()
        return self

    # ----------------------------------------------------------------- state
    def to_dict(self) -> dict:
        """Everything the model holds, as plain Python (lists, floats, strings), for a solver's file and digest."""
        return {
            "format": FORMAT, "robot": self.robot.name, "step_names": list(self.robot.step_names),
            "budget": self.budget, "backend": self.backend, "links": list(self.link_names_),
            "spheres": {k: v.tolist() for k, v in self.spheres_.items()},
            "inflation": dict(self.inflation_),
            "anchors": {k: [f, rel.tolist()] for k, (f, rel) in self.anchors_.items()},
            "parents": dict(self.parents_),
            "pairs": [list(p) for p in self.pairs_],
            "disabled": [[a, b, r] for (a, b), r in sorted(self.disabled_.items())],
        }

    @classmethod
    def from_dict(cls, robot: Robot, state: dict) -> CollisionModel:
        """The model :meth:`to_dict` wrote, for ``robot``.

        Raises:
            ValueError: If ``state`` is not such a dict, or was written for another robot (name or chain).
        """
        if not isinstance(state, dict) or state.get("format") != FORMAT:
            raise ValueError(f"CollisionModel.from_dict: state must be a dict of format {FORMAT!r}")
        if state["robot"] != robot.name or list(state["step_names"]) != list(robot.step_names):
            raise ValueError(
                f"CollisionModel.from_dict: the state was written for robot {state['robot']!r} with joints "
                f"{state['step_names']}, got {robot.name!r} with {list(robot.step_names)}"
            )
        return cls(robot, state)

    def _changed(self) -> None:
        self._arrays = {}
        self._record = None
        link_index = {k: i for i, k in enumerate(self.link_names_)}
        local, frame, link, start, bound, link_frame = [], [], [], [0], [], []
        for name in self.link_names_:
            f, rel = self.anchors_[name]
            s = self.spheres_[name]
            c = s[:, :3] @ rel[:3, :3].T + rel[:3, 3]
            local.append(np.hstack((c, s[:, 3:])))
            frame += [f] * len(s)
            link += [link_index[name]] * len(s)
            start.append(start[-1] + len(s))
            centre = c.mean(0) if len(c) else np.zeros(3)
            radius = (np.linalg.norm(c - centre, axis=1) + s[:, 3]).max() * (1 + 1e-12) if len(c) else 0.0
            bound.append(np.append(centre, radius))
            link_frame.append(f)
        self._local = np.vstack(local) if local else np.zeros((0, 4))
        self._frame = np.array(frame, dtype=np.int64)
        self._link = np.array(link, dtype=np.int64)
        self._start = np.array(start, dtype=np.int64)
        self._bound = np.array(bound).reshape(-1, 4)
        self._link_frame = np.array(link_frame, dtype=np.int64)
        pairs = [[link_index[a], link_index[b]] for a, b in self.pairs_]
        self._pair_index = np.array(pairs, dtype=np.int64).reshape(-1, 2)

    def _tensors(self, dtype: torch.dtype, device: torch.device, pairs: np.ndarray | None = None) -> _torch.Arrays:
        key = (dtype, device)
        if pairs is None and key in self._arrays:
            return self._arrays[key]
        origins, joint, axis, prismatic = self.robot.serial_chain_arrays()
        use = self._pair_index if pairs is None else pairs
        ii, jj = [], []
        for a, b in use:
            i, j = np.meshgrid(np.arange(self._start[a], self._start[a + 1]),
                               np.arange(self._start[b], self._start[b + 1]), indexing="ij")
            ii.append(i.ravel())
            jj.append(j.ravel())
        f = {"dtype": dtype, "device": device}
        i64 = {"dtype": torch.int64, "device": device}
        arrays = _torch.Arrays(
            origins=torch.as_tensor(np.array(origins), **f), joint=tuple(int(j) for j in joint),
            axis=torch.as_tensor(np.array(axis), **f), prismatic=tuple(bool(p) for p in prismatic),
            local=torch.as_tensor(self._local, **f), frame=torch.as_tensor(self._frame, **i64),
            link=torch.as_tensor(self._link, **i64),
            pair_i=torch.as_tensor(np.concatenate(ii) if ii else np.zeros(0, np.int64), **i64),
            pair_j=torch.as_tensor(np.concatenate(jj) if jj else np.zeros(0, np.int64), **i64),
        )
        if pairs is None:
            self._arrays[key] = arrays
        return arrays

    def _compiled_model(self, pairs: np.ndarray | None = None):
        from torchik.collision import _compiled

        if pairs is None and self._record is not None:
            return self._record
        origins, joint, axis, prismatic = self.robot.serial_chain_arrays()
        record = _compiled.Model(
            origins=np.ascontiguousarray(origins), joint=np.ascontiguousarray(joint), axis=np.ascontiguousarray(axis),
            prismatic=np.ascontiguousarray(prismatic), local=self._local, frame=self._frame, start=self._start,
            link_frame=self._link_frame, bound=self._bound,
            pairs=self._pair_index if pairs is None else np.ascontiguousarray(pairs, dtype=np.int64).reshape(-1, 2),
        )
        if pairs is None:
            self._record = record
        return record

    # ----------------------------------------------------------------- queries
    def _check(self, method: str, theta: Tensor, scene: Scene | None) -> None:
        owner = f"CollisionModel.{method}"
        if not isinstance(theta, Tensor) or not theta.is_floating_point():
            raise TypeError(f"{owner}: theta must be a floating-point torch.Tensor, got "
                            f"{theta.dtype if isinstance(theta, Tensor) else type(theta).__name__}")
        if theta.ndim == 0 or theta.shape[-1] != self.robot.dof:
            raise ValueError(f"{owner}: theta must have shape [..., {self.robot.dof}], got {tuple(theta.shape)}")
        if not bool(torch.isfinite(theta).all()):
            raise ValueError(f"{owner}: theta must be finite, got NaN or inf")
        if scene is not None:
            if not isinstance(scene, Scene):
                raise TypeError(f"{owner}: scene must be a torchik.collision.Scene, got {type(scene).__name__}")
            if scene.dtype != theta.dtype or scene.device != theta.device:
                raise ValueError(
                    f"{owner}: scene has dtype {scene.dtype} on {scene.device}, theta {theta.dtype} on "
                    f"{theta.device}: use scene.to(theta.device, theta.dtype)"
                )

    def _use_compiled(self, theta: Tensor) -> bool:
        if self.backend == "torch":
            return False
        if self.backend == "compiled":
            if theta.device.type != "cpu":
                raise ValueError(f"CollisionModel: backend 'compiled' runs on the CPU, got theta on {theta.device}")
            return True
        grad = torch.is_grad_enabled() and theta.requires_grad
        return _numba.ENV_ENABLED and theta.dtype == torch.float64 and theta.device.type == "cpu" and not grad

    def _run(self, theta: Tensor, scene: Scene | None, collide: bool, margin: float, compiled: bool | None = None):
        """(distance, link, other) of ``theta [..., dof]``, each ``[...]``; ``compiled=False`` forces the torch
        backend (autograd)."""
        lead = theta.shape[:-1]
        flat = theta.reshape(-1, self.robot.dof)
        links = len(self.link_names_)
        if self._use_compiled(theta) if compiled is None else compiled:
            from torchik.collision import _compiled

            ob = _obstacles(scene)
            d = np.empty(len(flat))
            a = np.empty(len(flat), dtype=np.int64)
            o = np.empty(len(flat), dtype=np.int64)
            x = np.ascontiguousarray(flat.detach().numpy(), dtype=np.float64)
            _numba.set_threads()
            with _numba.keep_torch_threads():
                _compiled.query(x, self._compiled_model(), ob, collide, margin, d, a, o)
            out = (torch.from_numpy(d), torch.from_numpy(a), torch.from_numpy(o))
        else:
            arrays = self._tensors(theta.dtype, theta.device)
            width = max(1, len(arrays.pair_i) + len(arrays.local) * (0 if scene is None else _scene_size(scene)))
            parts = []
            for chunk in flat.split(max(1, _CHUNK // width)):
                d, link, other = _torch.distances(arrays, scene, _torch.world_spheres(arrays, chunk), links)
                if d.shape[1] == 0:
                    parts.append((chunk.new_full((len(chunk),), math.inf), link.new_full((len(chunk),), -1),
                                  link.new_full((len(chunk),), -1)))
                    continue
                best, at = d.min(1)
                parts.append((best, link[at], other[at]))
            out = tuple(torch.cat(p) for p in zip(*parts))
        return tuple(t.reshape(lead) for t in out)

    def distance(self, theta: Tensor, scene: Scene | None = None) -> Tensor:
        """Signed clearance (m; negative: penetration) between the covers of the checked link pairs and between
        the covers and the scene's obstacles: never more than the meshes' true clearance.

        Args:
            theta: Joint values.
            scene: Obstacles in the base frame, in ``theta``'s dtype and device; None: self-collision only.

        Returns:
            The smallest signed distance, ``inf`` when nothing is checked. Differentiable in ``theta`` on the
            torch backend (the gradient is finite at contact).

        Shape:
            - theta: ``[..., dof]``
            - output: ``[...]``

        Raises:
            TypeError: If ``theta`` is not a floating-point tensor or ``scene`` not a :class:`Scene`.
            ValueError: For a wrong shape, NaN or inf in ``theta``, or a scene of another dtype or device.
        """
        self._check("distance", theta, scene)
        return self._run(theta, scene, False, 0.0)[0]

    def clearance_gradient(self, theta: Tensor, scene: Scene | None = None) -> tuple[Tensor, Tensor]:
        """The clearance and its gradient with respect to ``theta``, on the torch backend whatever ``backend`` is.

        Returns:
            ``(distance [...], gradient [..., dof])``; the gradient is 0 where nothing is checked.

        Raises:
            TypeError, ValueError: As :meth:`distance`.
        """
        self._check("clearance_gradient", theta, scene)
        with torch.enable_grad():
            x = theta.detach().clone().requires_grad_(True)
            d = self._run(x, scene, False, 0.0, compiled=False)[0]
            finite = torch.isfinite(d)
            if not bool(finite.any()):
                return d.detach(), torch.zeros_like(x)
            (grad,) = torch.autograd.grad(torch.where(finite, d, 0.0).sum(), x)
        return d.detach(), grad

    def in_collision(self, theta: Tensor, scene: Scene | None = None, margin: float = 0.0) -> Tensor:
        """Whether the clearance is at most ``margin`` (m): ``distance(theta, scene) <= margin``.

        Shape:
            - theta: ``[..., dof]``
            - output: ``[...]`` bool

        Raises:
            TypeError, ValueError: As :meth:`distance`; ValueError also for a negative or non-finite margin.
        """
        self._check("in_collision", theta, scene)
        margin = check_number("CollisionModel.in_collision", "margin", margin, positive=False)
        if self._use_compiled(theta):
            return self._run(theta, scene, True, margin)[0] <= margin
        return self._run(theta, scene, False, 0.0)[0] <= margin

    def closest(self, theta: Tensor, scene: Scene | None = None) -> Closest:
        """The clearance and the pair that holds it (see :class:`Closest`).

        Shape:
            - theta: ``[..., dof]``
            - output fields: ``[...]``

        Raises:
            TypeError, ValueError: As :meth:`distance`.
        """
        self._check("closest", theta, scene)
        d, a, o = self._run(theta, scene, False, 0.0)
        return Closest(d, a, o, self.link_names_ + (() if scene is None else scene.names))

    def _pair_collisions(self, theta: Tensor, pairs: list[tuple[str, str]]) -> Tensor:
        """``[B, P]`` bool: whether each link pair's covers overlap (distance <= 0) at each row of ``theta``."""
        index = {k: i for i, k in enumerate(self.link_names_)}
        out = torch.zeros(len(theta), len(pairs), dtype=torch.bool)
        for p, (a, b) in enumerate(pairs):
            one = np.array([[index[a], index[b]]], dtype=np.int64)
            if self.backend != "torch" and _numba.ENV_ENABLED:
                from torchik.collision import _compiled

                d = np.empty(len(theta))
                i = np.empty(len(theta), dtype=np.int64)
                x = np.ascontiguousarray(theta.numpy(), dtype=np.float64)
                _numba.set_threads()
                with _numba.keep_torch_threads():
                    _compiled.query(x, self._compiled_model(one), _obstacles(None), True, 0.0, d, i, i.copy())
                out[:, p] = torch.from_numpy(d <= 0)
            else:
                arrays = self._tensors(torch.float64, torch.device("cpu"), one)
                width = max(1, len(arrays.pair_i))
                for s in range(0, len(theta), max(1, _CHUNK // width)):
                    chunk = theta[s:s + max(1, _CHUNK // width)]
                    d, _, _ = _torch.distances(arrays, None, _torch.world_spheres(arrays, chunk), len(index))
                    out[s:s + len(chunk), p] = d.amin(1) <= 0
        return out


def _scene_size(scene: Scene) -> int:
    return len(scene.spheres) + len(scene.capsules) + len(scene.box_pos) + len(scene.halfspaces)


def _obstacles(scene: Scene | None):
    from torchik.collision import _compiled

    if scene is None:
        scene = _EMPTY
    arr = {}
    for name in _compiled.Obstacles._fields:
        t = getattr(scene, name).detach().cpu()
        arr[name] = np.ascontiguousarray(t.numpy(), dtype=np.float64 if t.is_floating_point() else np.int64)
    return _compiled.Obstacles(**arr)


_EMPTY = Scene()


def _anchors(tree, chain: dict[str, int], base: str, chain_joints: set[str]) -> dict[str, tuple[int, np.ndarray]]:
    """``{link: (frame, rel [4, 4])}``: the chain frame each link moves with and its pose in that frame.

    The off-chain joints are held at 0 clamped into their limits (a mimic joint follows its leader).
    """
    held: dict[str, float] = {}

    def value(joint) -> float:
        if joint.name in chain_joints or joint.kind == "fixed":
            return 0.0
        if joint.name not in held:
            if joint.mimic is not None and joint.mimic[0] in tree.joints:
                leader = tree.joints[joint.mimic[0]]
                held[joint.name] = joint.mimic[1] * value(leader) + joint.mimic[2]
            else:
                held[joint.name] = 0.0 if joint.kind == "continuous" else min(max(0.0, joint.lower), joint.upper)
        return held[joint.name]

    world: dict[str, np.ndarray] = {}

    def pose(link: str) -> np.ndarray:
        if link not in world:
            j = tree.by_child.get(link)
            world[link] = (np.eye(4) if j is None
                           else pose(j.parent) @ j.origin @ _joint_motion(j.kind, j.axis, value(j)))
        return world[link]

    def root(link: str) -> str:
        while link in tree.by_child:
            link = tree.by_child[link].parent
        return link

    home = root(base)
    out = {}
    for link in tree.links:
        if root(link) != home:
            continue
        up = link
        while up not in chain and up in tree.by_child:
            up = tree.by_child[up].parent
        anchor = up if up in chain else base
        out[link] = (chain[anchor], np.linalg.inv(pose(anchor)) @ pose(link))
    return out
