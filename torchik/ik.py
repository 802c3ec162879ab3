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

import math
import os
from typing import NamedTuple

import torch
from torch import Tensor, nn

from torchik import _ik_pose as kernels
from torchik.data import make_dataset, pose_feature
from torchik.exceptions import NotFittedError
from torchik.linalg import damped_least_squares, solve_normal_equations
from torchik.models.base import LocalModel
from torchik.quantizers import KMeans, SOM
from torchik.quantizers.kmeans import squared_distances
from torchik.robots import Robot

__all__ = [
    "IKSolution",
    "LearnedIK",
    "refine",
    "refine_pose",
    "pose_error",
    "POSE_TOL",
    "POSE_ROT_TOL",
    "SOLUTION_SEPARATION",
]

POSE_TOL = 1e-6
"""Default position tolerance of the pose solver (m)."""
POSE_ROT_TOL = 1e-6
"""Default orientation tolerance of the pose solver (rad)."""
POSE_DAMPING = 1e-9
"""λ̄ of the pose solver's Levenberg-Marquardt damping (m², a floor that keeps singular poses solvable)."""
SOLUTION_SEPARATION = 1e-3
"""Joint-wise distance (rad or m) above which two solutions of :meth:`LearnedIK.solve_all` are distinct."""
SEED_ROUNDS = (1, 4, 16, 64)
"""Cumulative seed counts of :meth:`LearnedIK.solve`'s rounds: nearest prototype first, then 3, 12, 48 more."""
PARALLEL_SEEDS, PARALLEL_ROWS = 8, 256
"""A batch of B targets starts with ``clamp(PARALLEL_ROWS // B, 1, PARALLEL_SEEDS)`` seeds each."""
ALL_SEEDS = 64
"""Seeds refined per target by :meth:`LearnedIK.solve_all`."""
POLISH_ITERATIONS = 3
"""Steps :meth:`LearnedIK.forward` takes from a converged answer towards rounding-level accuracy."""
DEFAULT_SAMPLES_PER_PROTOTYPE = 8
"""Joint samples per prototype that :meth:`LearnedIK.fit` draws by default."""
FIT_ITERATIONS = 30
"""Lloyd iterations of the default K-means seed model (cells barely move after that)."""


def default_prototypes(dof: int) -> int:
    """Prototypes of :meth:`LearnedIK.fit`'s default K-means seed model for an arm with ``dof`` joints."""
    return 2048 if dof <= 6 else 4096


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
    if not x.is_floating_point():
        raise TypeError(f"{owner}: targets must be a floating-point tensor, got {x.dtype}")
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
    # The output is its own copy: the working set starts as the caller's tensor, and writing the working set
    # back into a tensor it aliases is an error (max_iter=0 does exactly that).
    theta = start.clone()
    goal = target.reshape(-1, robot.task_dim).to(theta.dtype)
    # Error rows: position, then orientation; they are the Jacobian's leading rows (a 3-D task space with
    # orientation uses all six, a planar or position-only task its first task_dim).
    rows = robot.task_dim + (3 if orientation is not None else 0)
    converged = torch.zeros(theta.shape[0], dtype=torch.bool, device=theta.device)
    # The unconverged queries are worked on as compact tensors; converged ones are written back and dropped.
    index = torch.arange(theta.shape[0], device=theta.device)
    work, work_goal = start, goal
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
        # Written so that max_step = inf leaves the step alone (inf / inf would be NaN).
        work = work + torch.where(norm > max_step, step * (max_step / norm), step)
    theta[index] = work
    return theta.reshape(*lead, robot.dof), converged.reshape(lead)


def _check_pose_targets(target: Tensor, owner: str) -> None:
    if not isinstance(target, Tensor):
        raise TypeError(f"{owner}: target must be a torch.Tensor, got {type(target).__name__}")
    if not target.is_floating_point():
        raise TypeError(f"{owner}: target must be a floating-point tensor, got {target.dtype}")
    if target.ndim < 2 or target.shape[-2:] != (4, 4):
        raise ValueError(f"{owner}: target poses must have shape [..., 4, 4], got {tuple(target.shape)}")
    if not bool(torch.isfinite(target).all()):
        raise ValueError(f"{owner}: target contains NaN or inf; expected finite poses")
    if target.numel() == 0:
        return
    # A target must be a rigid transform: orthonormal, right-handed rotation and last row (0, 0, 0, 1).
    rot = target[..., :3, :3]
    eye = torch.eye(3, dtype=target.dtype, device=target.device)
    bottom = torch.tensor([0.0, 0.0, 0.0, 1.0], dtype=target.dtype, device=target.device)
    tol = max(1e-6, 100 * torch.finfo(target.dtype).eps)
    orthonormal = (rot.transpose(-1, -2) @ rot - eye).abs().amax(dim=(-2, -1)) <= tol
    right_handed = (torch.cross(rot[..., 0], rot[..., 1], dim=-1) * rot[..., 2]).sum(-1) > 0
    last_row = (target[..., 3, :] - bottom).abs().amax(dim=-1) <= tol
    if not bool((orthonormal & right_handed & last_row).all()):
        raise ValueError(
            f"{owner}: target poses must be rigid transforms (orthonormal rotation with det +1, last row "
            "0 0 0 1)"
        )


def _check_settings(owner: str, max_iter: object, tol: object, rot_tol: object, damping: object) -> None:
    if isinstance(max_iter, bool) or not isinstance(max_iter, int):
        raise TypeError(f"{owner}: max_iter must be an int, got {type(max_iter).__name__}")
    if max_iter < 0:
        raise ValueError(f"{owner}: max_iter must be >= 0, got {max_iter}")
    for name, value in (("tol", tol), ("rot_tol", rot_tol), ("damping", damping)):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise TypeError(f"{owner}: {name} must be a number, got {type(value).__name__}")
    for name, value in (("tol", tol), ("rot_tol", rot_tol)):
        if not (value > 0 and math.isfinite(value)):
            raise ValueError(f"{owner}: {name} must be a finite number > 0, got {value!r}")
    if not (damping >= 0 and math.isfinite(damping)):
        raise ValueError(f"{owner}: damping must be a finite number >= 0, got {damping!r}")


def refine_pose(
    robot: Robot,
    theta0: Tensor,
    target: Tensor,
    *,
    max_iter: int = 30,
    tol: float = POSE_TOL,
    rot_tol: float = POSE_ROT_TOL,
    damping: float = POSE_DAMPING,
) -> tuple[Tensor, Tensor]:
    """Bounded Levenberg-Marquardt refinement of joint angles towards full 6-D target poses.

    Each step solves ``(Jᵀ J + (½|e|² + λ̄) I) Δθ = Jᵀ e`` (Sugihara's damping) for the error ``e`` made of
    the position difference and the rotation vector ``log(R* Rᵀ)``, both in the base frame, and ``J`` the
    geometric Jacobian; then continuous joints are wrapped and every other joint is clipped to its limits.
    For a redundant arm the step is the minimum-norm one, so the answer stays near the seed.

    Args:
        robot: The robot.
        theta0: Initial joint angles, inside the limits. Shape ``[..., dof]``.
        target: Target end-effector poses (homogeneous, base frame). Shape ``[..., 4, 4]``.
        max_iter: Most iterations.
        tol: Position tolerance in metres.
        rot_tol: Orientation tolerance in radians (the angle between the orientations).
        damping: λ̄, the constant part of the damping.

    Returns:
        ``(theta [..., dof], converged [...])``; ``theta`` always lies within the joint limits.

    Raises:
        TypeError: For non-tensor or integer inputs.
        ValueError: On mismatched shapes, non-finite inputs or bad settings.
    """
    _check_pose_targets(target, "refine_pose")
    if not isinstance(theta0, Tensor) or not theta0.is_floating_point():
        kind = theta0.dtype if isinstance(theta0, Tensor) else type(theta0).__name__
        raise TypeError(f"refine_pose: theta0 must be a floating-point tensor, got {kind}")
    if theta0.shape[-1:] != (robot.dof,) or theta0.shape[:-1] != target.shape[:-2]:
        raise ValueError(
            f"refine_pose: theta0 must have shape [..., {robot.dof}] with the leading dimensions of target "
            f"{tuple(target.shape)}, got {tuple(theta0.shape)}"
        )
    if not bool(torch.isfinite(theta0).all()):
        raise ValueError("refine_pose: theta0 contains NaN or inf; expected finite joint angles")
    _check_settings("refine_pose", max_iter, tol, rot_tol, damping)
    lead = theta0.shape[:-1]
    theta = theta0.reshape(-1, robot.dof)
    goal = target.reshape(-1, 4, 4).to(theta.dtype)
    bounds = kernels.joint_bounds(robot.joint_limits, robot.joint_types, theta)
    out = kernels.refine_batch(
        robot, kernels.project(theta, bounds), goal, bounds, width=1, rows=6, max_iter=max_iter, tol=tol,
        rot_tol=rot_tol, damping=damping, reach=robot.reach,
    )
    return out.theta.reshape(*lead, robot.dof), out.converged.reshape(lead)


class _ImplicitIK(torch.autograd.Function):
    """θ(T) of a solved target with the implicit-function-theorem gradient ``dθ = J⁺ ξ``.

    ``ξ`` is the target's 6-D twist (``δp``, and ``δω`` with ``δR = [δω]× R``) or, for a position target, ``δp``
    alone, and ``J⁺`` the minimum-norm pseudo-inverse of the Jacobian rows the solver drove to zero. The
    backward pass maps ``g = J⁺ᵀ ∂L/∂θ`` back to the target's entries: ``∂L/∂p = g_p`` and
    ``∂L/∂R = ½ [g_ω]× R`` (the adjoint of ``δR ↦ vee(skew(δR Rᵀ))``).
    """

    @staticmethod
    def forward(ctx, target: Tensor, theta: Tensor, jac: Tensor) -> Tensor:
        ctx.save_for_backward(target, jac)
        return theta.clone()

    @staticmethod
    def backward(ctx, grad_theta: Tensor):
        target, jac = ctx.saved_tensors
        lead = grad_theta.shape[:-1]
        j = jac.reshape(-1, *jac.shape[-2:])
        gram = j @ j.transpose(-1, -2)
        rhs = j @ grad_theta.reshape(-1, j.shape[-1], 1)
        g = solve_normal_equations(gram, rhs, warn=False, what="implicit IK gradient").solution[..., 0]
        if target.shape[-1] != 4:  # position target: the first three rows are the position's
            return g[:, : target.shape[-1]].reshape(target.shape), None, None
        rot = target.reshape(-1, 4, 4)[:, :3, :3]
        wx, wy, wz = g[:, 3:].unbind(-1)
        zero = torch.zeros_like(wx)
        skew = torch.stack([zero, -wz, wy, wz, zero, -wx, -wy, wx, zero], dim=-1).reshape(-1, 3, 3)
        grad = torch.zeros_like(target).reshape(-1, 4, 4)
        grad[:, :3, 3] = g[:, :3]
        grad[:, :3, :3] = 0.5 * skew @ rot
        return grad.reshape(*lead, 4, 4), None, None


class LearnedIK(nn.Module):
    """Learned seeds plus exact refinement: inverse kinematics that a robot user can rely on.

    Two kinds of seed model:

    * A fitted :class:`~torchik.models.base.LocalModel` mapping positions to joint angles (the study's
      hybrid IK): one seed per target, refined by :func:`refine` on the data set's orientation and branch.
    * A fitted quantizer (:class:`~torchik.quantizers.KMeans` or :class:`~torchik.quantizers.SOM`) whose
      prototypes are ``[feature; theta_scale · θ]`` over joint-space samples, as :meth:`fit` builds them. The
      feature is :func:`torchik.data.pose_feature` (``task="pose"``) or the position (``task="position"``).
      A query takes the prototypes nearest in the feature part; their θ parts lie on different branches of
      the inverse map and are the seeds. The nearest is refined first by :func:`refine_pose` (bounded,
      limits respected); targets it does not reach try further seeds in growing rounds.

    The module's forward maps targets to joint angles; its gradient with respect to the target follows from
    the implicit-function theorem at the solution (``dθ = J⁺ dx``, minimum norm for a redundant arm).

    Args:
        model: The seed model (see above).
        robot: The robot the model was trained on.
        task: ``"pose"`` or ``"position"`` for a quantizer seed model; must be None or ``"position"`` for a
            local model.
        theta_scale: The factor the quantizer's θ part was scaled by (quantizer seed models).
        max_iter: Refinement iterations at most (per round of seeds). Default 20 (local model), 30 (quantizer).
        tol: Position tolerance in metres. Default 1e-9 (local model), :data:`POSE_TOL` (quantizer).
        rot_tol: Orientation tolerance in radians. Default 1e-7 (local model), :data:`POSE_ROT_TOL`.
        damping: Damping. Default 1e-12 (local model, DLS), :data:`POSE_DAMPING` (quantizer, LM).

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
        model: LocalModel | KMeans | SOM,
        robot: Robot,
        *,
        task: str | None = None,
        theta_scale: float = 1.0,
        max_iter: int | None = None,
        tol: float | None = None,
        rot_tol: float | None = None,
        damping: float | None = None,
    ) -> None:
        super().__init__()
        if not isinstance(robot, Robot):
            raise TypeError(f"LearnedIK: robot must be a torchik Robot, got {type(robot).__name__}")
        if isinstance(model, LocalModel):
            if task not in (None, "position"):
                raise ValueError(f"LearnedIK: a local model solves task 'position', got task={task!r}")
            if model.is_fitted and (model.in_features, model.out_features) != (robot.task_dim, robot.dof):
                raise ValueError(
                    f"LearnedIK: the model maps {model.in_features} -> {model.out_features} but robot "
                    f"{robot.name!r} needs {robot.task_dim} -> {robot.dof}"
                )
            self.task, self.prototypes = "position", None
            defaults = (20, 1e-9, 1e-7, 1e-12)
        elif isinstance(model, (KMeans, SOM)):
            self.task = _check_task(task, "LearnedIK")
            self.register_buffer("prototypes", _prototypes(model, robot, self.task, theta_scale))
            defaults = (30, POSE_TOL, POSE_ROT_TOL, POSE_DAMPING)
        else:
            raise TypeError(
                f"LearnedIK: model must be a torchik LocalModel, KMeans or SOM, got {type(model).__name__}"
            )
        settings = [default if value is None else value for value, default in zip((max_iter, tol, rot_tol, damping), defaults)]
        _check_settings("LearnedIK", *settings)
        self.max_iter, self.tol, self.rot_tol, self.damping = settings
        self.model = model if self.prototypes is None else None
        self.robot = robot
        if self.prototypes is not None:
            self.length = robot.reach
            self.register_buffer("domain_radius", _domain_radius(self.prototypes[:, : self.feature_dim]))

    # ------------------------------------------------------------------ properties
    @property
    def feature_dim(self) -> int:
        """Width of the seed model's query feature (9 for poses, 3 for positions)."""
        return 9 if self.task == "pose" else self.robot.task_dim

    @property
    def target_shape(self) -> tuple[int, ...]:
        """Trailing shape of a target: ``(4, 4)`` (pose) or ``(task_dim,)`` (position)."""
        return (4, 4) if self.task == "pose" else (self.robot.task_dim,)

    # ------------------------------------------------------------------ construction
    @classmethod
    def fit(
        cls,
        robot: Robot,
        *,
        task: str = "pose",
        n_samples: int | None = None,
        seed: int = 0,
        model: KMeans | SOM | None = None,
    ) -> "LearnedIK":
        """Build a joint-space data set and fit the seed quantizer in one call.

        Joint vectors are drawn uniformly within the limits (:func:`torchik.data.make_dataset` with
        ``sampling="joint"``); the quantizer is fitted on ``[feature; θ · reach / π]``, so that a joint-space
        distance of π weighs like a feature distance of the arm's reach and prototypes of different branches
        stay apart.

        Args:
            robot: The robot (any serial URDF; see :func:`torchik.robots.load_robot`).
            task: ``"pose"`` (targets ``[..., 4, 4]``) or ``"position"`` (targets ``[..., 3]``).
            n_samples: Joint samples; default :data:`DEFAULT_SAMPLES_PER_PROTOTYPE` times the prototypes.
            seed: Seed of the samples and of the quantizer.
            model: An unfitted quantizer; default K-means with :func:`default_prototypes` units (fewer when
                ``n_samples`` is small: one per :data:`DEFAULT_SAMPLES_PER_PROTOTYPE` samples, at least 16).

        Returns:
            The fitted solver.

        Raises:
            TypeError: For a robot that is not a :class:`Robot` or a model that is not a quantizer.
            ValueError: For a bad task, sample count or seed.
        """
        if not isinstance(robot, Robot):
            raise TypeError(f"LearnedIK.fit: robot must be a torchik Robot, got {type(robot).__name__}")
        task = _check_task(task, "LearnedIK.fit")
        if isinstance(seed, bool) or not isinstance(seed, int):
            raise TypeError(f"LearnedIK.fit: seed must be an int, got {type(seed).__name__}")
        if n_samples is not None and (isinstance(n_samples, bool) or not isinstance(n_samples, int)):
            raise TypeError(f"LearnedIK.fit: n_samples must be an int, got {type(n_samples).__name__}")
        if model is None:
            units = default_prototypes(robot.dof)
            if n_samples is not None:
                units = max(16, min(units, n_samples // DEFAULT_SAMPLES_PER_PROTOTYPE))
            model = KMeans(units, max_iter=FIT_ITERATIONS, seed=seed)
        elif not isinstance(model, (KMeans, SOM)):
            raise TypeError(f"LearnedIK.fit: model must be a torchik KMeans or SOM, got {type(model).__name__}")
        if n_samples is None:
            n_samples = DEFAULT_SAMPLES_PER_PROTOTYPE * _num_units(model)
        if n_samples < _num_units(model):
            raise ValueError(
                f"LearnedIK.fit: n_samples={n_samples} should be >= the model's {_num_units(model)} prototypes"
            )
        robot64 = robot.to(dtype=torch.float64)
        data = make_dataset(robot64, sampling="joint", task=task, n=n_samples, seed=seed)
        theta_scale = robot.reach / math.pi
        model.fit(torch.cat([data.x, theta_scale * data.theta], dim=-1))
        return cls(model, robot, task=task, theta_scale=theta_scale)

    # ------------------------------------------------------------------ queries
    def _check(self, target: Tensor, owner: str) -> None:
        if self.task == "pose":
            _check_pose_targets(target, owner)
        else:
            _check_targets(self.robot, target, owner)

    def _features(self, target: Tensor) -> Tensor:
        if self.task == "pose":
            return pose_feature(target, self.length)
        return target

    def _seeds(self, target: Tensor, count: int) -> tuple[Tensor, Tensor]:
        """Seeds ``[B, count, dof]`` (nearest prototypes first) and ``in_domain [B]`` of flat targets."""
        proto = self.prototypes.to(target.dtype)
        feature = self._features(target)
        d2 = squared_distances(feature, proto[:, : self.feature_dim])
        count = min(count, proto.shape[0])
        best, index = torch.topk(d2, count, dim=-1, largest=False)
        inside = best[:, 0] <= self.domain_radius.to(target.dtype) ** 2
        return proto[:, self.feature_dim :][index], inside

    @property
    def _rows(self) -> int:
        # Jacobian rows driven to zero: the pose's six, the study's position plus fixed orientation, or the
        # position alone.
        if self.task == "pose" or (self.prototypes is None and self.robot.orientation is not None):
            return 6
        return self.robot.task_dim

    def _refine(self, seeds: Tensor, goal: Tensor, width: int) -> kernels.Refined:
        bounds = kernels.joint_bounds(self.robot.joint_limits, self.robot.joint_types, seeds)
        return kernels.refine_batch(
            self.robot, kernels.project(seeds, bounds), goal, bounds, width=width, rows=self._rows,
            max_iter=self.max_iter, tol=self.tol, rot_tol=self.rot_tol, damping=self.damping, reach=self.length,
        )

    def _solve_flat(self, goal: Tensor) -> IKSolution:
        seeds, inside = self._seeds(goal, SEED_ROUNDS[-1])
        b, m, dof = seeds.shape
        theta = torch.empty(b, dof, dtype=goal.dtype, device=goal.device)
        converged = torch.zeros(b, dtype=torch.bool, device=goal.device)
        pending = torch.arange(b, device=goal.device)
        # Small batches refine several seeds at once from the start: at batch 1 a step costs the same for 8
        # seeds as for 1, and a second round would cost another full set of iterations.
        first = max(1, min(PARALLEL_SEEDS, PARALLEL_ROWS // b))
        low = 0
        for high in (first, *(count for count in SEED_ROUNDS if count > first)):
            high = min(high, m)
            if pending.numel() == 0 or high <= low:
                break
            width = high - low
            res = self._refine(
                seeds[pending, low:high].reshape(-1, dof), goal[pending].repeat_interleave(width, dim=0), width
            )
            # The first round's answer stands for targets no seed reaches: refined, within the limits.
            theta[pending] = res.theta if low == 0 else torch.where(res.converged[:, None], res.theta, theta[pending])
            converged[pending] = res.converged
            pending = pending[~res.converged]
            low = high
        return IKSolution(theta, converged, inside)

    @torch.no_grad()
    def solve(self, target: Tensor) -> IKSolution:
        """Solve inverse kinematics.

        With a local seed model (position task of the study), targets outside the model's domain are not
        answered: their ``theta`` is NaN, ``converged`` and ``in_domain`` are False. With a quantizer seed
        model every target is tried; ``theta`` is always finite and within the joint limits, ``converged``
        says whether it reaches the target within ``tol`` / ``rot_tol``, and ``in_domain`` whether the target
        lies near the training samples.

        Args:
            target: Poses ``[..., 4, 4]`` (``task="pose"``) or positions ``[..., task_dim]``.

        Returns:
            :class:`IKSolution` with ``theta [..., dof]``, ``converged [...]`` and ``in_domain [...]``.

        Raises:
            TypeError: For a non-tensor or integer target.
            ValueError: For a wrong shape or non-finite values.
        """
        self._check(target, "LearnedIK.solve")
        lead = target.shape[: target.ndim - len(self.target_shape)]
        flat = target.reshape(-1, *self.target_shape)
        if self.prototypes is None:
            sol = self._solve_local(flat)
        elif flat.shape[0] == 0:
            empty = torch.zeros(0, dtype=torch.bool, device=target.device)
            sol = IKSolution(flat.new_zeros(0, self.robot.dof), empty, empty)
        else:
            sol = self._solve_flat(flat)
        dof = self.robot.dof
        return IKSolution(sol.theta.reshape(*lead, dof), sol.converged.reshape(lead), sol.in_domain.reshape(lead))

    def _solve_local(self, flat: Tensor) -> IKSolution:
        inside = self.model.in_domain(flat)
        theta = torch.full((flat.shape[0], self.robot.dof), float("nan"), dtype=flat.dtype, device=flat.device)
        converged = torch.zeros(flat.shape[0], dtype=torch.bool, device=flat.device)
        if bool(inside.any()):
            refined, ok = refine(
                self.robot, self.model(flat[inside]), flat[inside], max_iter=self.max_iter, tol=self.tol,
                rot_tol=self.rot_tol, damping=self.damping,
            )
            theta[inside] = refined
            converged[inside] = ok
        return IKSolution(theta, converged, inside)

    @torch.no_grad()
    def solve_all(self, target: Tensor, max_solutions: int = 8) -> tuple[Tensor, Tensor]:
        """Distinct solutions of every target, from all seeds refined in one batch.

        Two solutions are distinct when some joint differs by more than :data:`SOLUTION_SEPARATION` rad
        (modulo 2π for revolute and continuous joints). Every valid solution is converged and within limits.

        Args:
            target: Poses ``[..., 4, 4]`` (``task="pose"``) or positions ``[..., task_dim]``.
            max_solutions: S, the number of solution slots.

        Returns:
            ``(theta [..., S, dof], valid [..., S])``; valid solutions first, invalid slots NaN.

        Raises:
            ValueError: For a local seed model (one seed per target), a bad target or ``max_solutions``.
        """
        if self.prototypes is None:
            raise ValueError("LearnedIK.solve_all: needs a quantizer seed model (LearnedIK.fit); this one has one seed")
        if isinstance(max_solutions, bool) or not isinstance(max_solutions, int) or max_solutions < 1:
            raise ValueError(f"LearnedIK.solve_all: max_solutions must be an int >= 1, got {max_solutions!r}")
        self._check(target, "LearnedIK.solve_all")
        lead = target.shape[: target.ndim - len(self.target_shape)]
        flat = target.reshape(-1, *self.target_shape)
        dof = self.robot.dof
        if flat.shape[0] == 0:
            return flat.new_zeros(*lead, max_solutions, dof), torch.zeros(*lead, max_solutions, dtype=torch.bool)
        seeds, _ = self._seeds(flat, ALL_SEEDS)
        b, m, _ = seeds.shape
        res = self._refine(seeds.reshape(-1, dof), flat.repeat_interleave(m, dim=0), 1)
        bounds = kernels.joint_bounds(self.robot.joint_limits, self.robot.joint_types, flat)
        theta, valid = kernels.distinct(
            res.theta.reshape(b, m, dof), res.converged.reshape(b, m), bounds.angular, SOLUTION_SEPARATION,
            max_solutions,
        )
        return theta.reshape(*lead, max_solutions, dof), valid.reshape(*lead, max_solutions)

    def forward(self, target: Tensor) -> Tensor:
        """Joint angles of :meth:`solve`, differentiable with respect to the target.

        The gradient is the implicit-function theorem's at the solution: ``dθ = J⁺ ξ`` with ``ξ`` the target's
        twist (pose) or displacement (position) and ``J⁺`` the minimum-norm pseudo-inverse of the Jacobian
        rows the solver drives to zero. It is meaningful where ``converged`` is True.

        Args:
            target: Poses ``[..., 4, 4]`` or positions ``[..., task_dim]``.

        Returns:
            Joint angles. Shape ``[..., dof]``.
        """
        sol = self.solve(target)
        theta = sol.theta
        if theta.numel() == 0:
            return theta
        with torch.no_grad():
            if self.prototypes is not None:
                # J⁺ is as accurate as the point it is taken at, and near a singular pose a 1e-6 error in θ
                # moves J⁺ by far more: polish the converged answers to rounding level first (quadratic
                # convergence: one or two steps).
                flat = theta.reshape(-1, self.robot.dof)
                goal = target.detach().reshape(-1, *self.target_shape)
                bounds = kernels.joint_bounds(self.robot.joint_limits, self.robot.joint_types, flat)
                tight = 1e3 * torch.finfo(flat.dtype).eps
                polished = kernels.refine_batch(
                    self.robot, flat, goal, bounds, width=1, rows=self._rows, max_iter=POLISH_ITERATIONS,
                    tol=tight, rot_tol=tight, damping=0.0,
                ).theta.reshape(theta.shape)
                theta = torch.where(sol.converged[..., None], polished, theta)
            jac = self.robot.jacobian(theta.nan_to_num(0.0))
            jac = jac[..., : self._rows, :]
        return _ImplicitIK.apply(target, theta, jac)

    # ------------------------------------------------------------------ persistence
    def save(self, path: str | os.PathLike) -> None:
        """Write the solver (prototypes, task and settings) to ``path`` with :func:`torch.save`.

        Args:
            path: Output file.

        Raises:
            ValueError: For a local seed model (save that model's ``state_dict`` instead).
        """
        if self.prototypes is None:
            raise ValueError("LearnedIK.save: only quantizer-seeded solvers (LearnedIK.fit) can be saved")
        torch.save(
            {
                "format": _FORMAT,
                "task": self.task,
                "robot": self.robot.name,
                "joint_names": list(self.robot.joint_names),
                "prototypes": self.prototypes.detach().cpu(),
                "settings": {"max_iter": self.max_iter, "tol": self.tol, "rot_tol": self.rot_tol, "damping": self.damping},
            },
            path,
        )

    @classmethod
    def load(cls, path: str | os.PathLike, robot: Robot) -> "LearnedIK":
        """Read a solver written by :meth:`save` (``torch.load(weights_only=True)``: no code is run).

        Args:
            path: The file.
            robot: The robot it was fitted for (its joint names must match).

        Returns:
            The solver, on the device of ``robot.joint_limits``.

        Raises:
            TypeError: If ``robot`` is not a :class:`Robot`.
            ValueError: If the file is not a saved solver or was fitted for other joints.
        """
        if not isinstance(robot, Robot):
            raise TypeError(f"LearnedIK.load: robot must be a torchik Robot, got {type(robot).__name__}")
        try:
            state = torch.load(path, weights_only=True, map_location="cpu")
        except Exception as err:  # missing file, not a torch file, or a pickle that needs code
            raise ValueError(f"LearnedIK.load: cannot read a saved solver from {str(path)!r}: {err}") from err
        if not isinstance(state, dict) or state.get("format") != _FORMAT:
            raise ValueError(f"LearnedIK.load: {str(path)!r} is not a solver written by LearnedIK.save")
        if state["joint_names"] != list(robot.joint_names):
            raise ValueError(
                f"LearnedIK.load: {str(path)!r} was fitted for joints {state['joint_names']} of "
                f"{state['robot']!r}, but robot {robot.name!r} has {list(robot.joint_names)}"
            )
        prototypes = state["prototypes"]
        quantizer = KMeans(prototypes.shape[0])
        quantizer.prototypes = prototypes.to(device=robot.device)
        return cls(quantizer, robot, task=state["task"], **state["settings"])


_FORMAT = "torchik.LearnedIK/1"


def _check_task(task: object, owner: str) -> str:
    if task not in ("pose", "position"):
        raise ValueError(f"{owner}: task must be 'pose' or 'position', got {task!r}")
    return task


def _num_units(model: KMeans | SOM) -> int:
    return model.n_clusters if isinstance(model, KMeans) else model.num_units


def _prototypes(model: KMeans | SOM, robot: Robot, task: str, theta_scale: float) -> Tensor:
    """The quantizer's prototypes with their θ part unscaled. ``[Q, feature + dof]``."""
    if not model.is_fitted:
        raise NotFittedError(f"LearnedIK: the {type(model).__name__} seed model is not fitted")
    if not (isinstance(theta_scale, (int, float)) and math.isfinite(theta_scale) and theta_scale > 0):
        raise ValueError(f"LearnedIK: theta_scale must be a finite number > 0, got {theta_scale!r}")
    width = (9 if task == "pose" else robot.task_dim) + robot.dof
    proto = model.prototypes.detach()
    if proto.ndim != 2 or proto.shape[1] != width:
        raise ValueError(
            f"LearnedIK: the seed model's prototypes must have shape [Q, {width}] ([feature; theta] of task "
            f"{task!r} for {robot.name!r}), got {tuple(proto.shape)}"
        )
    feature_dim = width - robot.dof
    return torch.cat([proto[:, :feature_dim], proto[:, feature_dim:] / theta_scale], dim=-1)


def _domain_radius(features: Tensor) -> Tensor:
    """Twice the largest distance from a prototype to its nearest neighbour (the feature part)."""
    if features.shape[0] < 2:
        return features.new_tensor(float("inf"))
    d2 = squared_distances(features, features)
    d2.fill_diagonal_(float("inf"))
    return 2.0 * d2.min(dim=-1).values.max().sqrt()
