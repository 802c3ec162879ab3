"""Solver files of :class:`~torchik.ik.PoseIK`: the format, the chain a solver was fitted for, digests, save and load.

A file (``torch.save`` of a dict, read back with ``weights_only=True``) holds the format name (:data:`FORMAT`), the
robot's name, the chain description (:func:`chain_description`) and the seed tables (:data:`TABLES`), each with a
SHA-256 digest, and the settings, seed, prototypes and samples of the solver; a solver with a collision model also
holds it (``collision``, :meth:`torchik.collision.CollisionModel.to_dict`) and its digest (``collision_digest``).
:func:`load` checks every part and refuses a file fitted for another chain, naming what differs.

Formats: ``torchik.PoseIK/5`` (written) also holds the sibling table that ``fit`` builds (:data:`SIBLINGS`, what
``near``, ``solve_path`` and ``solve_all`` read), among the tensors and so under ``tensor_digest``.
``torchik.PoseIK/4`` (read) has no sibling table; it adds to ``/3`` ``state_digest``, a digest of everything else that
changes an answer (the settings, the seed, prototypes, samples, the robot's name and the collision digest), so an
edited setting is refused (in ``/5`` too). ``torchik.PoseIK/3`` (read) holds the tables that ``fit`` builds but the
sibling table. ``torchik.PoseIK/2`` (read) held the sibling table where the first ``solve_all`` or ``near`` call had
built it, and its seed maps (``sibling_map``, never read): its digests are checked over everything it holds,
``sibling_map`` is then dropped and the sibling table kept. A file without a sibling table loads with
``Saved.siblings`` None (:meth:`torchik.ik.PoseIK.load` then builds it, and says so).
"""

from __future__ import annotations

import hashlib
import math
import os
from typing import NamedTuple

import numpy as np
import torch
from torch import Tensor

from torchik._io import check_output_path, write_torch
from torchik.ik.spec import IKSettings
from torchik.robots import Robot

__all__ = ["FORMAT", "SIBLINGS", "TABLES", "Saved", "chain_description", "chain_difference", "digest", "load", "save"]

FORMAT = "torchik.PoseIK/5"
"""The format :func:`save` writes."""
TABLES = ("feature", "theta", "pose", "rank_map", "seed_map", "centres", "radius", "start", "restarts")
"""The seed tables a file holds (the fields of :class:`torchik.ik._torch.Tables` that ``fit`` builds)."""
SIBLINGS = ("sibling", "sibling_ok")
"""The sibling table a ``/5`` file holds (``[Q, S, dof]`` float64 and ``[Q, S]`` bool; S = 0 where the settings build
none)."""

_FORMAT_4 = "torchik.PoseIK/4"
_FORMAT_3 = "torchik.PoseIK/3"
_FORMAT_2 = "torchik.PoseIK/2"
_READ = (FORMAT, _FORMAT_4, _FORMAT_3, _FORMAT_2)
_DIGESTED = (FORMAT, _FORMAT_4)  # the formats with a state digest
_SIBLINGS_2 = ("sibling", "sibling_ok", "sibling_map")


class Saved(NamedTuple):
    """What a solver file holds besides its chain: the solver's state.

    Attributes:
        tables: :data:`TABLES` by name (float64 or int64 CPU tensors).
        settings: The solver's settings.
        seed: The solver's seed.
        prototypes: The ``prototypes`` argument (None: the default).
        samples: The ``samples`` argument (None: the default).
        siblings: The sibling table ``(sibling [Q, S, dof], sibling_ok [Q, S])`` (S may be 0: none wanted), or None
            for a file that holds none (``/3``, ``/4``, a ``/2`` file saved before its table was built).
        collision: The solver's collision model (:meth:`torchik.collision.CollisionModel.to_dict`), else None.
    """

    tables: dict
    settings: IKSettings
    seed: int
    prototypes: int | None
    samples: int | None
    siblings: tuple[Tensor, Tensor] | None = None
    collision: dict | None = None


def chain_description(robot: Robot) -> dict:
    """What a saved solver must match: joint types, names, axes, origins, limits and the end links. A chain whose
    mimic joints the chain arrays cannot express (:attr:`Robot.exports_serial_chain` False) is recorded by its
    couplings and its poses at 16 fixed configurations instead of its origins and axes."""
    if not robot.exports_serial_chain:
        lower, upper = robot.joint_limits.detach().to(device="cpu", dtype=torch.float64).unbind(-1)
        lower, upper = lower.clamp(min=-math.pi), upper.clamp(max=math.pi)
        probe = lower + (upper - lower) * torch.rand(16, robot.dof, generator=torch.Generator().manual_seed(0),
                                                     dtype=torch.float64)
        return {
            "joint_names": list(robot.joint_names),
            "joint_types": list(robot.joint_types),
            "mimic": [(m.name, m.leader, float(m.multiplier), float(m.offset)) for m in robot.mimic],
            "probe_poses": robot.fk_pose(probe.to(robot.device)).detach().cpu().to(torch.float64),
            "limits": robot.joint_limits.detach().to(device="cpu", dtype=torch.float64).clone(),
            "base_link": getattr(robot, "base_link", None),
            "end_link": getattr(robot, "end_link", None),
        }
    origins, joint, axis, prismatic = robot.serial_chain_arrays()
    return {
        "joint_names": list(robot.joint_names),
        "joint_types": list(robot.joint_types),
        "origins": torch.from_numpy(np.array(origins)),
        "steps": torch.from_numpy(np.array(joint)),
        "axes": torch.from_numpy(np.array(axis)),
        "limits": robot.joint_limits.detach().to(device="cpu", dtype=torch.float64).clone(),
        "base_link": getattr(robot, "base_link", None),
        "end_link": getattr(robot, "end_link", None),
    }


def digest(items: dict) -> str:
    """SHA-256 of a dict of tensors and plain values, in key order (dtype, shape and bytes of each tensor)."""
    h = hashlib.sha256()
    for key in sorted(items):
        value = items[key]
        h.update(key.encode())
        if isinstance(value, Tensor):
            h.update(str(value.dtype).encode() + str(tuple(value.shape)).encode())
            h.update(value.detach().cpu().contiguous().numpy().tobytes())
        else:
            h.update(repr(value).encode())
    return h.hexdigest()


def chain_difference(saved: dict, robot: Robot) -> str | None:
    """What differs between a saved chain description and ``robot`` (None when they match)."""
    now = chain_description(robot)
    if saved["joint_types"] != now["joint_types"]:
        return f"joint types {saved['joint_types']} != {now['joint_types']}"
    if saved["joint_names"] != now["joint_names"]:
        return f"joint names {saved['joint_names']} != {now['joint_names']}"
    if ("mimic" in saved) != ("mimic" in now) or saved.get("mimic") != now.get("mimic"):
        return f"mimic joints {saved.get('mimic', [])} != {now.get('mimic', [])}"
    for key, what in (("steps", "chain structure (fixed and moving joints)"), ("axes", "joint axes"),
                      ("origins", "joint origins"), ("probe_poses", "poses at the recorded configurations"),
                      ("limits", "joint limits")):
        if key not in now:
            continue
        a, b = saved[key], now[key]
        if a.shape != b.shape:
            return f"{what}: shape {tuple(a.shape)} != {tuple(b.shape)}"
        gap = float((a.double() - b.double()).abs().max()) if a.numel() else 0.0
        if gap > 1e-12:
            return f"{what} differ by up to {gap:.3g}"
    for key in ("base_link", "end_link"):
        if saved.get(key) is not None and now.get(key) is not None and saved[key] != now[key]:
            return f"{key} {saved[key]!r} != {now[key]!r}"
    return None


def save(path: str | os.PathLike, robot: Robot, state: Saved, *, overwrite: bool, owner: str = "PoseIK.save") -> None:
    """Write ``state`` of a solver fitted for ``robot`` (the geometric chain) to ``path`` atomically.

    Raises:
        ValueError: For a directory, a missing folder, an existing file without ``overwrite``, or an unwritable
            location.
    """
    target = check_output_path(path, overwrite, owner)
    if state.siblings is None:
        raise ValueError(f"{owner}: the solver has no sibling table to save (fit it first)")
    tensors = {n: state.tables[n].detach().cpu() for n in TABLES}
    tensors.update({n: t.detach().cpu().contiguous() for n, t in zip(SIBLINGS, state.siblings)})
    chain = chain_description(robot)
    contents = {
        "format": FORMAT,
        "robot": robot.name,
        "chain": chain,
        "chain_digest": digest(chain),
        "tensors": tensors,
        "tensor_digest": digest(tensors),
        "settings": state.settings.to_dict(),
        "seed": state.seed,
        "prototypes": state.prototypes,
        "samples": state.samples,
        **({} if state.collision is None else {"collision": state.collision,
                                               "collision_digest": digest({"collision": state.collision})}),
    }
    contents["state_digest"] = _state_digest(contents)
    write_torch(target, contents, owner=owner)


def load(path: str | os.PathLike, robot: Robot, owner: str = "PoseIK.load") -> Saved:
    """Read and check a solver file written for ``robot`` (the geometric chain); see the module's formats.

    Raises:
        ValueError: If the file is unreadable, not a saved solver, of an unknown format, corrupted (digest mismatch,
            missing or malformed fields, non-finite tensors, inconsistent shapes) or fitted for another chain (the
            message names what differs).
    """
    where = str(path)
    try:
        state = torch.load(path, weights_only=True, map_location="cpu")
    except Exception as err:  # missing file, not a torch file, a pickle that needs code, a truncated file
        raise ValueError(f"{owner}: cannot read a saved solver from {where!r}: {err}") from err
    if not isinstance(state, dict) or not str(state.get("format", "")).startswith("torchik."):
        raise ValueError(f"{owner}: {where!r} is not a solver written by PoseIK.save")
    if state["format"] not in _READ:
        raise ValueError(
            f"{owner}: {where!r} has format {state['format']!r}; this torchik reads {', '.join(map(repr, _READ))}. "
            "Fit the solver again (PoseIK(robot).fit().save(path) or torchik ik fit)"
        )
    for key, kind in (("chain", dict), ("tensors", dict), ("settings", dict), ("chain_digest", str),
                      ("tensor_digest", str), ("seed", int)):
        if not isinstance(state.get(key), kind):
            raise ValueError(f"{owner}: {where!r} is corrupted: field {key!r} is missing or not a {kind.__name__}")
    chain, tensors = state["chain"], state["tensors"]
    if digest(chain) != state["chain_digest"] or digest(tensors) != state["tensor_digest"]:
        raise ValueError(f"{owner}: {where!r} is corrupted: its digest does not match its contents")
    if state["format"] in _DIGESTED and state.get("state_digest") != _state_digest(state):
        raise ValueError(
            f"{owner}: {where!r} is corrupted: its settings, seed, prototypes, samples or robot name do not match "
            "its state digest (was the file edited? fit and save the solver again)"
        )
    collision = state.get("collision")
    if ("collision" in state or "collision_digest" in state) and (
        not isinstance(collision, dict) or state.get("collision_digest") != digest({"collision": collision})
    ):
        raise ValueError(f"{owner}: {where!r} is corrupted: its collision model does not match its digest")
    names = TABLES + {FORMAT: SIBLINGS, _FORMAT_2: _SIBLINGS_2}.get(state["format"], ())
    missing = [n for n in names if not isinstance(tensors.get(n), Tensor)]
    if missing:
        raise ValueError(f"{owner}: {where!r} is corrupted: tensors {missing} are missing")
    for n in names:
        if tensors[n].is_floating_point() and not bool(torch.isfinite(tensors[n]).all()):
            raise ValueError(f"{owner}: {where!r} is corrupted: tensor {n!r} has NaN or inf")
    diff = chain_difference(chain, robot)
    if diff is not None:
        raise ValueError(f"{owner}: {where!r} was fitted for another arm ({state.get('robot')!r}) than {robot.name!r}: {diff}")
    try:
        settings = IKSettings(**state["settings"])
    except (TypeError, ValueError) as err:
        raise ValueError(f"{owner}: {where!r} has invalid settings: {err}") from err
    if not _shapes_ok(tensors, robot.dof):
        raise ValueError(f"{owner}: {where!r} is corrupted: its tables have inconsistent shapes")
    siblings = None
    if state["format"] in (FORMAT, _FORMAT_2):
        sibling, ok = tensors["sibling"], tensors["sibling_ok"]
        q = tensors["theta"].shape[0]
        if not (sibling.ndim == 3 and sibling.shape[::2] == (q, robot.dof) and ok.shape == sibling.shape[:2]
                and ok.dtype == torch.bool and sibling.dtype == torch.float64):
            raise ValueError(f"{owner}: {where!r} is corrupted: its sibling table has inconsistent shapes")
        if state["format"] == FORMAT and sibling.shape[1] not in (0, settings.siblings):
            raise ValueError(f"{owner}: {where!r} is corrupted: its sibling table has {sibling.shape[1]} slots, its "
                             f"settings {settings.siblings}")
        # a /2 file saved before its first solve_all or near call holds an empty table: none built
        siblings = (sibling, ok) if sibling.shape[1] or state["format"] == FORMAT else None
    return Saved({n: tensors[n] for n in TABLES}, settings, state["seed"], state.get("prototypes"),
                 state.get("samples"), siblings, collision)


def _state_digest(state: dict) -> str:
    """The digest of a file's fields besides the chain and the tables that change an answer."""
    settings = state.get("settings")
    items = {f"settings.{k}": v for k, v in settings.items()} if isinstance(settings, dict) else {"settings": settings}
    for key in ("robot", "seed", "prototypes", "samples", "collision_digest"):
        items[key] = state.get(key)
    return digest(items)


def _shapes_ok(t: dict, dof: int) -> bool:
    q = t["feature"].shape[0]
    return (
        t["feature"].shape == (q, 9) and t["theta"].shape == (q, dof) and t["pose"].shape == (q, 3, 4)
        and t["rank_map"].shape == (q, dof, 6) and t["seed_map"].shape == (q, dof, 6) and t["restarts"].ndim == 2
        and t["restarts"].shape[1] == dof and t["start"].ndim == 1 and t["centres"].shape == (t["start"].shape[0] - 1, 9)
    )
