"""``LearnedIK``: learned seeds from torchik's own quantizers plus exact, bounded refinement.

A K-means (or SOM) quantizer fitted on joint-space samples ``[feature; θ]`` stores prototypes whose θ parts lie
on every branch of the inverse map. A query takes the prototypes nearest in the feature part as seeds and
refines them with :func:`torchik.ik.refine_pose` (bounded Levenberg-Marquardt), the nearest first and
further ones for the targets it misses; :meth:`LearnedIK.solve_all` refines many at once and keeps the
distinct converged answers. The study's position solver (a local model's single seed refined by
:func:`torchik.ik.refine`) lives in the same class.
"""

from __future__ import annotations

import math
import os

import numpy as np
import torch
from torch import Tensor, nn

from torchik.data import make_dataset, pose_feature
from torchik.exceptions import NotFittedError
from torchik.ik import fast, kernels
from torchik.ik.refine import (
    POSE_DAMPING,
    POSE_MAX_ITER,
    POSE_ROT_TOL,
    POSE_TOL,
    IKSolution,
    check_pose_targets,
    check_settings,
    check_targets,
    refine,
)
from torchik.linalg import solve_normal_equations
from torchik.models.base import LocalModel
from torchik.quantizers import SOM, KMeans
from torchik.quantizers.kmeans import squared_distances
from torchik.robots import Robot

__all__ = ["LearnedIK", "SOLUTION_SEPARATION", "default_prototypes"]

SOLUTION_SEPARATION = 1e-3
"""Joint-wise distance (rad or m) above which two solutions of :meth:`LearnedIK.solve_all` are distinct."""
SEED_ROUNDS = (1, 4, 16, 64)
"""Cumulative seed counts of :meth:`LearnedIK.solve`'s rounds: nearest prototype first, then 3, 12, 48 more."""
RESTARTS = 64
"""Joint vectors drawn uniformly within the limits (a fixed draw) that :meth:`LearnedIK.solve` tries last, for
the rare targets no prototype seed reaches (measured on the PUMA 560: 1 in 1000, a pose with θ1 9 mrad from its
limit, where the K-means cells, means of their samples, lie farther inside; 2.5 % of random seeds reach it)."""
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
      limits respected); targets it does not reach try further seeds in growing rounds, and then a fixed
      draw of :data:`RESTARTS` uniform joint vectors.

    Float64 CPU pose targets take the compiled path of :mod:`torchik.ik.fast` when numba is installed (the
    ``fast`` extra): one kernel per target ranks the 8 nearest prototypes by their local linear model's
    correction ``J_k⁺ e`` (stored per prototype), starts from the corrected seeds and tries them, then the
    further ones, one after the other until one converges. Without numba, and for float32, CUDA or
    position targets, the torch/NumPy path runs; both return converged, in-limit answers to the same
    tolerance (not the same bits: they may pick another seed, hence another branch).

    The module's forward maps targets to joint angles; its gradient with respect to the target follows from
    the implicit-function theorem at the solution (``dθ = J⁺ dx``, minimum norm for a redundant arm).

    Args:
        model: The seed model (see above).
        robot: The robot the model was trained on.
        task: ``"pose"`` or ``"position"`` for a quantizer seed model; must be None or ``"position"`` for a
            local model.
        theta_scale: The factor the quantizer's θ part was scaled by (quantizer seed models).
        max_iter: Refinement iterations at most (per seed, or per round of seeds on the torch path). Default 20
            (local model), :data:`POSE_MAX_ITER`.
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
            defaults = (POSE_MAX_ITER, POSE_TOL, POSE_ROT_TOL, POSE_DAMPING)
        else:
            raise TypeError(
                f"LearnedIK: model must be a torchik LocalModel, KMeans or SOM, got {type(model).__name__}"
            )
        settings = [default if value is None else value for value, default in zip((max_iter, tol, rot_tol, damping), defaults)]
        check_settings("LearnedIK", *settings)
        self.max_iter, self.tol, self.rot_tol, self.damping = settings
        self.model = model if self.prototypes is None else None
        self.robot = robot
        self._bounds_cache: dict[tuple[torch.dtype, torch.device], kernels.JointBounds] = {}
        self._fast_cache: tuple | None = None
        if self.prototypes is not None:
            self.length = robot.reach
            self.register_buffer("domain_radius", _domain_radius(self.prototypes[:, : self.feature_dim]))
            self.register_buffer("restarts", _restarts(robot).to(self.prototypes), persistent=False)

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
        ``sampling="joint"``); the quantizer is fitted on ``[feature; θ · reach / 2π]``, so that a joint-space
        distance of 2π weighs like a feature distance of the arm's reach and prototypes of different branches
        stay apart (measured on the UR5: with a weight of π the nearest seed converges for 80 % of the targets
        instead of 83 %).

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
        theta_scale = robot.reach / (2 * math.pi)
        model.fit(torch.cat([data.x, theta_scale * data.theta], dim=-1))
        return cls(model, robot, task=task, theta_scale=theta_scale)

    # ------------------------------------------------------------------ queries
    def _check(self, target: Tensor, owner: str) -> None:
        if self.task == "pose":
            check_pose_targets(target, owner)
        else:
            check_targets(self.robot, target, owner)
        if self.prototypes is not None and target.device != self.prototypes.device:
            raise ValueError(
                f"{owner}: target is on {target.device} but the solver's prototypes are on "
                f"{self.prototypes.device}; move one of them (solver.to(device))"
            )

    def _features(self, target: Tensor) -> Tensor:
        if self.task == "pose":
            return pose_feature(target, self.length)
        return target

    def _ranking(self, target: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """Prototype ranking scores ``[B, Q]``, the nearest prototype ``[B]`` and ``in_domain [B]`` of flat targets.

        The score is ``‖c‖² − 2 x·c``, the squared distance less ``‖x‖²`` (the same for every prototype of a
        target, so the ranking is the distance's): one matrix product, and ``‖x‖²`` is added to the minima only.
        """
        feature = self._features(target)
        proto = self.prototypes[:, : self.feature_dim].to(target.dtype)
        score = torch.addmm(proto.pow(2).sum(-1), feature, proto.t(), alpha=-2.0)
        best, nearest = score.min(dim=-1)
        inside = best + feature.pow(2).sum(-1) <= self.domain_radius.to(target.dtype) ** 2
        return score, nearest, inside

    def _seeds(self, score: Tensor, low: int, high: int) -> Tensor:
        """θ parts of the prototypes ranked ``low .. high - 1``. ``[B, Q] -> [B, high - low, dof]``."""
        index = torch.topk(score, high, dim=-1, largest=False, sorted=True).indices[:, low:]
        return self.prototypes[:, self.feature_dim :].to(score.dtype)[index]

    @property
    def _rows(self) -> int:
        # Jacobian rows driven to zero: the pose's six, the study's position plus fixed orientation, or the
        # position alone.
        if self.task == "pose" or (self.prototypes is None and self.robot.orientation is not None):
            return 6
        return self.robot.task_dim

    def _bounds(self, like: Tensor) -> kernels.JointBounds:
        # Built once per dtype and device: at batch 1 two small host-to-device tensors per call are noticeable.
        key = (like.dtype, like.device)
        if key not in self._bounds_cache:
            self._bounds_cache[key] = kernels.joint_bounds(self.robot.joint_limits, self.robot.joint_types, like)
        return self._bounds_cache[key]

    def _refine(self, seeds: Tensor, goal: Tensor, width: int) -> kernels.Refined:
        bounds = self._bounds(seeds)
        return kernels.refine_batch(
            self.robot, kernels.project(seeds, bounds), goal, bounds, width=width, rows=self._rows,
            max_iter=self.max_iter, tol=self.tol, rot_tol=self.rot_tol, damping=self.damping, reach=self.length,
        )

    def _fast_arrays(self) -> tuple:
        """Prototypes and bounds as the compiled kernel reads them (float64 NumPy), rebuilt when the buffers change."""
        proto = self.prototypes
        key = (proto.data_ptr(), proto._version, proto.dtype, proto.device, self.domain_radius.item())
        if self._fast_cache is None or self._fast_cache[0] != key:
            p = proto.detach().to(device="cpu", dtype=torch.float64).numpy()
            arrays = fast.seed_tables(
                self.robot, p[:, : self.feature_dim], p[:, self.feature_dim :],
                self.restarts.detach().to(device="cpu", dtype=torch.float64).numpy(),
            )
            limits = kernels.joint_bounds(self.robot.joint_limits, self.robot.joint_types, proto.cpu().double())
            bounds = fast.numpy_bounds(limits)
            self._fast_cache = (key, arrays, bounds, float(self.domain_radius) ** 2)
        return self._fast_cache[1:]

    def _solve_fast(self, goal: Tensor) -> IKSolution:
        """The compiled path of :meth:`solve` (float64 CPU poses): each target tries its nearest seeds in order."""
        arrays, bounds, radius2 = self._fast_arrays()
        theta, converged, nearest, _ = fast.solve_ranked(
            self.robot, goal.numpy(), self.length, arrays, SEED_ROUNDS[-1], bounds, max_iter=self.max_iter,
            tol=self.tol, rot_tol=self.rot_tol, damping=self.damping, error_damping=kernels.ERROR_DAMPING,
            reach=self.length,
        )
        inside = torch.from_numpy(nearest <= radius2)
        return IKSolution(torch.from_numpy(theta), torch.from_numpy(converged), inside)

    def _solve_flat(self, goal: Tensor) -> IKSolution:
        if self.task == "pose" and fast.ENABLED and goal.dtype == torch.float64 and goal.device.type == "cpu":
            return self._solve_fast(goal)
        score, nearest, inside = self._ranking(goal)
        b, dof = goal.shape[0], self.robot.dof
        theta = torch.empty(b, dof, dtype=goal.dtype, device=goal.device)
        converged = torch.zeros(b, dtype=torch.bool, device=goal.device)
        pending = torch.arange(b, device=goal.device)
        # Small batches refine several seeds at once from the start: at batch 1 a step costs the same for 8
        # seeds as for 1, and a second round would cost another full set of iterations.
        first = max(1, min(PARALLEL_SEEDS, PARALLEL_ROWS // b))
        low = 0
        for high in (first, *(count for count in SEED_ROUNDS if count > first)):
            high = min(high, score.shape[1])
            if pending.numel() == 0 or high <= low:
                break
            width = high - low
            if high == 1:  # the common first round at large batches: the minimum found with the domain test
                seeds = self.prototypes[:, self.feature_dim :].to(goal.dtype)[nearest[:, None]]
            else:
                seeds = self._seeds(score[pending], low, high)
            res = self._refine(seeds.reshape(-1, dof), goal[pending].repeat_interleave(width, dim=0), width)
            # The first round's answer stands for targets no seed reaches: refined, within the limits.
            theta[pending] = res.theta if low == 0 else torch.where(res.converged[:, None], res.theta, theta[pending])
            converged[pending] = res.converged
            pending = pending[~res.converged]
            low = high
        if pending.numel() and self.restarts.shape[0]:
            # last resort: the same fixed uniform draw within the limits for every remaining target
            width = self.restarts.shape[0]
            seeds = self.restarts.to(goal.dtype).repeat(pending.numel(), 1)
            res = self._refine(seeds, goal[pending].repeat_interleave(width, dim=0), width)
            theta[pending] = torch.where(res.converged[:, None], res.theta, theta[pending])
            converged[pending] = res.converged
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

        Shape:
            - target: ``[..., 4, 4]`` (pose task) or ``[..., task_dim]`` (position task)
            - output: ``theta [..., dof]``, ``converged [...]``, ``in_domain [...]``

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

        Shape:
            - target: ``[..., 4, 4]`` (pose task) or ``[..., task_dim]`` (position task)
            - output: ``([..., S, dof], [..., S])``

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
        score, _, _ = self._ranking(flat)
        seeds = self._seeds(score, 0, min(ALL_SEEDS, score.shape[1]))
        b, m, _ = seeds.shape
        res = self._refine(seeds.reshape(-1, dof), flat.repeat_interleave(m, dim=0), 1)
        bounds = self._bounds(flat)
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

        Shape:
            - target: ``[..., 4, 4]`` (pose task) or ``[..., task_dim]`` (position task)
            - output: ``[..., dof]``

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
                bounds = self._bounds(flat)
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
    # A K-means cell mean is not a kinematic pair: the mean pose of a cell is not the pose of its mean θ.
    # The seeds are looked up by the pose their θ actually reaches (measured on the UR5: 80 % of the nearest
    # seeds converge instead of 74 %, in 6.4 iterations instead of 7.8).
    theta = proto[:, width - robot.dof :] / theta_scale
    theta = kernels.project(theta, kernels.joint_bounds(robot.joint_limits, robot.joint_types, theta))
    if task == "pose":
        feature = pose_feature(robot.fk_pose(theta), robot.reach)
    else:
        feature = robot.fk(theta)
    return torch.cat([feature, theta], dim=-1)


def _restarts(robot: Robot) -> Tensor:
    """:data:`RESTARTS` joint vectors uniform within the limits, float64 on the CPU (the same draw every time)."""
    lo, hi = robot.joint_limits.detach().to(device="cpu", dtype=torch.float64).unbind(-1)
    g = torch.Generator().manual_seed(0)
    return lo + (hi - lo) * torch.rand(RESTARTS, robot.dof, generator=g, dtype=torch.float64)


def _domain_radius(features: Tensor) -> Tensor:
    """Twice the largest distance from a prototype to its nearest neighbour (the feature part)."""
    if features.shape[0] < 2:
        return features.new_tensor(float("inf"))
    d2 = squared_distances(features, features)
    d2.fill_diagonal_(float("inf"))
    return 2.0 * d2.min(dim=-1).values.max().sqrt()
