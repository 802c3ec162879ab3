"""The differentiable :meth:`PoseIK.forward`: ``solve``'s joints with the implicit-function theorem's gradient."""

from __future__ import annotations

import torch
from torch import Tensor

from torchik.geometry import from_target_frame, skew, to_target_frame
from torchik.ik import calibrated
from torchik.ik.motion import polish
from torchik.linalg import solve_normal_equations

__all__ = ["forward"]


def forward(ik, target: Tensor, mask: Tensor | None, near: Tensor | None) -> Tensor:
    """:meth:`PoseIK.forward`: the answer of ``solve`` (converged rows polished to rounding level) through
    :class:`_ImplicitIK`, with the Jacobian of the constrained components at it (in the target frame for a partial
    mask); on a calibrated robot the readings, differentiable through ``Δq``.

    Shape:
        ``target [..., 4, 4]`` or ``[..., 3]``, ``near [..., dof]``; returns ``[..., dof]``.
    """
    sol = ik._solve_chain(target, mask, calibrated.chain_joints(ik, near))
    theta = sol.theta
    if theta.numel() == 0:
        return theta
    goal, m, lead = ik._prepare(target, mask, "PoseIK.forward")
    robot = ik._kin
    with torch.no_grad():
        flat = theta.reshape(-1, robot.dof)
        g, mk = goal.reshape(-1, 4, 4), m.reshape(-1, 6)
        partial = (mk == 0).any(-1)
        polished = polish(robot, flat, g, mk, ik.settings).theta
        flat = torch.where(sol.converged.reshape(-1, 1), polished, flat)
        jac = robot.jacobian(flat)
        jac = torch.where(partial[:, None, None], to_target_frame(g, mk, jac), jac)
        theta, jac = flat.reshape(theta.shape), jac.reshape(*lead, *jac.shape[-2:])
    theta = _ImplicitIK.apply(target, theta, jac, m)
    # a calibrated robot: readings θ with θ + Δq(θ) = φ, differentiable through Δq
    return theta if ik._map is None else ik._map.inverse(theta)


class _ImplicitIK(torch.autograd.Function):
    """θ(T) with the implicit-function gradient ``dθ = J⁺ ξ``.

    ``ξ`` is the target's twist (``δp``, and ``δω`` with ``δR = [δω]× R``), rotated into the target frame and masked
    like the rows of ``jac`` for a partial mask; the backward pass maps ``g = J⁺ᵀ ∂L/∂θ`` back to the target's entries:
    ``∂L/∂p = g_p`` and ``∂L/∂R = ½ [g_ω]× R`` (the adjoint of ``δR ↦ vee(skew(δR Rᵀ))``).
    """

    @staticmethod
    def forward(ctx, target: Tensor, theta: Tensor, jac: Tensor, mask: Tensor) -> Tensor:
        ctx.save_for_backward(target, jac, mask)
        return theta.clone()

    @staticmethod
    def backward(ctx, grad_theta: Tensor):
        target, jac, mask = ctx.saved_tensors
        j = jac.reshape(-1, *jac.shape[-2:])
        mk = mask.reshape(-1, 6)
        eye = torch.diag_embed(1.0 - mk)  # free rows: an identity block keeps the Gram matrix invertible
        gram = j @ j.transpose(-1, -2) + eye
        rhs = j @ grad_theta.reshape(-1, j.shape[-1], 1)
        g = solve_normal_equations(gram, rhs, warn=False, what="implicit IK gradient").solution[..., 0] * mk
        position = target.shape[-1] != 4 or target.ndim < 2 or target.shape[-2] != 4
        if position:
            rot = torch.eye(3, dtype=g.dtype, device=g.device).expand(g.shape[0], 3, 3)
        else:
            rot = target.reshape(-1, 4, 4)[:, :3, :3]
        partial = (mk == 0).any(-1)
        # rows were rotated into the target frame (R*ᵀ): back to the base frame
        g = torch.where(partial[:, None], from_target_frame(rot, mk, g), g)
        gp, gw = g[:, :3], g[:, 3:]
        if position:
            return gp.reshape(target.shape), None, None, None
        grad = torch.zeros_like(target).reshape(-1, 4, 4)
        grad[:, :3, 3] = gp
        grad[:, :3, :3] = 0.5 * skew(gw) @ rot
        return grad.reshape(target.shape), None, None, None
