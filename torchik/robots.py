"""Robots: forward kinematics from URDF and closed-form inverse kinematics for the study's three arms.

This is the only module of torchik that imports ``pytorch_kinematics`` and ``yourdfpy``, lazily in
:func:`load_robot` (pytorch-kinematics imports matplotlib and takes seconds to import), so ``import torchik.robots``
and ``import torchik.data`` stay light. Everything it returns is a plain :class:`torch.Tensor`.

The three built-in robots of the reference study ship as URDF files in ``torchik/urdf``:

* ``"planar2r"``: planar 2R arm, L1 = 0.10 m, L2 = 0.07 m; task space (x, y).
* ``"puma560"``: Unimation PUMA 560, standard DH of the Robotics Toolbox ``mdl_puma560`` with d1 = 0.
* ``"hp6"``: Motoman HP6, standard DH of the Robotics Toolbox ``mdl_motomanHP6``.

Each joint origin in the URDF carries the previous link's standard-DH transform Tz(d) Tx(a) Rx(alpha) and each
joint rotates about its z axis, so the URDF chain equals the DH product Rz(theta_i) Tz(d_i) Tx(a_i) Rx(alpha_i).
A fixed joint adds the end-effector link ``tool0``.

Precision: pytorch-kinematics parses URDF origins in float32. :func:`load_robot` replaces every joint offset
and axis of the parsed chain with float64 values computed from the origins that yourdfpy parses (float64), so
float64 forward kinematics is exact to rounding (about 1e-16 m), not to 2e-8 m.

Closed-form inverse kinematics (:meth:`Robot.ik`) uses one documented branch and, for the 6R arms, one fixed
end-effector orientation (:attr:`Robot.orientation`); see :data:`IK_BRANCHES`.
"""

from __future__ import annotations

import copy
import importlib.resources
import math
import os
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import torch

if TYPE_CHECKING:
    import pytorch_kinematics as pk
    import yourdfpy

__all__ = ["BUILTIN_ROBOTS", "IK_BRANCHES", "Robot", "load_robot", "builtin_urdf_path"]

BUILTIN_ROBOTS: tuple[str, ...] = ("planar2r", "puma560", "hp6")
"""Names accepted by :func:`load_robot` besides URDF paths."""

IK_BRANCHES: dict[str, str] = {
    "planar2r": "elbow theta2 = +acos(...) in [0, pi] (the study's joint domain).",
    "puma560": (
        "shoulder: reach r = +sqrt(px^2 + py^2 - d3^2) > 0 (the arm faces the target: theta1 stays near 0, "
        "never near +-pi); elbow up (the elbow lies above the shoulder-wrist line); wrist theta5 < 0. "
        "Orientation: tool z along base -z (pointing down), tool x along base -x."
    ),
    "hp6": (
        "shoulder: wrist centre in front of joint 1 (theta1 = atan2(py, px)); elbow up; wrist theta5 < 0. "
        "Orientation: tool z along base -z (pointing down), tool x along base +x."
    ),
}
"""The branch and fixed orientation that :meth:`Robot.ik` solves for, per built-in robot."""

_END_LINK = "tool0"

# Standard DH (d, a, alpha) per link, copied from the spec (docs: study.md, section 2). The URDF files encode
# the same tables; tests check that FK of the URDF equals the DH product.
_DH = {
    "puma560": (
        (0.0, 0.0, math.pi / 2),
        (0.0, 0.4318, 0.0),
        (0.15, 0.0203, -math.pi / 2),
        (0.4318, 0.0, math.pi / 2),
        (0.0, 0.0, -math.pi / 2),
        (0.0, 0.0, 0.0),
    ),
    "hp6": (
        (0.0, 0.15, -math.pi / 2),
        (0.0, 0.57, -math.pi),
        (0.0, 0.155, -math.pi / 2),
        (-0.635, 0.0, math.pi / 2),
        (0.0, 0.0, -math.pi / 2),
        (-0.095, 0.0, math.pi),
    ),
}
_PLANAR_LINKS = (0.10, 0.07)

# Fixed orientations (rotation matrices, columns = tool axes in the base frame): the tool points down. Over
# the data sets this keeps |sin theta5| >= 0.49 (PUMA) and >= 0.61 (HP6), far from the wrist singularity, and
# theta4 = 0, theta6 small (the tool x axis is chosen for that), so no joint comes near a 2 pi wrap. Axis-
# aligned orientations with the tool along +-x put the forearm axis on the tool axis (theta5 = 0) inside the set.
_ORIENTATION = {
    "puma560": ((-1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, -1.0)),
    "hp6": ((1.0, 0.0, 0.0), (0.0, -1.0, 0.0), (0.0, 0.0, -1.0)),
}
# Sign of sin(-theta5) in the ZYZ decomposition of the wrist: +1 gives theta5 in (-pi, 0).
_WRIST_SIGN = {"puma560": 1.0, "hp6": 1.0}


def builtin_urdf_path(name: str) -> Path:
    """Path of the URDF file shipped for a built-in robot.

    Args:
        name: One of :data:`BUILTIN_ROBOTS`.

    Returns:
        The file path inside the installed package.

    Raises:
        ValueError: If ``name`` is not a built-in robot.
    """
    if name not in BUILTIN_ROBOTS:
        raise ValueError(f"builtin_urdf_path: unknown robot {name!r}; expected one of {list(BUILTIN_ROBOTS)}")
    return Path(str(importlib.resources.files("torchik") / "urdf" / f"{name}.urdf"))


class Robot:
    """A serial-chain robot: forward kinematics, Jacobian and (for the built-ins) closed-form IK.

    Create it with :func:`load_robot`. All methods accept arbitrary leading batch dimensions, work in float32
    and float64 on any device (computations follow the dtype and device of the input) and are differentiable
    with respect to ``theta``.

    Attributes:
        name: Robot name (``"planar2r"``, ``"puma560"``, ``"hp6"`` or the URDF's robot name).
        dof: Number of actuated joints.
        joint_names: Names of the actuated joints, base to tip.
        joint_limits: Tensor ``[dof, 2]`` of (lower, upper) limits in radians.
        task_dim: 2 for the planar arm (x, y), 3 otherwise (x, y, z).
        end_link: Name of the end-effector link.
        urdf_path: The URDF file the robot was loaded from.
        orientation: Tensor ``[3, 3]``, the fixed end-effector orientation that :meth:`ik` solves for
            (columns: tool axes in the base frame), or ``None`` (planar arm, robots without closed-form IK).
        dtype: dtype of ``joint_limits`` and ``orientation``.
        device: device of ``joint_limits`` and ``orientation``.
    """

    def __init__(
        self,
        *,
        name: str,
        chain: pk.SerialChain,
        joint_names: list[str],
        joint_limits: torch.Tensor,
        task_dim: int,
        end_link: str,
        urdf_path: Path,
        orientation: torch.Tensor | None,
        ik_solver: Callable[[torch.Tensor, torch.Tensor | None], tuple[torch.Tensor, torch.Tensor]] | None,
        dtype: torch.dtype,
        device: torch.device | str,
    ) -> None:
        self.name = name
        self.dof = len(joint_names)
        self.joint_names = list(joint_names)
        self.task_dim = task_dim
        self.end_link = end_link
        self.urdf_path = urdf_path
        self.dtype = dtype
        self.device = torch.device(device)
        self.joint_limits = joint_limits.to(dtype=dtype, device=self.device)
        self.orientation = None if orientation is None else orientation.to(dtype=dtype, device=self.device)
        # float64 CPU master chain; per-(dtype, device) copies are cast from it, never from each other, so a
        # float32 detour does not lose the float64 offsets.
        self._master = chain
        self._chains: dict[tuple[torch.dtype, torch.device], pk.SerialChain] = {}
        self._ik_solver = ik_solver
        self._end_index = chain.frame_to_idx[end_link]

    def __repr__(self) -> str:
        return (
            f"Robot(name={self.name!r}, dof={self.dof}, task_dim={self.task_dim}, end_link={self.end_link!r}, "
            f"dtype={self.dtype}, device={self.device})"
        )

    @property
    def has_ik(self) -> bool:
        """Whether :meth:`ik` (closed form) is available."""
        return self._ik_solver is not None

    def to(self, dtype: torch.dtype | None = None, device: torch.device | str | None = None) -> Robot:
        """Return a copy whose ``joint_limits`` and ``orientation`` live in ``dtype`` / on ``device``.

        The computations always follow the input's dtype and device; this only moves the attributes.

        Args:
            dtype: New dtype; ``None`` keeps the current one.
            device: New device; ``None`` keeps the current one.

        Returns:
            A new :class:`Robot` (``self`` is unchanged).
        """
        new = copy.copy(self)
        new.dtype = self.dtype if dtype is None else dtype
        new.device = self.device if device is None else torch.device(device)
        new.joint_limits = self.joint_limits.to(dtype=new.dtype, device=new.device)
        if self.orientation is not None:
            new.orientation = self.orientation.to(dtype=new.dtype, device=new.device)
        new._chains = self._chains
        return new

    def _chain(self, like: torch.Tensor) -> pk.SerialChain:
        key = (like.dtype, like.device)
        if key not in self._chains:
            self._chains[key] = copy.deepcopy(self._master).to(dtype=like.dtype, device=like.device)
        return self._chains[key]

    def _check_theta(self, theta: torch.Tensor, method: str) -> None:
        if not isinstance(theta, torch.Tensor):
            raise TypeError(f"Robot.{method}: theta must be a torch.Tensor, got {type(theta).__name__}")
        if theta.ndim == 0 or theta.shape[-1] != self.dof:
            raise ValueError(
                f"Robot.{method}: theta must have shape [..., {self.dof}] for {self.name!r}, "
                f"got {tuple(theta.shape)}"
            )
        if not theta.is_floating_point():
            raise TypeError(f"Robot.{method}: theta must be a floating-point tensor, got {theta.dtype}")

    def _all_transforms(self, theta: torch.Tensor) -> torch.Tensor:
        flat = theta.reshape(-1, self.dof)
        return self._chain(theta).forward_kinematics_tensor(flat)

    def fk_pose(self, theta: torch.Tensor) -> torch.Tensor:
        """End-effector pose (homogeneous transform in the base frame).

        Args:
            theta: Joint angles in radians.

        Returns:
            The 4x4 pose of :attr:`end_link`.

        Shape:
            - theta: ``(..., dof)``
            - output: ``(..., 4, 4)``

        Raises:
            ValueError: If the last dimension of ``theta`` is not :attr:`dof`.
        """
        self._check_theta(theta, "fk_pose")
        pose = self._all_transforms(theta)[self._end_index]
        return pose.reshape(*theta.shape[:-1], 4, 4)

    def fk(self, theta: torch.Tensor) -> torch.Tensor:
        """End-effector position (forward kinematics).

        Args:
            theta: Joint angles in radians.

        Returns:
            The end-effector position in metres: (x, y) for the planar arm, (x, y, z) otherwise.

        Shape:
            - theta: ``(..., dof)``
            - output: ``(..., task_dim)``

        Raises:
            ValueError: If the last dimension of ``theta`` is not :attr:`dof`.
        """
        return self.fk_pose(theta)[..., : self.task_dim, 3]

    def jacobian(self, theta: torch.Tensor) -> torch.Tensor:
        """Geometric Jacobian of the end-effector in the base frame.

        Rows 0-2 are the linear velocity, rows 3-5 the angular velocity: ``[v; w] = J @ dtheta``.

        Args:
            theta: Joint angles in radians.

        Returns:
            The 6 x dof geometric Jacobian.

        Shape:
            - theta: ``(..., dof)``
            - output: ``(..., 6, dof)``

        Raises:
            ValueError: If the last dimension of ``theta`` is not :attr:`dof`.
        """
        self._check_theta(theta, "jacobian")
        flat = theta.reshape(-1, self.dof)
        jac = self._chain(theta).jacobian_tensor(flat)
        return jac.reshape(*theta.shape[:-1], 6, self.dof)

    def pose_and_jacobian(self, theta: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """End-effector pose and geometric Jacobian from one forward-kinematics pass.

        Iterative IK needs both at every step; computing them together halves the FK work.

        Args:
            theta: Joint angles in radians.

        Returns:
            ``(pose, jacobian)`` as returned by :meth:`fk_pose` and :meth:`jacobian`.

        Shape:
            - theta: ``(..., dof)``
            - pose: ``(..., 4, 4)``
            - jacobian: ``(..., 6, dof)``

        Raises:
            ValueError: If the last dimension of ``theta`` is not :attr:`dof`.
        """
        self._check_theta(theta, "pose_and_jacobian")
        flat = theta.reshape(-1, self.dof)
        chain = self._chain(theta)
        transforms = chain.forward_kinematics_tensor(flat)
        jac = chain.jacobian_tensor(flat, all_transforms=transforms)
        pose = transforms[self._end_index]
        return pose.reshape(*theta.shape[:-1], 4, 4), jac.reshape(*theta.shape[:-1], 6, self.dof)

    def position_jacobian(self, theta: torch.Tensor) -> torch.Tensor:
        """Jacobian of :meth:`fk` (the first ``task_dim`` rows of :meth:`jacobian`).

        Args:
            theta: Joint angles in radians.

        Returns:
            d fk / d theta.

        Shape:
            - theta: ``(..., dof)``
            - output: ``(..., task_dim, dof)``

        Raises:
            ValueError: If the last dimension of ``theta`` is not :attr:`dof`.
        """
        return self.jacobian(theta)[..., : self.task_dim, :]

    def ik(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Closed-form inverse kinematics on the documented branch (built-in robots only).

        For the 6R arms the end-effector orientation is held at :attr:`orientation`; the branch is described
        in :data:`IK_BRANCHES`. Each angle is returned in the one-turn window
        [m - pi, m + pi) with m the middle of the joint's limits, so the map is continuous over the data sets.

        Args:
            x: End-effector positions in metres.

        Returns:
            ``(theta, reachable)``: joint angles, and whether each position is reachable. Where ``reachable``
            is False, ``theta`` is finite but meaningless (the square roots and arc cosines are clamped).

        Shape:
            - x: ``(..., task_dim)``
            - theta: ``(..., dof)``
            - reachable: ``(...)``, bool

        Raises:
            ValueError: If the robot has no closed-form IK, or ``x`` has the wrong last dimension.
        """
        if self._ik_solver is None:
            raise ValueError(
                f"Robot.ik: no closed-form IK for {self.name!r} with end link {self.end_link!r}; "
                f"it exists only for the built-ins {list(BUILTIN_ROBOTS)} with end link {_END_LINK!r}"
            )
        if not isinstance(x, torch.Tensor):
            raise TypeError(f"Robot.ik: x must be a torch.Tensor, got {type(x).__name__}")
        if x.ndim == 0 or x.shape[-1] != self.task_dim:
            raise ValueError(
                f"Robot.ik: x must have shape [..., {self.task_dim}] for {self.name!r}, got {tuple(x.shape)}"
            )
        rot = None if self.orientation is None else self.orientation.to(dtype=x.dtype, device=x.device)
        theta, reachable = self._ik_solver(x, rot)
        # One-turn window centred on the middle of each joint's limits: contains the whole data set, so grid
        # neighbours never differ by 2 pi (e.g. the PUMA's theta3 lies in [-4.67, -1.52] on the elbow-up branch).
        centre = self.joint_limits.to(dtype=x.dtype, device=x.device).mean(dim=-1)
        return centre + torch.remainder(theta - centre + math.pi, 2 * math.pi) - math.pi, reachable


# --------------------------------------------------------------------------------------------------------------
# Closed-form IK kernels (unchecked; shapes (..., task_dim) -> (..., dof), (...))


def _acos_clamped(c: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    # A few ulps of slack: grid points on the workspace boundary (e.g. theta2 = 0) must count as reachable.
    tol = 64 * torch.finfo(c.dtype).eps
    return torch.acos(c.clamp(-1.0, 1.0)), c.abs() <= 1.0 + tol


def _ik_planar(x: torch.Tensor, rot: torch.Tensor | None) -> tuple[torch.Tensor, torch.Tensor]:
    l1, l2 = _PLANAR_LINKS
    px, py = x.unbind(-1)
    c2 = (px * px + py * py - l1 * l1 - l2 * l2) / (2 * l1 * l2)
    theta2, ok = _acos_clamped(c2)
    theta1 = torch.atan2(py, px) - torch.atan2(l2 * torch.sin(theta2), l1 + l2 * torch.cos(theta2))
    return torch.stack([theta1, theta2], dim=-1), ok


def _rz(t: torch.Tensor) -> torch.Tensor:
    c, s = torch.cos(t), torch.sin(t)
    z, o = torch.zeros_like(t), torch.ones_like(t)
    return torch.stack([c, -s, z, s, c, z, z, z, o], dim=-1).reshape(*t.shape, 3, 3)


def _rx(alpha: float, like: torch.Tensor) -> torch.Tensor:
    c, s = math.cos(alpha), math.sin(alpha)
    return torch.tensor([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]], dtype=like.dtype, device=like.device)


def _wrist_centre(x: torch.Tensor, rot: torch.Tensor, dh: tuple) -> torch.Tensor:
    # Frame 5's origin seen from frame 6 is Rx(-alpha6) Tz(-d6) applied to 0 (Rz(theta6) leaves it on the axis).
    d6, _, al6 = dh[5]
    offset = torch.tensor([0.0, -d6 * math.sin(al6), -d6 * math.cos(al6)], dtype=x.dtype, device=x.device)
    return x + rot @ offset


def _wrist_zyz(theta123: torch.Tensor, rot: torch.Tensor, dh: tuple, sign: float) -> torch.Tensor:
    """Joints 4-6 of a spherical wrist with alpha4 = +pi/2, alpha5 = -pi/2: R3_6 Rx(alpha6)^T = Rz4 Ry(-t5) Rz6."""
    r03 = None
    for i in range(3):
        a_i = _rz(theta123[..., i]) @ _rx(dh[i][2], theta123)
        r03 = a_i if r03 is None else r03 @ a_i
    m = r03.transpose(-1, -2) @ rot @ _rx(dh[5][2], theta123).T
    sb = sign * torch.sqrt(m[..., 0, 2] ** 2 + m[..., 1, 2] ** 2)
    b = torch.atan2(sb, m[..., 2, 2])
    a = torch.atan2(sign * m[..., 1, 2], sign * m[..., 0, 2])
    c = torch.atan2(sign * m[..., 2, 1], -sign * m[..., 2, 0])
    return torch.stack([a, -b, c], dim=-1)


def _two_link(r: torch.Tensor, h: torch.Tensor, a2: float, l3: float):
    """Elbow-up planar 2-link solution: returns (shoulder angle, relative elbow angle gamma <= 0, reachable)."""
    c = (r * r + h * h - a2 * a2 - l3 * l3) / (2 * a2 * l3)
    acos_c, ok = _acos_clamped(c)
    gamma = -acos_c
    shoulder = torch.atan2(h, r) - torch.atan2(l3 * torch.sin(gamma), a2 + l3 * torch.cos(gamma))
    return shoulder, gamma, ok


def _ik_puma560(x: torch.Tensor, rot: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    dh = _DH["puma560"]
    d3, a3 = dh[2][0], dh[2][1]
    a2, d4 = dh[1][1], dh[3][0]
    pw = _wrist_centre(x, rot, dh)
    px, py, pz = pw.unbind(-1)
    r2 = px * px + py * py - d3 * d3
    ok_shoulder = r2 >= -64 * torch.finfo(x.dtype).eps
    r = torch.sqrt(r2.clamp(min=0.0))
    theta1 = torch.atan2(py, px) + torch.atan2(torch.full_like(r, d3), r)
    l3, beta = math.hypot(a3, d4), math.atan2(d4, a3)
    theta2, gamma, ok_elbow = _two_link(r, pz, a2, l3)
    theta3 = gamma - beta
    theta123 = torch.stack([theta1, theta2, theta3], dim=-1)
    theta = torch.cat([theta123, _wrist_zyz(theta123, rot, dh, _WRIST_SIGN["puma560"])], dim=-1)
    return theta, ok_shoulder & ok_elbow


def _ik_hp6(x: torch.Tensor, rot: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    dh = _DH["hp6"]
    a1, a2, a3, d4 = dh[0][1], dh[1][1], dh[2][1], dh[3][0]
    pw = _wrist_centre(x, rot, dh)
    px, py, pz = pw.unbind(-1)
    theta1 = torch.atan2(py, px)
    reach = torch.sqrt(px * px + py * py) - a1
    # With alpha2 = -pi the arm plane is mirrored: shoulder angle = -theta2, elbow gamma = theta3 - beta.
    l3, beta = math.hypot(a3, d4), math.atan2(-d4, a3)
    shoulder, gamma, ok = _two_link(reach, pz, a2, l3)
    theta123 = torch.stack([theta1, -shoulder, gamma + beta], dim=-1)
    theta = torch.cat([theta123, _wrist_zyz(theta123, rot, dh, _WRIST_SIGN["hp6"])], dim=-1)
    return theta, ok


_IK_SOLVERS = {"planar2r": _ik_planar, "puma560": _ik_puma560, "hp6": _ik_hp6}


# --------------------------------------------------------------------------------------------------------------
# Loading


def _parse_urdf(path: Path) -> yourdfpy.URDF:
    import yourdfpy

    try:
        return yourdfpy.URDF.load(str(path), build_scene_graph=False, load_meshes=False)
    except Exception as err:  # lxml, yourdfpy and OS errors all mean: this file is not a usable URDF
        raise ValueError(f"load_robot: cannot parse URDF file {str(path)!r}: {err}") from err


def _serial_path(model: yourdfpy.URDF, path: Path, end_link: str | None) -> tuple[str, list]:
    """Return (end link, joints from the root to the end link) or raise ValueError naming the file."""
    joints = list(model.robot.joints)
    links = [link.name for link in model.robot.links]
    if not joints:
        raise ValueError(f"load_robot: URDF file {str(path)!r} has no joints")
    by_child = {j.child: j for j in joints}
    parents = {j.parent for j in joints}
    if end_link is None:
        leaves = [name for name in links if name in by_child and name not in parents]
        if len(leaves) != 1:
            raise ValueError(
                f"load_robot: URDF file {str(path)!r} has {len(leaves)} leaf links {leaves}; pass end_link"
            )
        end_link = leaves[0]
    if end_link not in links:
        raise ValueError(
            f"load_robot: end link {end_link!r} not found in URDF file {str(path)!r}; links are {links}"
        )
    chain = []
    link = end_link
    while link in by_child:
        joint = by_child[link]
        chain.append(joint)
        link = joint.parent
    chain.reverse()
    if not chain:
        raise ValueError(f"load_robot: end link {end_link!r} of URDF file {str(path)!r} is the root link")
    return end_link, chain


def _limits(joint, path: Path) -> tuple[float, float]:
    # Continuous joints, and revolute joints whose limit is missing, get one full turn.
    if joint.type == "continuous" or joint.limit is None or joint.limit.lower is None:
        return (-math.pi, math.pi)
    return (float(joint.limit.lower), float(joint.limit.upper))


def _build_chain(text: str, path_joints: list, end_link: str, path: Path) -> pk.SerialChain:
    import pytorch_kinematics as pk
    import pytorch_kinematics.transforms as pk_tf

    try:
        chain = pk.build_chain_from_urdf(text)
    except Exception as err:
        raise ValueError(f"load_robot: pytorch-kinematics cannot build URDF file {str(path)!r}: {err}") from err
    # Off-path frames of a tree keep pytorch-kinematics' float32 values, cast so that all offsets share a dtype.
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
    end_link: str | None = None,
    dtype: torch.dtype = torch.float64,
    device: torch.device | str = "cpu",
) -> Robot:
    """Load a built-in robot or any serial-chain URDF.

    Args:
        name_or_path: ``"planar2r"``, ``"puma560"``, ``"hp6"`` or the path of a URDF file.
        end_link: End-effector link; default ``"tool0"`` for the built-ins, else the chain's only leaf link.
            Closed-form IK is available for the built-ins with the default end link only.
        dtype: dtype of ``joint_limits`` and ``orientation`` (computations follow their inputs).
        device: device of ``joint_limits`` and ``orientation``.

    Returns:
        The :class:`Robot`.

    Raises:
        ValueError: If the name is neither a built-in nor an existing file, the URDF is malformed, or the end
            link is missing (the message names the file and the link).

    Example:
        >>> robot = load_robot("puma560")
        >>> theta, ok = robot.ik(torch.tensor([[0.5, 0.0, 0.5]], dtype=torch.float64))
        >>> bool(ok.all()), robot.fk(theta).shape
        (True, torch.Size([1, 3]))
    """
    name_str = os.fspath(name_or_path)
    builtin = name_str in BUILTIN_ROBOTS
    if builtin:
        path = builtin_urdf_path(name_str)
        end_link = _END_LINK if end_link is None else end_link
    else:
        path = Path(name_str)
        if not path.is_file():
            raise ValueError(
                f"load_robot: {name_str!r} is neither a built-in robot {list(BUILTIN_ROBOTS)} nor a URDF file"
            )
    model = _parse_urdf(path)
    end_link, path_joints = _serial_path(model, path, end_link)
    for joint in path_joints:
        if joint.type not in ("revolute", "continuous", "prismatic", "fixed"):
            raise ValueError(
                f"load_robot: joint {joint.name!r} of URDF file {str(path)!r} has unsupported type {joint.type!r}"
            )
    actuated = [j for j in path_joints if j.type != "fixed"]
    if not actuated:
        raise ValueError(f"load_robot: no actuated joint between the root and {end_link!r} in {str(path)!r}")
    chain = _build_chain(path.read_text(), path_joints, end_link, path)
    joint_names = list(chain.get_joint_parameter_names())
    if joint_names != [j.name for j in actuated]:
        raise ValueError(
            f"load_robot: joints of URDF file {str(path)!r} parsed inconsistently: {joint_names} vs "
            f"{[j.name for j in actuated]}"
        )
    limits = torch.tensor([_limits(j, path) for j in actuated], dtype=torch.float64)
    has_ik = builtin and end_link == _END_LINK
    orientation = None
    if has_ik and name_str in _ORIENTATION:
        orientation = torch.tensor(_ORIENTATION[name_str], dtype=torch.float64)
    return Robot(
        name=name_str if builtin else model.robot.name,
        chain=chain,
        joint_names=joint_names,
        joint_limits=limits,
        task_dim=2 if name_str == "planar2r" else 3,
        end_link=end_link,
        urdf_path=path,
        orientation=orientation,
        ik_solver=_IK_SOLVERS[name_str] if has_ik else None,
        dtype=dtype,
        device=device,
    )
