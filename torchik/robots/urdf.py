"""URDF loading: the safe XML parse, the checks, the serial path from the base link to the end link, and the
float64 pytorch-kinematics chain that :class:`~torchik.robots.Robot` reads its kinematics from.

This is the only module of torchik that imports ``pytorch_kinematics``, ``yourdfpy`` and ``lxml``, lazily inside
the functions (pytorch-kinematics imports matplotlib and takes seconds to import), so ``import torchik.robots``
stays light.

:func:`_build_chain` replaces the float32 origins and axes that pytorch-kinematics parses with the float64 ones that
yourdfpy parses, so float64 forward kinematics is exact to rounding.
"""

from __future__ import annotations

import contextlib
import importlib.resources
import io
import logging
import math
import os
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import torch

from torchik._checks import check_float_dtype, resolve_device, warn
from torchik.robots.closed_form import END_LINK, IK_SOLVERS, ORIENTATION, BUILTIN_ROBOTS
from torchik.robots.robot import MimicJoint, Robot

if TYPE_CHECKING:
    import pytorch_kinematics as pk
    import yourdfpy

__all__ = [
    "JOINT_TYPES", "SHIPPED_ROBOTS", "builtin_urdf_path", "load_robot", "parse_urdf_xml", "robot_from_urdf_text", "set_joint_origins",
]

SHIPPED_ROBOTS: tuple[str, ...] = (*BUILTIN_ROBOTS, "ur5", "iiwa14")
"""The arms whose URDF ships in ``torchik/urdf``, loadable by name from any working directory: the built-ins of the
study (:data:`BUILTIN_ROBOTS`, with closed-form IK) and two industrial arms (Universal Robots UR5, KUKA LBR iiwa 14)."""

JOINT_TYPES: tuple[str, ...] = ("revolute", "continuous", "prismatic")
"""The actuated joint types :func:`load_robot` supports (fixed joints are supported too; they are not actuated)."""


def builtin_urdf_path(name: str) -> Path:
    """Path of the URDF file shipped for a robot of :data:`SHIPPED_ROBOTS`.

    Args:
        name: One of :data:`SHIPPED_ROBOTS`.

    Returns:
        The file path inside the installed package.

    Raises:
        ValueError: If ``name`` is not a shipped robot.
    """
    if name not in SHIPPED_ROBOTS:
        raise ValueError(f"builtin_urdf_path: unknown robot {name!r}; expected one of {list(SHIPPED_ROBOTS)}")
    return Path(str(importlib.resources.files("torchik") / "urdf" / f"{name}.urdf"))


@contextlib.contextmanager
def _quiet():
    """Keep the parsers' prints and log records (yourdfpy, pytorch-kinematics) away from the user's terminal."""
    logger = logging.getLogger("yourdfpy")
    level = logger.level
    logger.setLevel(logging.CRITICAL + 1)
    try:
        # errstate: a non-finite origin, refused later, must not make numpy warn on its way there
        with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
            with np.errstate(all="ignore"):
                yield
    finally:
        logger.setLevel(level)


def _read_urdf(path: Path, data: bytes | None = None) -> bytes:
    """The kinematic part of the file (or of ``data``, the file's text, read from elsewhere): its ``<link>``
    names and ``<joint>`` elements, re-serialised.

    The file must parse as XML with a ``<robot>`` root and no entity declarations. Everything else (visuals,
    inertias, ``<gazebo>``, ``<transmission>``, ...) is dropped, so the parsers behind us never trip over it.
    """
    where = f"URDF file {str(path)!r}"
    if data is None:
        try:
            data = path.read_bytes()
        except OSError as err:
            raise ValueError(f"load_robot: cannot read {where}: {err}") from None
    root = parse_urdf_xml(data, path)
    for child in list(root):
        if child.tag == "link":
            for part in list(child):
                child.remove(part)
        elif child.tag != "joint":
            root.remove(child)
    from lxml import etree

    return etree.tostring(root)


def parse_urdf_xml(data: bytes, path: Path):
    """The ``<robot>`` element of a URDF's text (lxml), parsed safely: no entities, no network, no DTD.

    Raises:
        ValueError: If the text is not XML, declares entities or has another root; the message names ``path``.
    """
    from lxml import etree

    where = f"URDF file {str(path)!r}"
    # Entities are never expanded: external ones read other files (XXE), nested ones explode (entity bombs).
    parser = etree.XMLParser(resolve_entities=False, no_network=True, load_dtd=False, huge_tree=False)
    try:
        root = etree.fromstring(data, parser)
    except etree.XMLSyntaxError as err:
        raise ValueError(f"load_robot: {where} is not valid XML: {err}") from None
    dtd = root.getroottree().docinfo.internalDTD
    if dtd is not None and any(True for _ in dtd.iterentities()):
        raise ValueError(f"load_robot: {where} declares XML entities (<!ENTITY ...>), which torchik refuses")
    if not isinstance(root.tag, str) or etree.QName(root).localname != "robot":
        raise ValueError(f"load_robot: {where} has root element <{root.tag}>, expected <robot>")
    return root


def _parse_urdf(data: bytes, path: Path) -> yourdfpy.URDF:
    import yourdfpy

    try:
        with _quiet():
            return yourdfpy.URDF.load(io.BytesIO(data), build_scene_graph=False, load_meshes=False)
    except Exception as err:  # lxml, yourdfpy and OS errors all mean: this file is not a usable URDF
        raise ValueError(f"load_robot: cannot parse URDF file {str(path)!r}: {err}") from err


def _check_joints(model: yourdfpy.URDF, path: Path) -> None:
    """Refuse joints whose kinematics would be NaN or meaningless, naming the joint."""
    for joint in model.robot.joints:
        where = f"load_robot: joint {joint.name!r} of URDF file {str(path)!r}"
        if joint.origin is not None and not np.isfinite(np.asarray(joint.origin, dtype=np.float64)).all():
            raise ValueError(f"{where} has a non-finite <origin>")
        if joint.type not in JOINT_TYPES:
            continue
        if joint.axis is not None:
            axis = np.asarray(joint.axis, dtype=np.float64)
            if axis.shape != (3,) or not np.isfinite(axis).all() or np.linalg.norm(axis) < 1e-9:
                raise ValueError(f"{where} has axis {axis.tolist()}; it must be a finite, non-zero 3-vector")
        if joint.type != "continuous" and joint.limit is not None:
            lower, upper = joint.limit.lower, joint.limit.upper
            for value in (lower, upper):
                if value is not None and not math.isfinite(value):
                    raise ValueError(f"{where} has a non-finite limit: lower={lower}, upper={upper}")
            if lower is not None and upper is not None and lower > upper:
                raise ValueError(f"{where} has lower limit {lower} > upper limit {upper}")


def _serial_path(
    model: yourdfpy.URDF, path: Path, base_link: str | None, end_link: str | None
) -> tuple[str, str, list]:
    """Return (base link, end link, joints from the base link to the end link) or raise ValueError naming the file.

    A file may hold several trees (several root links, e.g. an unconnected sensor tree): the path is looked
    up in the tree that holds the requested links, and a request that no single tree answers is refused with
    the list of roots.
    """
    joints = list(model.robot.joints)
    links = [link.name for link in model.robot.links]
    where = f"URDF file {str(path)!r}"
    if not joints:
        raise ValueError(f"load_robot: {where} has no joints")
    by_child = {j.child: j for j in joints}
    parents = {j.parent for j in joints}
    roots = [name for name in links if name not in by_child]
    several = f" (it has {len(roots)} root links {roots})" if len(roots) > 1 else ""
    for name, value in (("base_link", base_link), ("end_link", end_link)):
        if value is not None and value not in links:
            raise ValueError(f"load_robot: {name} {value!r} not found in {where}; links are {links}")
    if end_link is None:
        leaves = [name for name in links if name in by_child and name not in parents]
        if base_link is not None:
            leaves = [name for name in leaves if base_link in _ancestors(name, by_child)]
        if len(leaves) != 1:
            below = "" if base_link is None else f" below base_link {base_link!r}"
            raise ValueError(
                f"load_robot: {where} has {len(leaves)} leaf links{below} {leaves}{several}; pass end_link"
            )
        end_link = leaves[0]
    chain = []
    link = end_link
    while link in by_child and link != base_link:
        joint = by_child[link]
        if joint in chain:
            raise ValueError(f"load_robot: {where} has a kinematic loop through {joint.name!r}")
        chain.append(joint)
        link = joint.parent
    chain.reverse()
    if base_link is not None and link != base_link:
        raise ValueError(
            f"load_robot: base_link {base_link!r} is not on the path from end_link {end_link!r} up to its root "
            f"link {link!r} in {where}{several}; the path passes through {[j.parent for j in reversed(chain)]}"
        )
    if not chain:
        which = "base_link" if base_link is not None else "the root link"
        raise ValueError(f"load_robot: end_link {end_link!r} of {where} is {which}; nothing moves between them")
    return link, end_link, chain


def _ancestors(link: str, by_child: dict) -> list[str]:
    """The links above ``link`` up to its root (stops at a loop)."""
    out: list[str] = []
    while link in by_child and by_child[link].parent not in out:
        link = by_child[link].parent
        out.append(link)
    return out


def _path_only(data: bytes, path_joints: list) -> bytes:
    """The kinematic XML of :func:`_read_urdf` reduced to the path's joints and links.

    pytorch-kinematics builds one tree, from the first root it meets; the path may lie in another tree of
    the file, so it is handed the path alone, whose root is the base link.
    """
    from lxml import etree

    root = etree.fromstring(data, etree.XMLParser(resolve_entities=False, no_network=True, load_dtd=False))
    names = {j.name for j in path_joints}
    links = {j.parent for j in path_joints} | {j.child for j in path_joints}
    for child in list(root):
        keep = child.get("name") in (names if child.tag == "joint" else links)
        if not keep:
            root.remove(child)
    return etree.tostring(root)


def _check_path_shape(path_joints: list, path: Path) -> None:
    """Warn about chains that are rarely what an IK model wants: a finger at the end, or more than 7 joints."""
    actuated = [j for j in path_joints if j.type != "fixed"]
    where = f"URDF file {str(path)!r}"
    # A finger: a prismatic joint after an arm and a wrist (three or more revolute joints); a SCARA's quill
    # after its two revolute joints is the arm's own axis.
    if actuated[-1].type == "prismatic" and sum(j.type != "prismatic" for j in actuated) >= 3:
        warn(
            f"load_robot: the chain of {where} ends in prismatic joint {actuated[-1].name!r} after revolute "
            f"joint {[j.name for j in actuated if j.type != 'prismatic'][-1]!r}: a gripper finger? Pass the "
            "wrist or tool link as end_link to leave the gripper out",
            UserWarning,
        )
    if len(actuated) > 7:
        warn(
            f"load_robot: the chain of {where} has {len(actuated)} actuated joints "
            f"{[j.name for j in actuated]}; more than 7 is unusual for one arm (a torso and two arms, or a "
            "mobile base?). Pass base_link and end_link to pick one arm",
            UserWarning,
        )


def _limits(joint) -> tuple[float, float]:
    # Continuous joints, and revolute joints whose limit is missing, get the one-turn window (-pi, pi).
    limit = joint.limit
    if joint.type == "continuous" or limit is None or limit.lower is None or limit.upper is None:
        return (-math.pi, math.pi)
    return (float(limit.lower), float(limit.upper))


def _check_path_joints(path_joints: list, path: Path) -> None:
    for joint in path_joints:
        where = f"load_robot: joint {joint.name!r} of URDF file {str(path)!r}"
        if joint.type not in (*JOINT_TYPES, "fixed"):
            raise ValueError(f"{where} has unsupported type {joint.type!r}; supported: {[*JOINT_TYPES, 'fixed']}")
        if joint.type == "prismatic" and (joint.limit is None or joint.limit.lower is None or joint.limit.upper is None):
            raise ValueError(f"{where} is prismatic without <limit lower=... upper=...>; its travel is needed")


def _couplings(model: yourdfpy.URDF, path_joints: list, path: Path) -> tuple[list, list[MimicJoint]]:
    """The independent joints that move the chain (each mimic joint's leader, resolved through mimics of mimics,
    in the order the chain first moves them) and the chain's mimic joints as :class:`MimicJoint` records.

    Raises:
        ValueError: For a mimic joint whose leader is missing, not actuated, or part of a mimic loop; a non-finite
            multiplier or offset; a continuous leader followed with a non-integer multiplier (its θ and θ + 2π would
            no longer be one configuration). The message names the file and the joint.
    """
    by_name = {j.name: j for j in model.robot.joints}
    independent: list = []
    mimic: list[MimicJoint] = []
    for joint in path_joints:
        if joint.type == "fixed":
            continue
        leader, multiplier, offset, seen = joint, 1.0, 0.0, [joint.name]
        while leader.mimic is not None:
            where = f"load_robot: joint {leader.name!r} of URDF file {str(path)!r}"
            m, o = leader.mimic.multiplier, leader.mimic.offset
            m, o = (1.0 if m is None else float(m)), (0.0 if o is None else float(o))
            if not (math.isfinite(m) and math.isfinite(o)):
                raise ValueError(f"{where} has a non-finite <mimic multiplier={m} offset={o}>")
            target = by_name.get(leader.mimic.joint)
            if target is None:
                raise ValueError(f"{where} mimics joint {leader.mimic.joint!r}, which is not in the file")
            if target.type not in JOINT_TYPES:
                raise ValueError(f"{where} mimics joint {target.name!r} of type {target.type!r}; it must be one of "
                                 f"{list(JOINT_TYPES)}")
            if target.name in seen:
                raise ValueError(f"{where} is part of a mimic loop {seen + [target.name]}")
            multiplier, offset = multiplier * m, multiplier * o + offset
            seen.append(target.name)
            leader = target
        if leader is not joint:
            if leader.type == "prismatic" and (leader.limit is None or leader.limit.lower is None
                                               or leader.limit.upper is None):
                raise ValueError(f"load_robot: joint {leader.name!r} of URDF file {str(path)!r} is prismatic without "
                                 f"<limit lower=... upper=...>; its travel is needed (mimic joint {joint.name!r})")
            if leader.type == "continuous" and multiplier != round(multiplier):
                raise ValueError(
                    f"load_robot: joint {joint.name!r} of URDF file {str(path)!r} follows continuous joint "
                    f"{leader.name!r} with multiplier {multiplier}: a turn of the leader would not be one "
                    "configuration; give the leader limits (type revolute)"
                )
            mimic.append(MimicJoint(joint.name, leader.name, multiplier, offset))
        if leader not in independent:
            independent.append(leader)
    return independent, mimic


def _coupled_limits(joint, mimic: list[MimicJoint], by_name: dict, path: Path) -> tuple[float, float]:
    """A leader's limits narrowed by those of its followers (``lo ≤ m q + o ≤ hi`` for each follower with limits)."""
    lower, upper = _limits(joint)
    if joint.type == "continuous":
        return lower, upper
    for m in mimic:
        follower = by_name[m.name]
        limit = follower.limit
        if m.leader != joint.name or follower.type == "continuous" or m.multiplier == 0 or limit is None:
            continue
        if limit.lower is None or limit.upper is None:
            continue
        a, b = sorted(((float(limit.lower) - m.offset) / m.multiplier, (float(limit.upper) - m.offset) / m.multiplier))
        lower, upper = max(lower, a), min(upper, b)
    if lower > upper:
        raise ValueError(
            f"load_robot: joint {joint.name!r} of URDF file {str(path)!r} has no value that keeps its mimic joints "
            f"{[m.name for m in mimic if m.leader == joint.name]} within their limits"
        )
    return lower, upper


def _reach(path_joints: list) -> float:
    total = 0.0
    for joint in path_joints:
        if joint.origin is not None:
            total += float(np.linalg.norm(np.asarray(joint.origin, dtype=np.float64)[:3, 3]))
        if joint.type == "prismatic":
            total += max(abs(float(joint.limit.lower)), abs(float(joint.limit.upper)))
    return total


def _build_chain(data: bytes, path_joints: list, end_link: str, path: Path) -> pk.SerialChain:
    import pytorch_kinematics as pk
    import pytorch_kinematics.transforms as pk_tf

    try:
        with _quiet():
            chain = pk.build_chain_from_urdf(_path_only(data, path_joints))
    except Exception as err:
        raise ValueError(f"load_robot: pytorch-kinematics cannot build URDF file {str(path)!r}: {err}") from err
    chain._root.to(dtype=torch.float64, device="cpu")
    for joint in path_joints:
        frame = chain.find_frame(joint.child)
        origin = np.eye(4) if joint.origin is None else np.asarray(joint.origin, dtype=np.float64)
        frame.joint.offset = pk_tf.Transform3d(matrix=torch.tensor(origin, dtype=torch.float64))
        frame.link.offset = None
        if joint.axis is not None:
            axis = torch.tensor(np.asarray(joint.axis, dtype=np.float64))
            frame.joint.axis = axis / axis.norm()
    serial = pk.SerialChain(chain, end_link, dtype=torch.float64)
    return serial.to(dtype=torch.float64)


def load_robot(
    name_or_path: str | os.PathLike,
    *,
    base_link: str | None = None,
    end_link: str | None = None,
    dtype: torch.dtype = torch.float64,
    device: torch.device | str = "cpu",
) -> Robot:
    """Load a built-in robot or any serial-chain URDF.

    The URDF's ``<robot name>`` becomes :attr:`Robot.name` as written; it is a label, never a path.

    Args:
        name_or_path: The name of a shipped arm (:data:`SHIPPED_ROBOTS`: ``"planar2r"``, ``"puma560"``, ``"hp6"``,
            ``"ur5"``, ``"iiwa14"``; a name wins over a file of that name) or the path of a URDF file.
        base_link: The link whose frame the kinematics is expressed in; the joints between it and
            ``end_link`` make the chain (e.g. one arm of a dual-arm torso, or the arm of a mobile
            manipulator without its base). Default: the root of the tree that holds ``end_link``.
        end_link: End-effector link; default ``"tool0"`` for the built-ins, else the only leaf link (below
            ``base_link`` when given). Closed-form IK is available for the built-ins with the default base
            and end links only.
        dtype: Floating-point dtype of ``joint_limits`` and ``orientation`` (computations follow their inputs).
        device: device of ``joint_limits`` and ``orientation``.

    Returns:
        The :class:`Robot`. Mimic joints on the chain follow their leaders (:attr:`Robot.mimic`): ``theta`` holds the
        independent joints only, and a leader's limits are narrowed to keep its mimic joints within theirs.

    Warns:
        UserWarning: When the chain ends in a prismatic joint after three or more revolute ones (a gripper
            finger) or has more than 7 actuated joints; the message names the joints.

    Raises:
        TypeError: For arguments of the wrong type.
        ValueError: If the name is neither a shipped robot nor an existing file, the file is not valid XML or
            declares XML entities, the URDF is malformed (a joint with a zero or non-finite axis, a non-finite
            origin, non-finite limits or lower > upper, an unsupported joint on the chain, a mimic joint whose
            leader is missing or not actuated, a mimic loop, a continuous leader followed with a non-integer
            multiplier, limits that leave a leader no value within its mimic joints' limits), the end
            or base link is missing, ``base_link`` is not above ``end_link`` in one tree, no single leaf can
            serve as the end link (the message lists the leaves and, for a file with several trees, the
            roots), or ``device`` is not available. The message names the file and the joint or link.

    Example:
        >>> robot = load_robot("puma560")
        >>> theta, ok = robot.ik(torch.tensor([[0.5, 0.0, 0.5]], dtype=torch.float64))
        >>> bool(ok.all()), robot.fk(theta).shape
        (True, torch.Size([1, 3]))
    """
    if not isinstance(name_or_path, (str, os.PathLike)):
        raise TypeError(f"load_robot: name_or_path must be a str or path, got {type(name_or_path).__name__}")
    for arg, value in (("base_link", base_link), ("end_link", end_link)):
        if value is not None and not isinstance(value, str):
            raise TypeError(f"load_robot: {arg} must be a str or None, got {type(value).__name__}")
    dtype = check_float_dtype("load_robot", "dtype", dtype)
    device = resolve_device("load_robot", "device", device)
    name_str = os.fspath(name_or_path)
    builtin = name_str in BUILTIN_ROBOTS
    if name_str in SHIPPED_ROBOTS:
        path = builtin_urdf_path(name_str)
        end_link = END_LINK if end_link is None and builtin else end_link
    else:
        path = Path(name_str)
        if not path.is_file():
            raise ValueError(
                f"load_robot: {name_str!r} is neither a shipped robot {list(SHIPPED_ROBOTS)} nor a URDF file"
            )
    return _robot_from_urdf(
        _read_urdf(path), path, builtin_name=name_str if builtin else None, base_link=base_link, end_link=end_link,
        dtype=dtype, device=device,
    )


def robot_from_urdf_text(
    text: bytes | str,
    label: str | os.PathLike,
    *,
    base_link: str | None = None,
    end_link: str | None = None,
    task_dim: int | None = None,
    dtype: torch.dtype = torch.float64,
    device: torch.device | str = "cpu",
) -> Robot:
    """:func:`load_robot` from a URDF's text rather than a file (a corrected URDF held in memory or in a file of
    torchik's own, such as a calibration).

    Args:
        text: The URDF's XML.
        label: The path the text stands for: named in messages and kept as :attr:`Robot.urdf_path` (never read).
        base_link, end_link, dtype, device: As in :func:`load_robot`.
        task_dim: 2 or 3 (default: 3, the planar arm's 2 when ``text`` is its URDF by name).

    Returns:
        The :class:`Robot` (no closed-form IK).

    Raises:
        ValueError: As :func:`load_robot`, for the text.
    """
    path = Path(os.fspath(label))
    data = text.encode("utf-8") if isinstance(text, str) else bytes(text)
    return _robot_from_urdf(
        _read_urdf(path, data), path, builtin_name=None, base_link=base_link, end_link=end_link,
        dtype=check_float_dtype("robot_from_urdf_text", "dtype", dtype),
        device=resolve_device("robot_from_urdf_text", "device", device), task_dim=task_dim,
    )


def _robot_from_urdf(
    data: bytes,
    path: Path,
    *,
    builtin_name: str | None,
    base_link: str | None,
    end_link: str | None,
    dtype: torch.dtype,
    device: torch.device,
    task_dim: int | None = None,
) -> Robot:
    """:func:`load_robot` from the kinematic XML ``data`` (:func:`_read_urdf`) of the file ``path`` (a label);
    ``task_dim`` overrides the rule (2 for the planar arm, else 3)."""
    builtin = builtin_name is not None
    name_str = builtin_name if builtin else str(path)
    model = _parse_urdf(data, path)
    _check_joints(model, path)
    base_link, end_link, path_joints = _serial_path(model, path, base_link, end_link)
    _check_path_joints(path_joints, path)
    actuated = [j for j in path_joints if j.type != "fixed"]
    if not actuated:
        raise ValueError(f"load_robot: no actuated joint between {base_link!r} and {end_link!r} in {str(path)!r}")
    _check_path_shape(path_joints, path)
    chain = _build_chain(data, path_joints, end_link, path)
    joint_names = list(chain.get_joint_parameter_names())
    if joint_names != [j.name for j in actuated]:
        raise ValueError(
            f"load_robot: joints of URDF file {str(path)!r} parsed inconsistently: {joint_names} vs "
            f"{[j.name for j in actuated]}"
        )
    independent, mimic = _couplings(model, path_joints, path)
    by_name = {j.name: j for j in model.robot.joints}
    limits = torch.tensor([_coupled_limits(j, mimic, by_name, path) for j in independent], dtype=torch.float64)
    has_ik = builtin and end_link == END_LINK and base_link == "base_link"
    orientation = None
    if has_ik and name_str in ORIENTATION:
        orientation = torch.tensor(ORIENTATION[name_str], dtype=torch.float64)
    return Robot(
        name=name_str if builtin else model.robot.name,
        chain=chain,
        joint_names=[j.name for j in independent],
        joint_types=tuple(j.type for j in independent),
        joint_limits=limits,
        mimic=tuple(mimic),
        reach=_reach(path_joints),
        task_dim=task_dim or (2 if name_str == "planar2r" else 3),
        base_link=base_link,
        end_link=end_link,
        urdf_path=path,
        orientation=orientation,
        ik_solver=IK_SOLVERS[name_str] if has_ik else None,
        dtype=dtype,
        device=device,
    )


def set_joint_origins(urdf_text: bytes, path: Path, origins: dict[str, np.ndarray]) -> bytes:
    """The URDF's text with the ``<origin>`` of each named joint replaced, everything else kept (a calibration's
    corrected URDF).

    Args:
        urdf_text: The URDF's XML.
        path: The file it stands for, named in messages.
        origins: Joint name -> its new origin, a 4x4 rigid transform (written as ``xyz`` and ``rpy``).

    Returns:
        The new XML, with an XML declaration, UTF-8.

    Raises:
        ValueError: If the text is not a safe URDF (:func:`parse_urdf_xml`) or a named joint is not in it.
    """
    from lxml import etree

    root = parse_urdf_xml(urdf_text, path)
    found = set()
    for joint in root.iter("joint"):
        name = joint.get("name")
        if name not in origins:
            continue
        found.add(name)
        m = origins[name]
        origin = joint.find("origin")
        if origin is None:
            origin = etree.SubElement(joint, "origin")
        origin.set("xyz", " ".join(repr(float(v)) for v in m[:3, 3]))
        origin.set("rpy", " ".join(repr(float(v)) for v in _rpy(m[:3, :3])))
    missing = set(origins) - found
    if missing:
        raise ValueError(f"set_joint_origins: joints {sorted(missing)} are not in URDF file {str(path)!r}")
    return etree.tostring(root, xml_declaration=True, encoding="utf-8")


def _rpy(rot: np.ndarray) -> tuple[float, float, float]:
    """URDF roll, pitch, yaw of a rotation matrix (``R = Rz(yaw) Ry(pitch) Rx(roll)``)."""
    sy = math.hypot(rot[0, 0], rot[1, 0])
    if sy > 1e-12:
        return math.atan2(rot[2, 1], rot[2, 2]), math.atan2(-rot[2, 0], sy), math.atan2(rot[1, 0], rot[0, 0])
    return 0.0, math.atan2(-rot[2, 0], sy), math.atan2(-rot[0, 1], rot[1, 1])
