"""``HybridIK``: the study's position solver, a fitted local model's estimate refined by damped least squares."""

from __future__ import annotations

import torch
from torch import Tensor, nn

from torchik.ik.checks import check_position_targets
from torchik.ik.refine import check_targets, refine
from torchik.ik.solution import IKSolution
from torchik.models.base import LocalModel
from torchik.robots import Robot

__all__ = ["HybridIK"]


class HybridIK(nn.Module):
    """A local model's estimate refined to machine accuracy (the study's hybrid IK, position targets).

    A local model answers a query in microseconds but only approximately (test errors 1e-7 to 1e-2 rad²); a few
    damped-least-squares steps of :func:`refine` from that estimate reach the target to ``tol``, because the estimate
    lies in the basin of the data set's branch. Targets outside the model's domain (``model.in_domain``) are not
    answered: their ``theta`` is NaN and ``converged`` False.

    Args:
        model: A :class:`~torchik.models.base.LocalModel` mapping positions ``[..., task_dim]`` to joints.
        robot: The robot the model was trained on.
        max_iter: Refinement iterations at most (default 20).
        tol: Position tolerance (m, default 1e-9).
        rot_tol: Orientation tolerance for robots with a fixed orientation (rad, default 1e-7).
        damping: DLS damping (default 1e-12).

    Example:
        >>> from torchik.data import make_dataset, split
        >>> from torchik.models import RBFN
        >>> from torchik.robots import load_robot
        >>> robot = load_robot("puma560")
        >>> train, val, test = split(make_dataset(robot), seed=0)
        >>> solver = HybridIK(RBFN(88, seed=0).fit(train.x, train.theta), robot)
        >>> bool(solver.solve(test.x).converged.all())
        True
    """

    def __init__(
        self, model: LocalModel, robot: Robot, *, max_iter: int = 20, tol: float = 1e-9, rot_tol: float = 1e-7,
        damping: float = 1e-12,
    ) -> None:
        super().__init__()
        if not isinstance(robot, Robot):
            raise TypeError(f"HybridIK: robot must be a torchik Robot, got {type(robot).__name__}")
        if not isinstance(model, LocalModel):
            raise TypeError(f"HybridIK: model must be a fitted torchik LocalModel, got {type(model).__name__}")
        if model.is_fitted and (model.in_features, model.out_features) != (robot.task_dim, robot.dof):
            raise ValueError(
                f"HybridIK: the model maps {model.in_features} -> {model.out_features} but robot {robot.name!r} "
                f"needs {robot.task_dim} -> {robot.dof}"
            )
        if isinstance(max_iter, bool) or not isinstance(max_iter, int) or max_iter < 0:
            raise ValueError(f"HybridIK: max_iter must be an int >= 0, got {max_iter!r}")
        for name, value in (("tol", tol), ("rot_tol", rot_tol), ("damping", damping)):
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise TypeError(f"HybridIK: {name} must be a number, got {type(value).__name__}")
            if not (value >= 0 if name == "damping" else value > 0) or value != value or value == float("inf"):
                raise ValueError(f"HybridIK: {name} must be a finite number {'>= 0' if name == 'damping' else '> 0'}, got {value!r}")
        self.model, self.robot = model, robot
        self.max_iter, self.tol, self.rot_tol, self.damping = max_iter, float(tol), float(rot_tol), float(damping)

    @torch.no_grad()
    def solve(self, target: Tensor) -> IKSolution:
        """Solve position IK: ``theta [..., dof]`` (NaN out of the model's domain) and the other fields ``[...]``.

        Raises:
            TypeError, ValueError: For a non-tensor, integer, wrongly shaped or non-finite target.
        """
        check_targets(self.robot, target, "HybridIK.solve")
        check_position_targets(target, "HybridIK.solve")
        lead = tuple(target.shape[:-1])
        flat = target.reshape(-1, self.robot.task_dim)
        n, dof = flat.shape[0], self.robot.dof
        inside = self.model.in_domain(flat) if n else torch.zeros(0, dtype=torch.bool, device=flat.device)
        nan = float("nan")
        theta = torch.full((n, dof), nan, dtype=flat.dtype, device=flat.device)
        converged = torch.zeros(n, dtype=torch.bool, device=flat.device)
        pos_err = torch.full((n,), nan, dtype=flat.dtype, device=flat.device)
        rot_err = pos_err.clone()
        steps = torch.zeros(n, dtype=torch.long, device=flat.device)
        seeds = torch.zeros(n, dtype=torch.long, device=flat.device)
        if bool(inside.any()):
            r = refine(
                self.robot, self.model(flat[inside]), flat[inside], max_iter=self.max_iter, tol=self.tol,
                rot_tol=self.rot_tol, damping=self.damping,
            )
            theta[inside], converged[inside] = r.theta, r.converged
            pos_err[inside], rot_err[inside], steps[inside], seeds[inside] = r.pos_err, r.rot_err, r.iterations, 1
        return IKSolution(theta, converged, inside, pos_err, rot_err, steps, seeds).reshape(lead)

    def forward(self, target: Tensor) -> Tensor:
        """Joint angles of :meth:`solve` with the implicit-function gradient ``dθ = J⁺ δp`` (minimum norm).

        Shape:
            - target: ``[..., task_dim]``
            - output: ``[..., dof]``
        """
        sol = self.solve(target)
        with torch.no_grad():
            # the rows the solver drives to zero: the position, and the fixed orientation where the robot has one
            rows = self.robot.task_dim + (3 if self.robot.orientation is not None else 0)
            jac = self.robot.jacobian(sol.theta.nan_to_num(0.0))[..., :rows, :]
        return _ImplicitPosition.apply(target, sol.theta, jac)


def target_dim(ctx) -> int:
    return ctx.target_dim


class _ImplicitPosition(torch.autograd.Function):
    """θ(x) with ``dθ = J⁺ [dx; 0]`` for the solver's rows ``J`` (``∂L/∂x`` = the position part of ``(J Jᵀ)⁻¹ J ∂L/∂θ``)."""

    @staticmethod
    def forward(ctx, target: Tensor, theta: Tensor, jac: Tensor) -> Tensor:
        ctx.save_for_backward(jac)
        ctx.target_dim = target.shape[-1]
        return theta.clone()

    @staticmethod
    def backward(ctx, grad_theta: Tensor):
        from torchik.linalg import solve_normal_equations

        (jac,) = ctx.saved_tensors
        j = jac.reshape(-1, *jac.shape[-2:])
        rhs = j @ grad_theta.reshape(-1, j.shape[-1], 1)
        g = solve_normal_equations(j @ j.transpose(-1, -2), rhs, warn=False, what="implicit IK gradient").solution
        return g[..., : target_dim(ctx), 0].reshape(*grad_theta.shape[:-1], -1), None, None
