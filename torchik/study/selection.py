"""The study's selection rule (§6 of the reference) as a pure function of the validation matrix ξ."""

from __future__ import annotations

import torch
from torch import Tensor

__all__ = ["column_stats", "select"]


def column_stats(xi: Tensor) -> tuple[Tensor, Tensor]:
    """Mean and standard deviation of every column of ξ over its finite runs.

    A non-finite entry is a failed or diverged fit: it is left out of its column's statistics instead of
    turning the whole column into inf or NaN.

    Args:
        xi: Validation MSE, grid columns × runs.

    Returns:
        ``(mu, sigma)``: the mean (NaN for a column without a finite run) and the sample standard deviation
        (0 for a column with fewer than two finite runs).

    Shape:
        - xi: ``[J, R]``
        - mu, sigma: ``[J]``

    Raises:
        TypeError: If ``xi`` is not a floating-point tensor.
        ValueError: If ``xi`` is not two-dimensional.
    """
    _check_xi("column_stats", xi)
    finite = torch.isfinite(xi)
    mu = torch.where(finite, xi, torch.nan).nanmean(dim=1)
    sigma = torch.stack([row[ok].std() if int(ok.sum()) > 1 else torch.tensor(0.0, dtype=xi.dtype)
                         for row, ok in zip(xi, finite)]) if xi.shape[0] else xi.new_zeros(0)
    return mu, sigma


def select(xi: Tensor) -> tuple[int, int]:
    """The selected grid column j* and run i* of a validation matrix ξ.

    j* minimises μ_j, the mean of column j over its finite runs; i* is the run with the smallest ξ at j*.
    Ties go to the lowest index, in both steps.

    Args:
        xi: Validation MSE, grid columns × runs.

    Returns:
        ``(j_star, i_star)``.

    Shape:
        - xi: ``[J, R]``

    Raises:
        TypeError: If ``xi`` is not a floating-point tensor.
        ValueError: If ``xi`` is not ``[J, R]`` with J, R ≥ 1, or no column has a finite run.

    Example:
        >>> select(torch.tensor([[3.0, 0.5], [1.0, 1.5], [2.0, 9.0]]))  # means 1.75, 1.25, 5.5
        (1, 0)
    """
    _check_xi("select", xi)
    if xi.shape[0] == 0 or xi.shape[1] == 0:
        raise ValueError(f"select: xi must have at least one column and one run, got shape {tuple(xi.shape)}")
    mu, _ = column_stats(xi)
    if not bool(torch.isfinite(mu).any()):
        raise ValueError("select: no column of xi has a finite entry (every fit failed)")
    j_star = int(torch.where(torch.isfinite(mu), mu, torch.inf).argmin())
    i_star = int(torch.where(torch.isfinite(xi[j_star]), xi[j_star], torch.inf).argmin())
    return j_star, i_star


def _check_xi(owner: str, xi) -> None:
    if not isinstance(xi, Tensor) or not xi.is_floating_point():
        raise TypeError(f"{owner}: xi must be a floating-point torch.Tensor, got "
                        f"{type(xi).__name__ if not isinstance(xi, Tensor) else xi.dtype}")
    if xi.ndim != 2:
        raise ValueError(f"{owner}: xi must have shape [J, R] (grid columns × runs), got {tuple(xi.shape)}")
