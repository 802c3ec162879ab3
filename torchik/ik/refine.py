"""Refinement from given joint values: :func:`refine_pose` (the pose solver's bounded Levenberg-Marquardt, one seed
per target, on either backend) and :func:`refine` (the study's damped least squares towards positions at the
robot's fixed orientation, seeded by a local model)."""

from __future__ import annotations

import math

import numpy as np
import torch
from torch import Tensor

from torchik.geometry import rotation_log
from torchik.ik import _torch
from torchik.ik.checks import check_device, check_mask, check_pose_targets, check_theta
from torchik.ik.solution import IKSolution
from torchik.ik.spec import IKSettings
from torchik.linalg import damped_least_squares
from torchik.robots import Robot

__all__ = ["refine", "refine_pose", "check_targets"]


def refine_pose(
    robot: Robot,
    theta0: Tensor,
    target: Tensor,
    *,
    mask: Tensor | None = None,
    backend: str = "auto",
    settings: IKSettings | None = None,
    **options,
) -> IKSolution:
    """Bounded Levenberg-Marquardt from ``theta0`` towards full (or masked) poses: the step of :mod:`torchik.ik.spec`.

    Every seed runs to convergence or ``max_iter`` steps (no give-up rule: there is no other seed to try); the answer
    lies within the joint limits. For a redundant arm the step is the minimum-norm one, so the answer stays near the
    seed.

    Autograd: where ``theta0`` or ``target`` requires grad (and grad mode is on) the iterations run on the torch
    backend and ``theta`` carries the gradient of the unrolled iterations (clipped joints get none).

    Args:
        robot: The robot.
        theta0: Initial joint values, broadcast against the targets. Shape ``[..., dof]``.
        target: Target poses in the base frame. Shape ``[..., 4, 4]``.
        mask: Constrained components, as in :meth:`PoseIK.solve`.
        backend: ``"auto"``, ``"compiled"`` or ``"torch"`` (see :data:`torchik.ik.backends.BACKENDS`).
        settings: An :class:`IKSettings` (default its defaults: 12 steps, 1e-6 m, 1e-6 rad).
        **options: Settings overriding ``settings`` (``max_iter``, ``tol``, ``rot_tol``, ``damping``, ...).

    Returns:
        :class:`IKSolution` ``[...]`` (``in_domain`` True, ``seeds`` 1, or 0 for targets beyond the reach).

    Raises:
        TypeError, ValueError: For bad inputs or settings (naming ``refine_pose`` and the argument).
    """
    from torchik.ik.backends import BACKENDS, compiled_arm
    from torchik import _numba

    owner = "refine_pose"
    if not isinstance(robot, Robot):
        raise TypeError(f"{owner}: robot must be a torchik Robot, got {type(robot).__name__}")
    check_pose_targets(target, owner)
    lead = tuple(target.shape[:-2])
    theta0 = check_theta(theta0, robot.dof, lead, owner)
    if settings is not None and not isinstance(settings, IKSettings):
        raise TypeError(f"{owner}: settings must be an IKSettings, got {type(settings).__name__}")
    s = (settings or IKSettings()).replace(owner, **options) if options else (settings or IKSettings())
    if backend not in BACKENDS:
        raise ValueError(f"{owner}: backend must be one of {BACKENDS}, got {backend!r}")
    if backend == "compiled" and not _numba.ENV_ENABLED:
        raise ValueError(f"{owner}: backend 'compiled' is unavailable; pip install 'torchik[fast]'")
    m = torch.ones(6, dtype=target.dtype, device=target.device).expand(*lead, 6) if mask is None else check_mask(
        mask, lead, target, owner
    )
    dof = robot.dof
    flat_t = theta0.reshape(-1, dof).to(target.dtype)
    goal = target.reshape(-1, 4, 4)
    mk = m.reshape(-1, 6)
    partial = (mk == 0).any(-1)
    grad = torch.is_grad_enabled() and (theta0.requires_grad or target.requires_grad)
    if grad and backend == "compiled":
        raise ValueError(f"{owner}: backend 'compiled' has no autograd; use backend='torch' for inputs that require grad")
    compiled = backend == "compiled" or (
        backend == "auto" and not grad and _numba.ENV_ENABLED and target.dtype == torch.float64
        and target.device.type == "cpu"
    )
    if goal.shape[0] == 0:
        return IKSolution.empty(lead, dof, target)
    if compiled:
        if target.device.type != "cpu":
            raise ValueError(f"{owner}: backend 'compiled' runs on the CPU, got {target.device}; use backend='torch'")
        from torchik.ik import _compiled as c

        arm, params = compiled_arm(robot, s)
        arrays = [np.ascontiguousarray(a.detach().cpu().numpy(), dtype=np.float64) for a in (flat_t[:, None], goal, mk)]
        out = c.refine(*arrays, partial.cpu().numpy(), arm, params, False)
        theta, ok, steps, pe, re = (torch.from_numpy(a)[:, 0] for a in out)
        theta, pe, re = theta.to(target.dtype), pe.to(target.dtype), re.to(target.dtype)
    else:
        b = _torch.bounds(robot, target.dtype, target.device)
        r = _torch.refine(robot, flat_t[:, None], goal, mk, partial, b, s, stall=False)
        theta, ok, steps, pe, re = (f[:, 0] for f in r)
    reachable = goal[:, :3, 3].norm(dim=-1) <= robot.reach
    seeds = reachable.long().to(steps.device)
    inside = torch.ones_like(ok)
    return IKSolution(theta, ok, inside, pe, re, steps, seeds).reshape(lead)


def check_targets(robot: Robot, x: Tensor, owner: str) -> None:
    """Raise TypeError/ValueError (naming ``owner``) unless ``x`` is a finite float tensor ``[..., task_dim]``."""
    if not isinstance(x, Tensor):
        raise TypeError(f"{owner}: targets must be a torch.Tensor, got {type(x).__name__}")
    if x.ndim == 0 or x.shape[-1] != robot.task_dim:
        raise ValueError(
            f"{owner}: targets must have shape [..., {robot.task_dim}] for {robot.name!r}, got {tuple(x.shape)}"
        )
    if not x.is_floating_point():
        raise TypeError(f"{owner}: targets must be a floating-point tensor, got {x.dtype}")
    check_device(x, owner, "target")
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
) -> IKSolution:
    """The study's hybrid refinement: damped least squares from a model's estimate towards positions.

    Each iteration solves ``Δθ = Jᵀ (J Jᵀ + λ I)⁻¹ e`` with ``J`` the geometric Jacobian rows matching the error ``e``
    (position, plus the rotation vector ``log(R* Rᵀ)`` when the robot has a fixed orientation); a step longer than
    ``max_step`` is scaled down to it, so a poor seed near a singularity cannot jump across the workspace. Converged
    queries are frozen. No joint limits: the seed's branch is kept.

    Args:
        robot: The robot.
        theta0: Initial joint angles, e.g. a local model's prediction. Shape ``[..., dof]``.
        target: Target end-effector positions. Shape ``[..., task_dim]``.
        max_iter: Maximum number of iterations.
        tol: Position tolerance in metres.
        rot_tol: Orientation tolerance (radians).
        damping: λ, the DLS damping added to ``J Jᵀ``. Small, because the seeds are close: a larger λ slows
            convergence at the workspace boundary (the planar arm's θ2 = 0).
        max_step: Largest joint step per iteration (Euclidean norm, radians).
        orientation: ``"robot"`` uses ``robot.orientation`` (None for the planar arm and plain URDFs); a ``[3, 3]``
            rotation or None overrides it.

    Returns:
        :class:`IKSolution` ``[...]`` (``in_domain`` True, ``seeds`` 1).

    Raises:
        TypeError, ValueError: On mismatched shapes, non-finite inputs or bad settings.

    Example:
        >>> from torchik.data import make_dataset
        >>> from torchik.robots import load_robot
        >>> robot = load_robot("puma560")
        >>> data = make_dataset(robot)
        >>> bool(refine(robot, data.theta + 0.05, data.x).converged.all())
        True
    """
    check_targets(robot, target, "refine")
    if not isinstance(theta0, Tensor) or theta0.shape[-1:] != (robot.dof,):
        shape = tuple(theta0.shape) if isinstance(theta0, Tensor) else type(theta0).__name__
        raise ValueError(f"refine: theta0 must have shape [..., {robot.dof}] for {robot.name!r}, got {shape}")
    check_device(theta0, "refine", "theta0", target.device)
    if theta0.shape[:-1] != target.shape[:-1]:
        raise ValueError(
            f"refine: theta0 {tuple(theta0.shape)} and target {tuple(target.shape)} must share leading dimensions"
        )
    if not theta0.is_floating_point():
        raise TypeError(f"refine: theta0 must be a floating-point tensor, got {theta0.dtype}")
    if not bool(torch.isfinite(theta0).all()):
        raise ValueError("refine: theta0 contains NaN or inf; expected finite joint angles")
    if isinstance(max_iter, bool) or not (isinstance(max_iter, int) and max_iter >= 0):
        raise ValueError(f"refine: max_iter must be a non-negative int, got {max_iter!r}")
    for name, value in (("tol", tol), ("rot_tol", rot_tol)):
        if not value > 0:
            raise ValueError(f"refine: {name} must be positive, got {value!r}")
    if not (damping >= 0 and math.isfinite(damping)):
        raise ValueError(f"refine: damping must be finite and non-negative, got {damping!r}")
    if not max_step > 0:
        raise ValueError(f"refine: max_step must be positive, got {max_step!r}")
    if isinstance(orientation, str):
        if orientation != "robot":
            raise ValueError(f"refine: orientation must be 'robot', None or a [3, 3] tensor, got {orientation!r}")
        orientation = robot.orientation
    if orientation is not None:
        if not isinstance(orientation, Tensor):
            raise TypeError(f"refine: orientation must be a [3, 3] tensor, got {type(orientation).__name__}")
        orientation = orientation.to(dtype=theta0.dtype, device=theta0.device)
        if orientation.shape != (3, 3):
            raise ValueError(f"refine: orientation must have shape [3, 3], got {tuple(orientation.shape)}")
        if not bool(torch.isfinite(orientation).all()):
            raise ValueError("refine: orientation contains NaN or inf; expected a finite rotation matrix")

    lead = theta0.shape[:-1]
    start = theta0.reshape(-1, robot.dof)
    # The output is its own copy: writing the working set back into a tensor it aliases is an error.
    theta = start.clone()
    goal = target.reshape(-1, robot.task_dim).to(theta.dtype)
    rows = robot.task_dim + (3 if orientation is not None else 0)
    n = theta.shape[0]
    converged = torch.zeros(n, dtype=torch.bool, device=theta.device)
    steps = torch.zeros(n, dtype=torch.long, device=theta.device)
    index = torch.arange(n, device=theta.device)
    work, work_goal = start, goal
    for iteration in range(max_iter + 1):
        err = _position_error(robot, work, work_goal, orientation)
        jac = err[1]
        err = err[0]
        done = err[:, : robot.task_dim].norm(dim=-1) <= tol
        if orientation is not None:
            done &= err[:, robot.task_dim :].norm(dim=-1) <= rot_tol
        if bool(done.any()):
            theta[index[done]] = work[done]
            converged[index[done]] = True
            steps[index[done]] = iteration
            keep = ~done
            work, work_goal, index, jac, err = work[keep], work_goal[keep], index[keep], jac[keep], err[keep]
        if index.numel() == 0 or iteration == max_iter:
            break
        step = damped_least_squares(jac[:, :rows], err, damping)
        norm = step.norm(dim=-1, keepdim=True)
        # Written so that max_step = inf leaves the step alone (inf / inf would be NaN).
        work = work + torch.where(norm > max_step, step * (max_step / norm), step)
    theta[index] = work
    steps[index] = max_iter
    err = _position_error(robot, theta, goal, orientation)[0]
    pos_err = err[:, : robot.task_dim].norm(dim=-1)
    rot_err = err[:, robot.task_dim :].norm(dim=-1) if orientation is not None else torch.zeros_like(pos_err)
    ones = torch.ones_like(converged)
    return IKSolution(theta, converged, ones, pos_err, rot_err, steps, ones.long()).reshape(tuple(lead))


def _position_error(robot: Robot, theta: Tensor, goal: Tensor, orientation: Tensor | None) -> tuple[Tensor, Tensor]:
    """Error ``[p* − p; log(R* Rᵀ)]`` (the rotation part only with an orientation) and the Jacobian at ``theta``."""
    pose, jac = robot.pose_and_jacobian(theta)
    err = goal - pose[:, : robot.task_dim, 3]
    if orientation is None:
        return err, jac
    rot = rotation_log(orientation.expand(pose.shape[0], 3, 3) @ pose[:, :3, :3].transpose(-1, -2))
    return torch.cat([err, rot], dim=-1), jac
