"""Hybrid inverse kinematics: a learned local model's estimate refined to machine-level accuracy.

A local model answers an IK query in microseconds but only approximately (the study's test errors are
1e-7 to 1e-2 rad²). A few iterations of damped least squares (DLS) started from that estimate reach the
target to 1e-9 m, because the estimate already lies in the basin of the right branch. ``LearnedIK`` chains
the two and reports queries the model does not know (``in_domain`` false) instead of answering them.

The error driven to zero is the position error and, for robots with a fixed orientation (the 6R arms of the
study), the orientation error of the end effector, so the refined answer stays on the data set's
orientation and branch.
"""

from __future__ import annotations

from typing import NamedTuple

import torch
from torch import Tensor

from torchik.linalg import damped_least_squares
from torchik.models.base import LocalModel
from torchik.robots import Robot

__all__ = ["IKSolution", "LearnedIK", "refine", "pose_error"]


class IKSolution(NamedTuple):
    """Answer of :meth:`LearnedIK.solve`.

    Attributes:
        theta: Joint angles; NaN where the target is out of the model's domain. Shape ``[..., dof]``.
        converged: True where the target was reached within the tolerance. Shape ``[...]``.
        in_domain: True where the model knows the target's region. Shape ``[...]``.
    """

    theta: Tensor
    converged: Tensor
    in_domain: Tensor


def pose_error(robot: Robot, pose: Tensor, target: Tensor, orientation: Tensor | None) -> Tensor:
    """Task-space error of a pose: position error, then (with an orientation) the rotation error.

    The rotation error is ``½ Σ_i r_i × r*_i`` over the columns of the current and target rotation matrices,
    the usual first-order rotation vector that vanishes exactly at the target orientation.

    Args:
        robot: The robot (for ``task_dim``).
        pose: End-effector poses. Shape ``[B, 4, 4]``.
        target: Target positions. Shape ``[B, task_dim]``.
        orientation: Target rotation, or None for position only. Shape ``[3, 3]``.

    Returns:
        The stacked error. Shape ``[B, task_dim]`` or ``[B, task_dim + 3]``.
    """
    err = target - pose[:, : robot.task_dim, 3]
    if orientation is None:
        return err
    rot = pose[:, :3, :3]
    rot_err = 0.5 * torch.cross(rot, orientation.expand_as(rot), dim=-2).sum(dim=-1)
    return torch.cat([err, rot_err], dim=-1)


def _check_targets(robot: Robot, x: Tensor, owner: str) -> None:
    if not isinstance(x, Tensor):
        raise TypeError(f"{owner}: targets must be a torch.Tensor, got {type(x).__name__}")
    if x.ndim == 0 or x.shape[-1] != robot.task_dim:
        raise ValueError(
            f"{owner}: targets must have shape [..., {robot.task_dim}] for {robot.name!r}, got {tuple(x.shape)}"
        )
    if not bool(torch.isfinite(x).all()):
        raise ValueError(f"{owner}: targets contain NaN or inf; expected finite positions")


def refine(
    robot: Robot,
    theta0: Tensor,
    target: Tensor,
    *,
    max_iter: int = 20,
    tol: float = 1e-9,
    rot_tol: float = 1e-7,
    damping: float = 1e-12,
    max_step: float = 0.5,
    orientation: Tensor | None | str = "robot",
) -> tuple[Tensor, Tensor]:
    """Batched damped-least-squares IK refinement from initial joint angles.

    Each iteration solves ``Δθ = Jᵀ (J Jᵀ + λ I)⁻¹ e`` with ``J`` the geometric Jacobian rows that match the
    error ``e`` (position, plus orientation when the robot has a fixed one); a step longer than ``max_step``
    is scaled down to it, so a poor seed near a singularity cannot jump across the workspace. Converged
    queries are frozen.

    Args:
        robot: The robot.
        theta0: Initial joint angles, e.g. a local model's prediction. Shape ``[..., dof]``.
        target: Target end-effector positions. Shape ``[..., task_dim]``.
        max_iter: Maximum number of iterations.
        tol: Position tolerance in metres.
        rot_tol: Orientation tolerance (norm of the rotation error, radians).
        damping: λ, the DLS damping added to ``J Jᵀ`` (m² / rad²). Small, because the seeds are close:
            a larger λ slows convergence at the workspace boundary (the planar arm's θ2 = 0).
        max_step: Largest joint step per iteration (Euclidean norm, radians).
        orientation: ``"robot"`` uses ``robot.orientation`` (None for the planar arm and plain URDFs); a
            ``[3, 3]`` rotation or None overrides it.

    Returns:
        ``(theta, converged)`` with shapes ``[..., dof]`` and ``[...]``.

    Raises:
        ValueError: On mismatched shapes, non-finite inputs or bad settings.

    Example:
        >>> from torchik.data import make_dataset
        >>> from torchik.robots import load_robot
        >>> robot = load_robot("puma560")
        >>> data = make_dataset(robot)
        >>> theta, ok = refine(robot, data.theta + 0.05, data.x)
        >>> bool(ok.all())
        True
    """
    _check_targets(robot, target, "refine")
    if not isinstance(theta0, Tensor) or theta0.shape[-1:] != (robot.dof,):
        shape = tuple(theta0.shape) if isinstance(theta0, Tensor) else type(theta0).__name__
        raise ValueError(f"refine: theta0 must have shape [..., {robot.dof}] for {robot.name!r}, got {shape}")
    if theta0.shape[:-1] != target.shape[:-1]:
        raise ValueError(
            f"refine: theta0 {tuple(theta0.shape)} and target {tuple(target.shape)} must share leading dimensions"
        )
    if not bool(torch.isfinite(theta0).all()):
        raise ValueError("refine: theta0 contains NaN or inf; expected finite joint angles")
    if not (isinstance(max_iter, int) and max_iter >= 0):
        raise ValueError(f"refine: max_iter must be a non-negative int, got {max_iter!r}")
    for name, value in (("tol", tol), ("rot_tol", rot_tol)):
        if not value > 0:
            raise ValueError(f"refine: {name} must be positive, got {value!r}")
    if not damping >= 0:
        raise ValueError(f"refine: damping must be non-negative, got {damping!r}")
    if not max_step > 0:
        raise ValueError(f"refine: max_step must be positive, got {max_step!r}")
    if isinstance(orientation, str):
        if orientation != "robot":
            raise ValueError(f"refine: orientation must be 'robot', None or a [3, 3] tensor, got {orientation!r}")
        orientation = robot.orientation
    if orientation is not None:
        orientation = orientation.to(dtype=theta0.dtype, device=theta0.device)
        if orientation.shape != (3, 3):
            raise ValueError(f"refine: orientation must have shape [3, 3], got {tuple(orientation.shape)}")

    lead = theta0.shape[:-1]
    theta = theta0.reshape(-1, robot.dof).clone()
    goal = target.reshape(-1, robot.task_dim).to(theta.dtype)
    # Error rows: position, then orientation; they are the Jacobian's leading rows (a 3-D task space with
    # orientation uses all six, a planar or position-only task its first task_dim).
    rows = robot.task_dim + (3 if orientation is not None else 0)
    converged = torch.zeros(theta.shape[0], dtype=torch.bool, device=theta.device)
    # The unconverged queries are worked on as compact tensors; converged ones are written back and dropped.
    index = torch.arange(theta.shape[0], device=theta.device)
    work, work_goal = theta, goal
    for iteration in range(max_iter + 1):
        pose, jac = robot.pose_and_jacobian(work)
        err = pose_error(robot, pose, work_goal, orientation)
        done = err[:, : robot.task_dim].norm(dim=-1) <= tol
        if orientation is not None:
            done &= err[:, robot.task_dim :].norm(dim=-1) <= rot_tol
        if bool(done.any()):
            theta[index[done]] = work[done]
            converged[index[done]] = True
            keep = ~done
            work, work_goal, index, jac, err = work[keep], work_goal[keep], index[keep], jac[keep], err[keep]
        if index.numel() == 0 or iteration == max_iter:
            break
        step = damped_least_squares(jac[:, :rows], err, damping)
        norm = step.norm(dim=-1, keepdim=True)
        work = work + step * (max_step / norm.clamp_min(max_step))
    theta[index] = work
    return theta.reshape(*lead, robot.dof), converged.reshape(lead)


class LearnedIK:
    """Learned seed plus refinement: a fitted local model's estimate refined by damped least squares.

    Args:
        model: A fitted :class:`~torchik.models.base.LocalModel` mapping positions to joint angles.
        robot: The robot the model was trained on.
        max_iter: Refinement iterations at most.
        tol: Position tolerance in metres.
        rot_tol: Orientation tolerance in radians (robots with a fixed orientation).
        damping: DLS damping.

    Example:
        >>> from torchik.data import make_dataset, split
        >>> from torchik.models import RBFN
        >>> from torchik.robots import load_robot
        >>> robot = load_robot("puma560")
        >>> train, val, test = split(make_dataset(robot), seed=0)
        >>> solver = LearnedIK(RBFN(88, seed=0).fit(train.x, train.theta), robot)
        >>> sol = solver.solve(test.x)
        >>> bool(sol.converged.all())
        True
    """

    def __init__(
        self,
        model: LocalModel,
        robot: Robot,
        *,
        max_iter: int = 20,
        tol: float = 1e-9,
        rot_tol: float = 1e-7,
        damping: float = 1e-12,
    ) -> None:
        if not isinstance(model, LocalModel):
            raise TypeError(f"LearnedIK: model must be a torchik LocalModel, got {type(model).__name__}")
        if not isinstance(robot, Robot):
            raise TypeError(f"LearnedIK: robot must be a torchik Robot, got {type(robot).__name__}")
        if model.is_fitted and (model.in_features, model.out_features) != (robot.task_dim, robot.dof):
            raise ValueError(
                f"LearnedIK: the model maps {model.in_features} -> {model.out_features} but robot {robot.name!r} "
                f"needs {robot.task_dim} -> {robot.dof}"
            )
        self.model = model
        self.robot = robot
        self.max_iter = max_iter
        self.tol = tol
        self.rot_tol = rot_tol
        self.damping = damping

    @torch.no_grad()
    def solve(self, x: Tensor) -> IKSolution:
        """Solve IK for target positions.

        Targets outside the model's domain are not answered: their ``theta`` is NaN, ``converged`` and
        ``in_domain`` are False.

        Args:
            x: Target positions. Shape ``[..., task_dim]``.

        Returns:
            :class:`IKSolution` with ``theta [..., dof]``, ``converged [...]`` and ``in_domain [...]``.
        """
        _check_targets(self.robot, x, "LearnedIK.solve")
        flat = x.reshape(-1, self.robot.task_dim)
        inside = self.model.in_domain(flat)
        theta = torch.full((flat.shape[0], self.robot.dof), float("nan"), dtype=x.dtype, device=x.device)
        converged = torch.zeros(flat.shape[0], dtype=torch.bool, device=x.device)
        if bool(inside.any()):
            seed = self.model(flat[inside])
            refined, ok = refine(
                self.robot,
                seed,
                flat[inside],
                max_iter=self.max_iter,
                tol=self.tol,
                rot_tol=self.rot_tol,
                damping=self.damping,
            )
            theta[inside] = refined
            converged[inside] = ok
        lead = x.shape[:-1]
        return IKSolution(theta.reshape(*lead, self.robot.dof), converged.reshape(lead), inside.reshape(lead))
