"""Robots: forward kinematics from URDF and closed-form inverse kinematics for the study's three arms.

This is the only module of torchik that imports ``pytorch_kinematics``, ``yourdfpy`` and ``lxml``, lazily in
:func:`load_robot` (pytorch-kinematics imports matplotlib and takes seconds to import), so ``import torchik.robots``
and ``import torchik.data`` stay light. Everything it returns is a plain :class:`torch.Tensor`.

The three built-in robots of the reference study ship as URDF files in ``torchik/urdf``:

* ``"planar2r"``: planar 2R arm, L1 = 0.10 m, L2 = 0.07 m; task space (x, y).
* ``"puma560"``: Unimation PUMA 560, standard DH of the Robotics Toolbox ``mdl_puma560`` with d1 = 0.
* ``"hp6"``: Motoman HP6, standard DH of the Robotics Toolbox ``mdl_motomanHP6``.

Each joint origin in the URDF carries the previous link's standard-DH transform Tz(d) Tx(a) Rx(alpha) and each
joint rotates about its z axis, so the URDF chain equals the DH product Rz(theta_i) Tz(d_i) Tx(a_i) Rx(alpha_i).
A fixed joint adds the end-effector link ``tool0``.

Any other URDF loads too: revolute, continuous, prismatic and fixed joints along the chain from a base link (by
default the root of its tree) to the end link; the rest of the tree, and any other tree of the file (an
unconnected sensor tree, say), is ignored. :func:`load_robot` refuses what would give wrong kinematics (zero or
non-finite axes, non-finite origins, limits that are non-finite or have lower > upper, mimic joints, XML
entities) with a ``ValueError`` naming the file and the joint.

Precision: pytorch-kinematics parses URDF origins in float32. :func:`load_robot` replaces every joint offset
and axis of the parsed chain with float64 values computed from the origins that yourdfpy parses (float64), so
float64 forward kinematics is exact to rounding (about 1e-16 m), not to 2e-8 m.

Speed: forward kinematics and the Jacobian run through a lean serial-chain kernel whose joint transforms
(offsets, axes, joint types) are read from that pytorch-kinematics chain. It builds every joint's transform in
one batched product (Rodrigues' formula as a linear map of (cos q, sin q, 1 - cos q, q)), then multiplies the
chain's 4x4 transforms in order with the same batched products pytorch-kinematics uses, so on the CPU its
poses equal pytorch-kinematics' bit for bit for axis-aligned joint axes (all shipped URDFs), and to rounding
otherwise. It takes a few dozen torch operations per call instead of pytorch-kinematics' hundreds.

Closed-form inverse kinematics (:meth:`Robot.ik`) uses one documented branch and, for the 6R arms, one fixed
end-effector orientation (:attr:`Robot.orientation`); see :data:`IK_BRANCHES`.
"""

from __future__ import annotations

import contextlib
import copy
import importlib.resources
import io
import logging
import math
import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import torch

from torchik._checks import check_float_dtype, check_number, resolve_device, warn

if TYPE_CHECKING:
    import pytorch_kinematics as pk
    import yourdfpy

__all__ = [
    "BUILTIN_ROBOTS", "IK_BRANCHES", "JOINT_TYPES", "Robot", "load_robot", "builtin_urdf_path", "orthonormalize",
    "parse_urdf_xml", "robot_from_urdf_text",
]

BUILTIN_ROBOTS: tuple[str, ...] = ("planar2r", "puma560", "hp6")
"""Names accepted by :func:`load_robot` besides URDF paths."""

JOINT_TYPES: tuple[str, ...] = ("revolute", "continuous", "prismatic")
"""The actuated joint types :func:`load_robot` supports (fixed joints are supported too; they are not actuated)."""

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


_CHUNK = 1 << 15
"""Rows per kernel call: larger batches run in chunks, so the work tensors stay below ~100 MB."""

_WIDE = 192
"""Batches larger than this take :func:`_forward_wide` (elementwise products), smaller ones ``bmm`` (fewer ops)."""


@dataclass(frozen=True)
class _Kernel:
    """The constants of one chain, in one dtype and on one device, for :func:`_forward`.

    The transform of actuated joint j at value q is ``(basis[j] @ coef(q) + const[j])`` viewed as 4x4, with
    ``coef(q) = (cos q, sin q, 1 - cos q, q)``: Rodrigues' formula ``R = cos q I + sin q [k]x + (1 - cos q) k k^T``
    for revolute and continuous joints, the translation ``q k`` for prismatic ones.

    Shape:
        - basis: ``[dof, 16, 4]``
        - const: ``[dof, 16, 1]``
        - one: ``[]``, the number 1
        - last: ``[4, 1]``, the bottom row [0, 0, 0, 1] of a transform, as a column
        - offsets: ``[dof, 4, 4]``, the joint origins (parent link to joint frame)
        - steps: base to tip, an ``int`` j for actuated joint j or a ``[1, 4, 4]`` fixed joint's origin
        - axes: ``[dof, 4, 2]``, per joint ``[[a, 0], [0, 1]]`` with a the axis in the joint frame
        - revolute: ``[dof, 1, 1]`` bool, or None when no joint is prismatic
        - continuous: ``[dof]`` bool, or None when no joint is continuous
    """

    basis: torch.Tensor
    const: torch.Tensor
    one: torch.Tensor
    last: torch.Tensor
    offsets: torch.Tensor
    steps: tuple
    axes: torch.Tensor
    revolute: torch.Tensor | None
    continuous: torch.Tensor | None

    def to(self, dtype: torch.dtype, device: torch.device) -> _Kernel:
        def move(t):
            return None if t is None else t.to(dtype=dtype if t.is_floating_point() else t.dtype, device=device)

        return _Kernel(
            basis=move(self.basis),
            const=move(self.const),
            one=move(self.one),
            last=move(self.last),
            offsets=move(self.offsets),
            steps=tuple(s if isinstance(s, int) else move(s) for s in self.steps),
            axes=move(self.axes),
            revolute=move(self.revolute),
            continuous=move(self.continuous),
        )


def _kernel_from_chain(chain: pk.SerialChain, joint_types: tuple[str, ...]) -> _Kernel:
    """Read offsets, axes and joint types of a float64 pytorch-kinematics serial chain into a :class:`_Kernel`."""
    f64 = torch.float64
    names = chain.get_joint_parameter_names()
    basis, const, offsets, axes, steps = [], [], [], [], []
    for frame_name in chain.get_frame_names(exclude_fixed=False)[1:]:  # the root frame is the identity
        frame = chain.find_frame(frame_name)
        offset = torch.eye(4, dtype=f64) if frame.joint.offset is None else frame.joint.offset.get_matrix()[0]
        if frame.link.offset is not None:
            offset = frame.link.offset.get_matrix()[0] @ offset
        if frame.joint.joint_type == "fixed":
            steps.append(offset.to(f64).unsqueeze(0))
            continue
        k = frame.joint.axis.to(f64)
        b = torch.zeros(4, 4, 4, dtype=f64)
        c = torch.zeros(4, 4, dtype=f64)
        if frame.joint.joint_type == "prismatic":
            b[3, :3, 3] = k
            c = torch.eye(4, dtype=f64)
        else:
            kx, ky, kz = k.tolist()
            b[0, :3, :3] = torch.eye(3, dtype=f64)
            b[1, :3, :3] = torch.tensor([[0.0, -kz, ky], [kz, 0.0, -kx], [-ky, kx, 0.0]], dtype=f64)
            b[2, :3, :3] = torch.outer(k, k)
            c[3, 3] = 1.0
        steps.append(names.index(frame.joint.name))
        basis.append(b.reshape(4, 16).t())
        const.append(c.reshape(16, 1))
        offsets.append(offset.to(f64))
        a = torch.zeros(4, 2, dtype=f64)
        a[:3, 0] = k
        a[3, 1] = 1.0
        axes.append(a)
    prismatic = torch.tensor([t == "prismatic" for t in joint_types])
    continuous = torch.tensor([t == "continuous" for t in joint_types])
    return _Kernel(
        basis=torch.stack(basis),
        const=torch.stack(const),
        one=torch.ones((), dtype=f64),
        last=torch.tensor([[0.0], [0.0], [0.0], [1.0]], dtype=f64),
        offsets=torch.stack(offsets),
        steps=tuple(steps),
        axes=torch.stack(axes),
        revolute=(~prismatic).reshape(-1, 1, 1) if prismatic.any() else None,
        continuous=continuous if continuous.any() else None,
    )


def _forward_narrow(kernel: _Kernel, theta: torch.Tensor, jacobian: bool) -> tuple[torch.Tensor, torch.Tensor | None]:
    """End pose ``[B, 4, 4]`` and, if asked, geometric Jacobian ``[B, 6, dof]`` of ``theta [B, dof]``, small B.

    Each op costs about a microsecond at batch 1, so the joint transforms are built for all joints at once and
    the products call ``bmm`` directly. Every 4x4 product is the batched matmul pytorch-kinematics chains with
    (its per-matrix arithmetic does not depend on the batch), which keeps the poses bit-identical to it.
    """
    n, dof = theta.shape
    c = torch.cos(theta)
    # [dof, 4, B]: (cos q, sin q, 1 - cos q, q) per joint; kernel.one, not 1: a Python scalar costs a conversion.
    coef = torch.cat((c, torch.sin(theta), kernel.one - c, theta)).view(4, n, dof).permute(2, 0, 1)
    joint = torch.baddbmm(kernel.const, kernel.basis, coef)
    joint = joint.view(dof, 4, 4) if n == 1 else joint.transpose(1, 2).reshape(dof * n, 4, 4)
    offsets = kernel.offsets if n == 1 else kernel.offsets.unsqueeze(1).expand(dof, n, 4, 4).reshape(dof * n, 4, 4)
    local = torch.bmm(offsets, joint).view(dof, n, 4, 4).unbind(0)
    pose, frames = None, []
    for step in kernel.steps:
        if isinstance(step, int):
            t = local[step]
        else:
            t = step if n == 1 else step.expand(n, 4, 4)
        pose = t if pose is None else torch.bmm(pose, t)
        if isinstance(step, int):
            frames.append(pose)
    if not jacobian:
        return pose, None
    # One product gives every joint's world axis z = R a (column 0) and origin p (column 1).
    axes = kernel.axes if n == 1 else kernel.axes.unsqueeze(1).expand(dof, n, 4, 2).reshape(dof * n, 4, 2)
    zp = torch.bmm(torch.cat(frames), axes)[:, :3].view(dof, n, 3, 2)
    z = zp[..., 0]
    linear = torch.linalg.cross(z, pose[:, :3, 3] - zp[..., 1])
    angular = z
    if kernel.revolute is not None:
        linear = torch.where(kernel.revolute, linear, z)
        angular = torch.where(kernel.revolute, z, 0.0)
    return pose, torch.cat((linear, angular), dim=-1).permute(1, 2, 0)


def _affine_product(a: torch.Tensor, b: torch.Tensor, last: torch.Tensor) -> torch.Tensor:
    """``a @ b`` for affine transforms stored as their top three rows, batch last (``[..., 3, 4, B]``).

    The four terms are summed in the order of a 4x4 matmul, the fourth being column 3 of ``a`` times b's
    bottom row ``last`` = [0, 0, 0, 1], so the result equals ``bmm``'s bit for bit.
    """
    cols = a.unsqueeze(-2).unbind(-3)
    rows = b.unsqueeze(-3).unbind(-4)
    return cols[0] * rows[0] + cols[1] * rows[1] + cols[2] * rows[2] + cols[3] * last


def _forward_wide(kernel: _Kernel, theta: torch.Tensor, jacobian: bool) -> tuple[torch.Tensor, torch.Tensor | None]:
    """:func:`_forward_narrow` for large batches: elementwise products over a contiguous batch dimension.

    The naive 4x4 ``bmm`` costs about 90 ns per product; these products stream over the batch instead.
    """
    n, dof = theta.shape
    c = torch.cos(theta)
    coef = torch.cat((c, torch.sin(theta), kernel.one - c, theta)).view(4, n, dof).permute(2, 0, 1)
    joint = torch.baddbmm(kernel.const[:, :12], kernel.basis[:, :12], coef).view(dof, 3, 4, n)
    local = _affine_product(kernel.offsets[:, :3, :, None], joint, kernel.last).unbind(0)
    pose, frames = None, []
    for step in kernel.steps:
        t = local[step] if isinstance(step, int) else step[0, :3, :, None]
        pose = t if pose is None else _affine_product(pose, t, kernel.last)
        if isinstance(step, int):
            frames.append(pose)
    bottom = torch.zeros(1, 4, n, dtype=theta.dtype, device=theta.device)
    bottom[:, 3] = 1.0
    full = torch.cat((pose, bottom)).permute(2, 0, 1).contiguous()
    if not jacobian:
        return full, None
    world = torch.stack(frames)
    z = (world[:, :, :3] * kernel.axes[:, None, :3, 0, None]).sum(2)
    linear = torch.linalg.cross(z, pose[:, 3] - world[:, :, 3], dim=1)
    angular = z
    if kernel.revolute is not None:
        linear = torch.where(kernel.revolute, linear, z)
        angular = torch.where(kernel.revolute, z, 0.0)
    return full, torch.cat((linear, angular), dim=1).permute(2, 1, 0)


def _forward(kernel: _Kernel, theta: torch.Tensor, jacobian: bool) -> tuple[torch.Tensor, torch.Tensor | None]:
    """Unchecked kernel: end pose ``[B, 4, 4]`` and, if asked, geometric Jacobian ``[B, 6, dof]`` of ``theta [B, dof]``."""
    if theta.shape[0] > _WIDE:
        return _forward_wide(kernel, theta, jacobian)
    return _forward_narrow(kernel, theta, jacobian)


class Robot:
    """A serial-chain robot: forward kinematics, Jacobian and (for the built-ins) closed-form IK.

    Create it with :func:`load_robot`. All methods accept arbitrary leading batch dimensions, work in float32
    and float64 on any device (computations follow the dtype and device of the input, with no host
    synchronisation unless ``check_finite``) and are differentiable with respect to ``theta``.

    Attributes:
        name: Robot name (``"planar2r"``, ``"puma560"``, ``"hp6"`` or the URDF's robot name, used as is).
        dof: Number of actuated joints.
        joint_names: Names of the actuated joints, base to tip.
        joint_types: Types of the actuated joints, base to tip: ``"revolute"``, ``"continuous"`` or
            ``"prismatic"``.
        joint_limits: Tensor ``[dof, 2]`` of (lower, upper) limits: radians for revolute joints (one turn,
            (-pi, pi), where the URDF gives none), metres for prismatic ones, and the sampling window (-pi, pi)
            for continuous joints, which have no limits and wrap (see :meth:`wrap`).
        reach: Upper bound of the distance from the base to the end link, in metres: the sum of the joint
            origins' translation lengths along the chain plus the largest travel of each prismatic joint.
        task_dim: 2 for the planar arm (x, y), 3 otherwise (x, y, z).
        end_link: Name of the end-effector link.
        base_link: Name of the link whose frame the poses are expressed in (the chain's first link).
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
        joint_types: tuple[str, ...],
        joint_limits: torch.Tensor,
        reach: float,
        task_dim: int,
        end_link: str,
        urdf_path: Path,
        base_link: str | None = None,
        orientation: torch.Tensor | None,
        ik_solver: Callable[[torch.Tensor, torch.Tensor | None], tuple[torch.Tensor, torch.Tensor]] | None,
        dtype: torch.dtype,
        device: torch.device | str,
    ) -> None:
        self.name = name
        self.dof = len(joint_names)
        self.joint_names = list(joint_names)
        self.joint_types = tuple(joint_types)
        self.reach = float(reach)
        self.task_dim = task_dim
        self.end_link = end_link
        self.base_link = base_link
        self.urdf_path = urdf_path
        self.dtype = dtype
        self.device = torch.device(device)
        self.joint_limits = joint_limits.to(dtype=dtype, device=self.device)
        self.orientation = None if orientation is None else orientation.to(dtype=dtype, device=self.device)
        self._chain = chain
        # float64 CPU master; per-(dtype, device) copies are cast from it, never from each other, so a float32
        # detour does not lose the float64 offsets.
        master = _kernel_from_chain(chain, self.joint_types)
        self._kernels: dict[tuple[torch.dtype, torch.device], _Kernel] = {(torch.float64, torch.device("cpu")): master}
        self._chain_arrays: tuple | None = None
        self._ik_solver = ik_solver

    def __repr__(self) -> str:
        return (
            f"Robot(name={self.name!r}, dof={self.dof}, task_dim={self.task_dim}, end_link={self.end_link!r}, "
            f"dtype={self.dtype}, device={self.device})"
        )

    @property
    def geometric(self) -> Robot:
        """The chain alone, without a learned correction: the robot itself (a calibrated robot's corrected URDF)."""
        return self

    @property
    def joint_map(self):
        """None: the poses are the chain's at the readings (a calibrated robot's learned correction otherwise,
        :class:`torchik.calibration.JointResidual`)."""
        return None

    @property
    def has_ik(self) -> bool:
        """Whether :meth:`ik` (closed form) is available."""
        return self._ik_solver is not None

    @property
    def chain(self) -> pk.SerialChain:
        """The pytorch-kinematics serial chain (float64, CPU, origins from yourdfpy) the kinematics is read from.

        For comparisons and for pytorch-kinematics' own tools; copy it before changing it (``copy.deepcopy``).
        """
        return self._chain

    def to(self, dtype: torch.dtype | None = None, device: torch.device | str | None = None) -> Robot:
        """Return a copy whose ``joint_limits`` and ``orientation`` live in ``dtype`` / on ``device``.

        The computations always follow the input's dtype and device; this only moves the attributes.

        Args:
            dtype: New floating-point dtype; ``None`` keeps the current one.
            device: New device; ``None`` keeps the current one.

        Returns:
            A new :class:`Robot` (``self`` is unchanged).

        Raises:
            TypeError: If ``dtype`` is not a floating-point dtype.
            ValueError: If ``device`` is not available.
        """
        new = copy.copy(self)
        new.dtype = self.dtype if dtype is None else check_float_dtype("Robot.to", "dtype", dtype)
        new.device = self.device if device is None else resolve_device("Robot.to", "device", device)
        new.joint_limits = self.joint_limits.to(dtype=new.dtype, device=new.device)
        if self.orientation is not None:
            new.orientation = self.orientation.to(dtype=new.dtype, device=new.device)
        return new

    def _kernel(self, like: torch.Tensor) -> _Kernel:
        key = (like.dtype, like.device)
        kernel = self._kernels.get(key)
        if kernel is None:
            kernel = self._kernels[(torch.float64, torch.device("cpu"))].to(like.dtype, like.device)
            self._kernels[key] = kernel
        return kernel

    def _check_theta(self, theta: torch.Tensor, method: str, check_finite: bool) -> None:
        if not isinstance(theta, torch.Tensor):
            raise TypeError(f"Robot.{method}: theta must be a torch.Tensor, got {type(theta).__name__}")
        if not theta.is_floating_point():
            raise TypeError(f"Robot.{method}: theta must be a floating-point tensor, got {theta.dtype}")
        if theta.ndim == 0 or theta.shape[-1] != self.dof:
            raise ValueError(
                f"Robot.{method}: theta must have shape [..., {self.dof}] for {self.name!r}, "
                f"got {tuple(theta.shape)}"
            )
        if check_finite and not bool(torch.isfinite(theta).all()):
            raise ValueError(f"Robot.{method}: theta must be finite, got NaN or inf")

    def _run(self, theta: torch.Tensor, jacobian: bool) -> tuple[torch.Tensor, torch.Tensor | None]:
        kernel = self._kernel(theta)
        flat = theta if theta.ndim == 2 else theta.reshape(-1, self.dof)
        if flat.shape[0] <= _CHUNK:
            pose, jac = _forward(kernel, flat, jacobian)
        else:
            parts = [_forward(kernel, chunk, jacobian) for chunk in flat.split(_CHUNK)]
            pose = torch.cat([p for p, _ in parts])
            jac = torch.cat([j for _, j in parts]) if jacobian else None
        if theta.ndim == 2:  # at batch 1 a reshape costs as much as a small product
            return pose, jac
        lead = theta.shape[:-1]
        return pose.reshape(*lead, 4, 4), None if jac is None else jac.reshape(*lead, 6, self.dof)

    def serial_chain_arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The chain as plain float64 arrays, base to tip, for compiled kernels (:mod:`torchik.ik._compiled`).

        Read from the same pytorch-kinematics chain as the torch kernel: step s multiplies the pose by
        ``origins[s]`` and then, if ``joint[s] >= 0``, by the motion of actuated joint ``joint[s]`` about (or,
        prismatic, along) its unit ``axis`` in the joint frame (Rodrigues' rotation or the translation q·axis).

        Returns:
            ``(origins [S, 4, 4], joint [S] int64, axis [dof, 3], prismatic [dof] bool)``, read-only arrays;
            ``joint[s]`` is -1 for a fixed joint, whose whole transform is ``origins[s]``.
        """
        if self._chain_arrays is None:
            master = self._kernels[(torch.float64, torch.device("cpu"))]
            origins = np.empty((len(master.steps), 4, 4))
            joint = np.full(len(master.steps), -1, dtype=np.int64)
            for s, step in enumerate(master.steps):
                if isinstance(step, int):
                    origins[s], joint[s] = master.offsets[step].numpy(), step
                else:
                    origins[s] = step[0].numpy()
            axis = np.ascontiguousarray(master.axes[:, :3, 0].numpy())
            prismatic = np.array([t == "prismatic" for t in self.joint_types], dtype=np.bool_)
            arrays = (origins, joint, axis, prismatic)
            for a in arrays:
                a.setflags(write=False)
            self._chain_arrays = arrays
        return self._chain_arrays

    def fk_pose(self, theta: torch.Tensor, *, check_finite: bool = True) -> torch.Tensor:
        """End-effector pose (homogeneous transform in the base frame).

        Args:
            theta: Joint values: radians, metres for prismatic joints.
            check_finite: Refuse NaN and inf in ``theta``. This costs one device-to-host synchronisation;
                loops whose iterates are known to be finite pass ``False``.

        Returns:
            The 4x4 pose of :attr:`end_link`.

        Shape:
            - theta: ``[..., dof]``
            - output: ``[..., 4, 4]``

        Raises:
            TypeError: If ``theta`` is not a floating-point tensor.
            ValueError: If the last dimension of ``theta`` is not :attr:`dof`, or (``check_finite``) ``theta``
                holds NaN or inf.
        """
        self._check_theta(theta, "fk_pose", check_finite)
        return self._run(theta, jacobian=False)[0]

    def fk(self, theta: torch.Tensor, *, check_finite: bool = True) -> torch.Tensor:
        """End-effector position (forward kinematics).

        Args:
            theta: Joint values: radians, metres for prismatic joints.
            check_finite: As in :meth:`fk_pose`.

        Returns:
            The end-effector position in metres: (x, y) for the planar arm, (x, y, z) otherwise.

        Shape:
            - theta: ``[..., dof]``
            - output: ``[..., task_dim]``

        Raises:
            TypeError: If ``theta`` is not a floating-point tensor.
            ValueError: As in :meth:`fk_pose`.
        """
        self._check_theta(theta, "fk", check_finite)
        return self._run(theta, jacobian=False)[0][..., : self.task_dim, 3]

    def jacobian(self, theta: torch.Tensor, *, check_finite: bool = True) -> torch.Tensor:
        """Geometric Jacobian of the end-effector in the base frame.

        Rows 0-2 are the linear velocity, rows 3-5 the angular velocity: ``[v; w] = J @ dtheta``. A revolute or
        continuous joint with world axis z at p contributes ``[z x (p_end - p); z]``, a prismatic one ``[z; 0]``.

        Args:
            theta: Joint values: radians, metres for prismatic joints.
            check_finite: As in :meth:`fk_pose`.

        Returns:
            The 6 x dof geometric Jacobian.

        Shape:
            - theta: ``[..., dof]``
            - output: ``[..., 6, dof]``

        Raises:
            TypeError: If ``theta`` is not a floating-point tensor.
            ValueError: As in :meth:`fk_pose`.
        """
        self._check_theta(theta, "jacobian", check_finite)
        return self._run(theta, jacobian=True)[1]

    def pose_and_jacobian(
        self, theta: torch.Tensor, *, check_finite: bool = True
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """End-effector pose and geometric Jacobian from one forward-kinematics pass.

        Iterative IK needs both at every step; computing them together shares the chain product.

        Args:
            theta: Joint values: radians, metres for prismatic joints.
            check_finite: As in :meth:`fk_pose`.

        Returns:
            ``(pose, jacobian)`` as returned by :meth:`fk_pose` and :meth:`jacobian`.

        Shape:
            - theta: ``[..., dof]``
            - pose: ``[..., 4, 4]``
            - jacobian: ``[..., 6, dof]``

        Raises:
            TypeError: If ``theta`` is not a floating-point tensor.
            ValueError: As in :meth:`fk_pose`.
        """
        self._check_theta(theta, "pose_and_jacobian", check_finite)
        return self._run(theta, jacobian=True)

    def position_jacobian(self, theta: torch.Tensor, *, check_finite: bool = True) -> torch.Tensor:
        """Jacobian of :meth:`fk` (the first ``task_dim`` rows of :meth:`jacobian`).

        Args:
            theta: Joint values: radians, metres for prismatic joints.
            check_finite: As in :meth:`fk_pose`.

        Returns:
            d fk / d theta.

        Shape:
            - theta: ``[..., dof]``
            - output: ``[..., task_dim, dof]``

        Raises:
            TypeError: If ``theta`` is not a floating-point tensor.
            ValueError: As in :meth:`fk_pose`.
        """
        self._check_theta(theta, "position_jacobian", check_finite)
        return self._run(theta, jacobian=True)[1][..., : self.task_dim, :]

    def wrap(self, theta: torch.Tensor) -> torch.Tensor:
        """Wrap the continuous joints into (-pi, pi]; other joints are returned unchanged.

        Args:
            theta: Joint values.

        Returns:
            ``theta`` with each continuous joint's value replaced by the angle in (-pi, pi] of the same
            direction; ``theta`` itself when the robot has no continuous joint.

        Shape:
            - theta: ``[..., dof]``
            - output: ``[..., dof]``

        Raises:
            TypeError: If ``theta`` is not a floating-point tensor.
            ValueError: If the last dimension of ``theta`` is not :attr:`dof`.
        """
        self._check_theta(theta, "wrap", check_finite=False)
        continuous = self._kernel(theta).continuous
        if continuous is None:
            return theta
        wrapped = math.pi - torch.remainder(math.pi - theta, 2 * math.pi)
        # remainder can round up to exactly 2 pi for inputs just above pi, which would give -pi.
        wrapped = torch.where(wrapped > -math.pi, wrapped, wrapped + 2 * math.pi)
        return torch.where(continuous, wrapped, theta)

    def within_limits(self, theta: torch.Tensor, tol: float = 0.0) -> torch.Tensor:
        """Whether every joint lies within its limits (continuous joints always do).

        Args:
            theta: Joint values.
            tol: Slack added on both sides of each limit (radians or metres), >= 0.

        Returns:
            One bool per configuration; False wherever a value is NaN or infinite.

        Shape:
            - theta: ``[..., dof]``
            - output: ``[...]``, bool

        Raises:
            TypeError: If ``theta`` is not a floating-point tensor or ``tol`` is not a real number.
            ValueError: If the last dimension of ``theta`` is not :attr:`dof`, or ``tol`` is negative or
                not finite.
        """
        self._check_theta(theta, "within_limits", check_finite=False)
        tol = check_number("Robot.within_limits", "tol", tol, positive=False)
        limits = self.joint_limits.to(dtype=theta.dtype, device=theta.device)
        inside = (theta >= limits[:, 0] - tol) & (theta <= limits[:, 1] + tol)
        continuous = self._kernel(theta).continuous
        if continuous is not None:
            inside = inside | (continuous & torch.isfinite(theta))
        return inside.all(dim=-1)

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
            - x: ``[..., task_dim]``
            - theta: ``[..., dof]``
            - reachable: ``[...]``, bool

        Raises:
            TypeError: If ``x`` is not a floating-point tensor.
            ValueError: If the robot has no closed-form IK, or ``x`` has the wrong last dimension or holds
                NaN or inf.
        """
        if self._ik_solver is None:
            raise ValueError(
                f"Robot.ik: no closed-form IK for {self.name!r} with end link {self.end_link!r}; "
                f"it exists only for the built-ins {list(BUILTIN_ROBOTS)} with end link {_END_LINK!r}"
            )
        if not isinstance(x, torch.Tensor):
            raise TypeError(f"Robot.ik: x must be a torch.Tensor, got {type(x).__name__}")
        if not x.is_floating_point():
            raise TypeError(f"Robot.ik: x must be a floating-point tensor, got {x.dtype}")
        if x.ndim == 0 or x.shape[-1] != self.task_dim:
            raise ValueError(
                f"Robot.ik: x must have shape [..., {self.task_dim}] for {self.name!r}, got {tuple(x.shape)}"
            )
        if not bool(torch.isfinite(x).all()):
            raise ValueError("Robot.ik: x must be finite, got NaN or inf")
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
        if getattr(joint, "mimic", None) is not None:
            raise ValueError(
                f"{where} mimics joint {joint.mimic.joint!r}; mimic joints are not supported, make it independent"
            )
        if joint.type == "prismatic" and (joint.limit is None or joint.limit.lower is None or joint.limit.upper is None):
            raise ValueError(f"{where} is prismatic without <limit lower=... upper=...>; its travel is needed")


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
        name_or_path: ``"planar2r"``, ``"puma560"``, ``"hp6"`` or the path of a URDF file.
        base_link: The link whose frame the kinematics is expressed in; the joints between it and
            ``end_link`` make the chain (e.g. one arm of a dual-arm torso, or the arm of a mobile
            manipulator without its base). Default: the root of the tree that holds ``end_link``.
        end_link: End-effector link; default ``"tool0"`` for the built-ins, else the only leaf link (below
            ``base_link`` when given). Closed-form IK is available for the built-ins with the default base
            and end links only.
        dtype: Floating-point dtype of ``joint_limits`` and ``orientation`` (computations follow their inputs).
        device: device of ``joint_limits`` and ``orientation``.

    Returns:
        The :class:`Robot`.

    Warns:
        UserWarning: When the chain ends in a prismatic joint after three or more revolute ones (a gripper
            finger) or has more than 7 actuated joints; the message names the joints.

    Raises:
        TypeError: For arguments of the wrong type.
        ValueError: If the name is neither a built-in nor an existing file, the file is not valid XML or
            declares XML entities, the URDF is malformed (a joint with a zero or non-finite axis, a non-finite
            origin, non-finite limits or lower > upper, a mimic or unsupported joint on the chain), the end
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
    if builtin:
        path = builtin_urdf_path(name_str)
        end_link = _END_LINK if end_link is None else end_link
    else:
        path = Path(name_str)
        if not path.is_file():
            raise ValueError(
                f"load_robot: {name_str!r} is neither a built-in robot {list(BUILTIN_ROBOTS)} nor a URDF file"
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
    limits = torch.tensor([_limits(j) for j in actuated], dtype=torch.float64)
    has_ik = builtin and end_link == _END_LINK and base_link == "base_link"
    orientation = None
    if has_ik and name_str in _ORIENTATION:
        orientation = torch.tensor(_ORIENTATION[name_str], dtype=torch.float64)
    return Robot(
        name=name_str if builtin else model.robot.name,
        chain=chain,
        joint_names=joint_names,
        joint_types=tuple(j.type for j in actuated),
        joint_limits=limits,
        reach=_reach(path_joints),
        task_dim=task_dim or (2 if name_str == "planar2r" else 3),
        base_link=base_link,
        end_link=end_link,
        urdf_path=path,
        orientation=orientation,
        ik_solver=_IK_SOLVERS[name_str] if has_ik else None,
        dtype=dtype,
        device=device,
    )


def orthonormalize(pose: torch.Tensor) -> torch.Tensor:
    """The nearest rigid transform of each (rounded or slightly skewed) pose: rotation by SVD, last row 0 0 0 1.

    The rotation becomes ``U Vᵀ`` of ``R = U Σ Vᵀ`` (the orthonormal matrix nearest in the Frobenius norm), with the
    sign of the last singular direction flipped where that is needed for det +1; the translation is kept.

    Args:
        pose: Homogeneous transforms. Shape ``[..., 4, 4]``.

    Returns:
        Rigid transforms, same shape and dtype.

    Raises:
        TypeError: For a non-tensor or a non-floating-point tensor.
        ValueError: For a wrong shape or non-finite values.
    """
    if not isinstance(pose, torch.Tensor) or not pose.is_floating_point():
        kind = pose.dtype if isinstance(pose, torch.Tensor) else type(pose).__name__
        raise TypeError(f"orthonormalize: pose must be a floating-point tensor, got {kind}")
    if pose.ndim < 2 or pose.shape[-2:] != (4, 4):
        raise ValueError(f"orthonormalize: pose must have shape [..., 4, 4], got {tuple(pose.shape)}")
    if not bool(torch.isfinite(pose).all()):
        raise ValueError("orthonormalize: pose contains NaN or inf")
    u, _, vh = torch.linalg.svd(pose[..., :3, :3])
    sign = torch.sign(torch.linalg.det(u @ vh))
    u = torch.cat([u[..., :2], u[..., 2:] * sign[..., None, None]], dim=-1)
    out = torch.zeros_like(pose)
    out[..., :3, :3] = u @ vh
    out[..., :3, 3] = pose[..., :3, 3]
    out[..., 3, 3] = 1.0
    return out
