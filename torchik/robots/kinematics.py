"""The serial-chain kinematics kernel: end pose and geometric Jacobian of a batch of joint values.

:class:`Kernel` holds one chain's constants (joint origins, axes, joint types) read from the float64
pytorch-kinematics chain that :mod:`torchik.robots.urdf` builds; :meth:`torchik.robots.Robot.serial_chain_arrays`
exports the same constants to the compiled kernels, so every FK of the package reads one chain; calibration runs
its corrected chains on this kernel with other origins (:meth:`Kernel.with_origins`,
:meth:`torchik.robots.Robot.fk_pose_with_origins`).

The kernel builds every joint's transform in one batched product (Rodrigues' formula as a linear map of
(cos q, sin q, 1 - cos q, q)), then multiplies the chain's 4x4 transforms in order with the same batched products
pytorch-kinematics uses, so on the CPU its poses equal pytorch-kinematics' bit for bit for axis-aligned joint axes
(all shipped URDFs), and to rounding otherwise. It takes a few dozen torch operations per call instead of
pytorch-kinematics' hundreds.

:func:`_forward_narrow` and :func:`_forward_wide` compute the same products (bit for bit): they are two speed
strategies, ``bmm`` for small batches (fewest ops) and elementwise products streaming over the batch for large
ones; ``scripts/bench_fk.py`` measures both sides of :data:`WIDE`.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import TYPE_CHECKING

import torch

if TYPE_CHECKING:
    import pytorch_kinematics as pk

CHUNK = 1 << 15
"""Rows per kernel call: larger batches run in chunks, so the work tensors stay below ~100 MB."""

WIDE = 192
"""Batches larger than this take :func:`_forward_wide` (elementwise products), smaller ones ``bmm`` (fewer ops)."""


@dataclass(frozen=True)
class Kernel:
    """The constants of one chain, in one dtype and on one device, for :func:`run_kernel`.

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
        - names: base to tip, the URDF joint of each step
        - coupling: ``[motions, dof]``, or None when each actuated joint of the chain is a joint of its own: with mimic
          joints the chain's ``motions`` actuated joints take the values ``coupling @ theta + coupling_offset``
          (a mimic joint ``q = m q_leader + o``: row ``m`` at its leader's column, offset ``o``); ``basis``,
          ``const``, ``offsets``, ``axes`` and ``revolute`` then run over the motions and the Jacobian is the motions'
          Jacobian times ``coupling`` (the leader's column gains ``m`` times the mimic's)
        - coupling_offset: ``[motions]``, or None with ``coupling``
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
    names: tuple[str, ...]
    coupling: torch.Tensor | None = None
    coupling_offset: torch.Tensor | None = None

    def to(self, dtype: torch.dtype, device: torch.device) -> Kernel:
        def move(t):
            return None if t is None else t.to(dtype=dtype if t.is_floating_point() else t.dtype, device=device)

        return Kernel(
            basis=move(self.basis),
            const=move(self.const),
            one=move(self.one),
            last=move(self.last),
            offsets=move(self.offsets),
            steps=tuple(s if isinstance(s, int) else move(s) for s in self.steps),
            axes=move(self.axes),
            revolute=move(self.revolute),
            continuous=move(self.continuous),
            names=self.names,
            coupling=move(self.coupling),
            coupling_offset=move(self.coupling_offset),
        )

    def with_origins(self, origins: torch.Tensor) -> Kernel:
        """The same chain with the step origins ``origins [S, 4, 4]`` (in the kernel's dtype and device), the layout
        of :meth:`torchik.robots.Robot.serial_chain_arrays`."""
        actuated = [s for s, step in enumerate(self.steps) if isinstance(step, int)]
        steps = tuple(step if isinstance(step, int) else origins[s : s + 1] for s, step in enumerate(self.steps))
        return dataclasses.replace(self, offsets=origins[actuated], steps=steps)


def kernel_from_chain(
    chain: pk.SerialChain, joint_types: tuple[str, ...], coupling: tuple[torch.Tensor, torch.Tensor] | None = None
) -> Kernel:
    """Read offsets, axes and joint types of a float64 pytorch-kinematics serial chain into a :class:`Kernel`.

    ``joint_types`` are the robot's joints' (its ``dof`` independent joints); ``coupling`` (``[motions, dof]`` and
    ``[motions]``, float64) maps them to the chain's actuated joints where some mimic others (see :class:`Kernel`).
    """
    f64 = torch.float64
    names = chain.get_joint_parameter_names()
    basis, const, offsets, axes, steps, step_names = [], [], [], [], [], []
    for frame_name in chain.get_frame_names(exclude_fixed=False)[1:]:  # the root frame is the identity
        frame = chain.find_frame(frame_name)
        step_names.append(frame.joint.name)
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
    # the chain's own joints move as their URDF type says (a mimic joint's motion is its own, not its leader's)
    prismatic = torch.tensor([chain.find_frame(f).joint.joint_type == "prismatic"
                              for f in chain.get_frame_names(exclude_fixed=True)])
    continuous = torch.tensor([t == "continuous" for t in joint_types])
    return Kernel(
        basis=torch.stack(basis),
        const=torch.stack(const),
        one=torch.ones((), dtype=f64),
        last=torch.tensor([[0.0], [0.0], [0.0], [1.0]], dtype=f64),
        offsets=torch.stack(offsets),
        steps=tuple(steps),
        axes=torch.stack(axes),
        revolute=(~prismatic).reshape(-1, 1, 1) if prismatic.any() else None,
        continuous=continuous if continuous.any() else None,
        names=tuple(step_names),
        coupling=None if coupling is None else coupling[0].to(f64),
        coupling_offset=None if coupling is None else coupling[1].to(f64),
    )


def _forward_narrow(kernel: Kernel, theta: torch.Tensor, jacobian: bool) -> tuple[torch.Tensor, torch.Tensor | None]:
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


def _forward_wide(kernel: Kernel, theta: torch.Tensor, jacobian: bool) -> tuple[torch.Tensor, torch.Tensor | None]:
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


def run_kernel(kernel: Kernel, theta: torch.Tensor, jacobian: bool) -> tuple[torch.Tensor, torch.Tensor | None]:
    """Unchecked kernel: end pose ``[B, 4, 4]`` and, if asked, geometric Jacobian ``[B, 6, dof]`` of ``theta [B, dof]``."""
    if kernel.coupling is not None:
        motions = torch.addmm(kernel.coupling_offset, theta, kernel.coupling.t())
        pose, jac = run_kernel(dataclasses.replace(kernel, coupling=None, coupling_offset=None), motions, jacobian)
        return pose, None if jac is None else jac @ kernel.coupling
    if theta.shape[0] > WIDE:
        return _forward_wide(kernel, theta, jacobian)
    return _forward_narrow(kernel, theta, jacobian)
