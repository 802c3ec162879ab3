"""Error measures of the study (§6 of the reference): joint MSE, selection metric, trajectory distance,
Kolmogorov–Smirnov test and residual autocorrelation.

All functions take tensors and keep their dtype and device; the KS test goes through SciPy on the CPU.
"""

from __future__ import annotations

import math
from typing import Protocol

import torch
from torch import Tensor

__all__ = ["joint_mse", "mse", "selection_metric", "task_distance", "trajectory_distance", "ks_test", "acf"]


class _ForwardKinematics(Protocol):
    def fk(self, theta: Tensor) -> Tensor: ...


def _check_pair(name: str, pred: Tensor, true: Tensor) -> None:
    for arg, t in (("theta_pred", pred), ("theta_true", true)):
        if not isinstance(t, Tensor):
            raise TypeError(f"{name}: {arg} must be a torch.Tensor, got {type(t).__name__}")
    if pred.shape != true.shape or pred.ndim < 1:
        raise ValueError(
            f"{name}: expected theta_pred and theta_true of equal shape [..., N, n], "
            f"got {tuple(pred.shape)} and {tuple(true.shape)}"
        )
    if pred.ndim >= 2 and pred.shape[-2] == 0:
        raise ValueError(f"{name}: got zero samples")


def joint_mse(theta_pred: Tensor, theta_true: Tensor) -> Tensor:
    """Per-joint mean squared error ξ(θk) = (1/N) Σ_t (θk(t) − θ̂k(t))² (rad²).

    Args:
        theta_pred: Predicted joint angles.
        theta_true: True joint angles.

    Returns:
        The MSE of every joint.

    Shape:
        - theta_pred: ``[..., N, n]`` (or ``[N]`` for one joint)
        - theta_true: ``[..., N, n]``
        - output: ``[..., n]``

    Raises:
        ValueError: On mismatched shapes or zero samples.
    """
    _check_pair("joint_mse", theta_pred, theta_true)
    if theta_pred.ndim == 1:
        theta_pred, theta_true = theta_pred[:, None], theta_true[:, None]
    err = theta_pred - theta_true.to(theta_pred.dtype)
    return err.square().mean(dim=-2)


def mse(theta_pred: Tensor, theta_true: Tensor) -> Tensor:
    """Validation error ξ: squared norm of the joint error vector, averaged over samples (rad²).

    Equals ``n * selection_metric(joint_mse(...))`` for ``n`` joints.

    Args:
        theta_pred: Predicted joint angles.
        theta_true: True joint angles.

    Returns:
        The mean squared error norm.

    Shape:
        - theta_pred: ``[..., N, n]``
        - theta_true: ``[..., N, n]``
        - output: ``[...]``

    Raises:
        ValueError: On mismatched shapes or zero samples.
    """
    return joint_mse(theta_pred, theta_true).sum(dim=-1)


def selection_metric(joint_mse: Tensor) -> Tensor:
    """Selection metric MS = (1/n) Σk ξ(θk), the mean of the per-joint test MSE.

    Args:
        joint_mse: Per-joint MSE.

    Returns:
        MS.

    Shape:
        - joint_mse: ``[..., n]``
        - output: ``[...]``

    Raises:
        ValueError: If ``joint_mse`` is not a tensor with a non-empty last dimension.
    """
    if not isinstance(joint_mse, Tensor) or joint_mse.ndim < 1 or joint_mse.shape[-1] == 0:
        raise ValueError(f"selection_metric: expected a tensor of shape [..., n] with n >= 1, got {joint_mse!r}")
    return joint_mse.mean(dim=-1)


def task_distance(x_estimated: Tensor, x_desired: Tensor) -> Tensor:
    """Mean Euclidean distance (1/N) Σ ‖x_d(t) − x(t)‖ between two task-space paths.

    Args:
        x_estimated: Reached positions, e.g. forward kinematics of predicted angles.
        x_desired: Desired positions.

    Returns:
        d in the positions' unit.

    Shape:
        - x_estimated: ``[N, m]``
        - x_desired: ``[N, m]``
        - output: ``[]``

    Raises:
        ValueError: If the shapes differ or are not ``[N, m]``.
    """
    if x_estimated.shape != x_desired.shape or x_estimated.ndim != 2:
        raise ValueError(
            f"task_distance: expected two tensors of equal shape [N, task_dim], got {tuple(x_estimated.shape)} "
            f"and {tuple(x_desired.shape)}"
        )
    return (x_estimated - x_desired.to(x_estimated.dtype)).norm(dim=-1).mean()


def trajectory_distance(robot: _ForwardKinematics, theta_pred: Tensor, x_desired: Tensor) -> Tensor:
    """Mean Euclidean task-space distance d = (1/N) Σ ‖x_d(t) − fk(θ̂(t))‖ (§6.4).

    Args:
        robot: Anything with ``fk(theta) -> [..., m]``.
        theta_pred: Predicted joint angles along the trajectory.
        x_desired: Desired end-effector positions.

    Returns:
        d in the robot's length unit (metres).

    Shape:
        - theta_pred: ``[N, n]``
        - x_desired: ``[N, m]``
        - output: ``[]``

    Raises:
        TypeError: If ``theta_pred`` or ``x_desired`` is not a tensor.
        ValueError: If the shapes are not ``[N, n]`` and ``[N, m]`` with the same N.
    """
    if not isinstance(theta_pred, Tensor) or not isinstance(x_desired, Tensor):
        raise TypeError("trajectory_distance: theta_pred and x_desired must be torch.Tensors")
    if theta_pred.ndim != 2 or x_desired.ndim != 2 or theta_pred.shape[0] != x_desired.shape[0]:
        raise ValueError(
            "trajectory_distance: expected theta_pred [N, n] and x_desired [N, task_dim] with the same N, "
            f"got {tuple(theta_pred.shape)} and {tuple(x_desired.shape)}"
        )
    return task_distance(robot.fk(theta_pred), x_desired)


def ks_test(a: Tensor, b: Tensor) -> tuple[float, float]:
    """Two-sample Kolmogorov–Smirnov test (two-sided, exact/asymptotic as SciPy chooses).

    Args:
        a: First sample, flattened.
        b: Second sample, flattened.

    Returns:
        ``(statistic, pvalue)``; reject equal distributions at level α when ``pvalue < α``.

    Shape:
        - a: ``[...]``
        - b: ``[...]``

    Raises:
        ValueError: If a sample is empty.
    """
    from scipy.stats import ks_2samp

    a_np = torch.as_tensor(a).detach().reshape(-1).cpu().double().numpy()
    b_np = torch.as_tensor(b).detach().reshape(-1).cpu().double().numpy()
    if a_np.size == 0 or b_np.size == 0:
        raise ValueError(f"ks_test: both samples must be non-empty, got sizes {a_np.size} and {b_np.size}")
    res = ks_2samp(a_np, b_np)
    return float(res.statistic), float(res.pvalue)


def acf(residuals: Tensor, max_lag: int) -> tuple[Tensor, float]:
    """Sample autocorrelation r(τ) = Σ_t (e_t − ē)(e_{t+τ} − ē) / Σ_t (e_t − ē)², τ = 0..max_lag.

    Args:
        residuals: A residual series.
        max_lag: Largest lag, ``0 <= max_lag < N``.

    Returns:
        ``(values, bound)``: the autocorrelations (``values[0] == 1``) and the 95 % bound 1.96/√N of a
        white-noise series.

    Shape:
        - residuals: ``[N]``
        - values: ``[max_lag + 1]``

    Raises:
        ValueError: If ``residuals`` is not ``[N]`` or ``max_lag`` is not an int in ``[0, N - 1]``.
    """
    if not isinstance(residuals, Tensor) or residuals.ndim != 1:
        raise ValueError(f"acf: expected residuals of shape [N], got {getattr(residuals, 'shape', residuals)!r}")
    n = residuals.shape[0]
    if isinstance(max_lag, bool) or not isinstance(max_lag, int) or not 0 <= max_lag < n:
        raise ValueError(f"acf: max_lag must be an int in [0, {n - 1}], got {max_lag!r}")
    e = residuals - residuals.mean()
    denom = e.square().sum()
    if float(denom) == 0.0:
        values = torch.zeros(max_lag + 1, dtype=e.dtype, device=e.device)
        values[0] = 1.0
    else:
        values = torch.stack([(e[: n - k] * e[k:]).sum() for k in range(max_lag + 1)]) / denom
    return values, 1.96 / math.sqrt(n)
