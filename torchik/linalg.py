"""Least squares for the local models: the one module that calls ``torch.linalg``.

Every closed-form fit in torchik (the output layer of the RBF network, the per-unit maps of LMN and LLM,
the per-query maps of KSOM and LWR) reduces to a batch of small, possibly weighted, least-squares problems
``min_X ||W^(1/2) (A X - B)||²``. They are solved here through the normal equations
``(Aᵀ W A) X = Aᵀ W B`` with a Cholesky factorization; a problem whose Gram matrix is singular or badly
conditioned (an empty or tiny cell, collinear samples) is re-solved with a truncated eigen-decomposition,
which gives the minimum-norm least-squares solution instead of NaN or a crash, and a warning is issued.
Well-posed problems therefore get plain least squares, untouched by any ridge.

Problems given in a lower precision are solved in float64 and the solution is returned in the input's
dtype: squaring the condition number in the Gram matrix would cost float32 most of its digits.
"""

from __future__ import annotations

import math
from typing import Iterable, NamedTuple

import torch
from torch import Tensor

from torchik._checks import warn as _warn

__all__ = [
    "LstsqResult", "lstsq", "lstsq_blocks", "normal_equations", "solve_normal_equations", "add_bias",
    "quadratic_features", "damped_least_squares", "spd_solve", "offset_scale",
]


class LstsqResult(NamedTuple):
    """Solution of a batch of least-squares problems.

    Attributes:
        solution: The coefficients ``X``. Shape ``[..., p, n]``.
        deficient: True where the problem was rank deficient and the minimum-norm solution was used.
            Shape ``[...]``.
    """

    solution: Tensor
    deficient: Tensor


#: Binary orders between the scales :func:`offset_scale` chooses from.
OFFSET_SCALE_STEP = 20


def _rcond(dtype: torch.dtype, p: int) -> float:
    # Relative eigenvalue floor below which a direction of the Gram matrix counts as absent. The Gram
    # matrix squares the condition number, so the floor sits well above machine epsilon.
    return torch.finfo(dtype).eps * p * 1e3


def _work_dtype(dtype: torch.dtype) -> torch.dtype:
    return torch.float64 if dtype in (torch.float16, torch.bfloat16, torch.float32) else dtype


def solve_normal_equations(
    gram: Tensor,
    rhs: Tensor,
    *,
    warn: bool = True,
    what: str = "least-squares problem",
    rcond: float | None = None,
) -> LstsqResult:
    """Solve a batch of normal equations ``G X = R`` with symmetric positive semi-definite ``G``.

    Cholesky is used where ``G`` is well conditioned; elsewhere the minimum-norm solution through a
    truncated eigen-decomposition of ``G`` (zero for an all-zero ``G``, for example an empty cell).

    Args:
        gram: Gram matrices ``AᵀWA``. Shape ``[..., p, p]``.
        rhs: Right-hand sides ``AᵀWB``. Shape ``[..., p, n]``.
        warn: Issue a ``RuntimeWarning`` when any problem is rank deficient.
        what: Name of the problems for the warning message.
        rcond: Relative eigenvalue floor (to the largest diagonal entry of ``G``) below which a direction
            counts as absent; None is ``1e3 p ε`` of the working precision. A caller that added a ridge
            penalty to ``G`` knows its smallest eigenvalue and may lower the floor under the ridge.

    Returns:
        The solution ``[..., p, n]`` and the rank-deficiency mask ``[...]``.
    """
    p = gram.shape[-1]
    if gram.shape[-2:] != (p, p) or rhs.shape[-2] != p:
        raise ValueError(
            f"solve_normal_equations: expected gram [..., p, p] and rhs [..., p, n], "
            f"got {tuple(gram.shape)} and {tuple(rhs.shape)}"
        )
    out_dtype = rhs.dtype
    # An unbatched problem is solved as a batch of one, so the fallback below indexes problems, not rows.
    unbatched = gram.ndim == 2
    gram = gram.to(_work_dtype(gram.dtype)).reshape(-1, p, p) if unbatched else gram.to(_work_dtype(gram.dtype))
    rhs = rhs.to(gram.dtype)[None] if unbatched else rhs.to(gram.dtype)
    floor = _rcond(gram.dtype, p) if rcond is None else float(rcond)
    diag = gram.diagonal(dim1=-2, dim2=-1)
    scale = diag.amax(dim=-1).clamp_min(torch.finfo(gram.dtype).tiny)
    chol, info = torch.linalg.cholesky_ex(gram)
    # Cholesky succeeding does not mean the system is well posed: the smallest pivot of L bounds the
    # smallest eigenvalue from above, so a tiny pivot flags a near-singular Gram matrix.
    pivots = chol.diagonal(dim1=-2, dim2=-1)
    min_pivot_sq = (pivots.amin(dim=-1) ** 2).nan_to_num(0.0)
    deficient = (info != 0) | (min_pivot_sq <= floor * scale)
    eye = torch.eye(p, dtype=gram.dtype, device=gram.device)
    safe_chol = torch.where(deficient[..., None, None], eye, chol)
    solution = torch.cholesky_solve(rhs, safe_chol)
    if bool(deficient.any()):
        bad = deficient.nonzero(as_tuple=True)
        evals, evecs = torch.linalg.eigh(gram[bad])
        keep = evals > floor * scale[bad][..., None]
        inv = torch.where(keep, 1.0 / torch.where(keep, evals, torch.ones_like(evals)), torch.zeros_like(evals))
        pinv = (evecs * inv[..., None, :]) @ evecs.transpose(-1, -2)
        solution = solution.index_put(bad, pinv @ rhs[bad])
        if warn:
            _warn(
                f"{int(deficient.sum())} of {deficient.numel()} {what}s are rank deficient (empty or tiny "
                "cells, or collinear samples); their minimum-norm least-squares solution is used."
            )
    if unbatched:
        solution, deficient = solution[0], deficient[0]
    return LstsqResult(solution.to(out_dtype), deficient)


def lstsq(
    a: Tensor,
    b: Tensor,
    weights: Tensor | None = None,
    *,
    warn: bool = True,
    what: str = "least-squares problem",
) -> LstsqResult:
    """Solve a batch of (weighted) linear least-squares problems ``min_X Σ_k w_k ||a_k X - b_k||²``.

    Args:
        a: Design matrices. Shape ``[..., N, p]``.
        b: Targets. Shape ``[..., N, n]``.
        weights: Non-negative sample weights, or None for ordinary least squares. A zero weight removes a
            sample (used to mask samples outside a Voronoi cell). Shape ``[..., N]``.
        warn: Issue a ``RuntimeWarning`` when any problem is rank deficient.
        what: Name of the problems for the warning message.

    Returns:
        The solution ``[..., p, n]`` and the rank-deficiency mask ``[...]``.

    Example:
        >>> a = torch.randn(50, 3, dtype=torch.float64)
        >>> x = torch.randn(3, 2, dtype=torch.float64)
        >>> torch.allclose(lstsq(a, a @ x).solution, x)
        True
    """
    if a.ndim < 2 or b.ndim < 2 or a.shape[-2] != b.shape[-2]:
        raise ValueError(
            f"lstsq: expected a [..., N, p] and b [..., N, n] with the same N, "
            f"got {tuple(a.shape)} and {tuple(b.shape)}"
        )
    work = _work_dtype(a.dtype)
    out_dtype = b.dtype
    a, b = a.to(work), b.to(work)
    aw = a if weights is None else a * weights[..., None].to(work)
    gram = aw.transpose(-1, -2) @ a
    rhs = aw.transpose(-1, -2) @ b
    solution, deficient = solve_normal_equations(gram, rhs, warn=warn, what=what)
    return LstsqResult(solution.to(out_dtype), deficient)


def lstsq_blocks(
    blocks: Iterable[tuple[Tensor, Tensor, Tensor | None]], *, warn: bool = True, what: str = "least-squares problem"
) -> LstsqResult:
    """:func:`lstsq` with the rows of ``A``, ``B`` and the weights given block by block.

    The normal equations are accumulated over the blocks, so the design matrix is never formed whole; with
    a single block this is :func:`lstsq` itself, operation for operation.

    Args:
        blocks: Triples ``(A_b, B_b, W_b)`` of row blocks; ``W_b`` None for ordinary least squares. Shapes
            ``[..., N_b, p]``, ``[..., N_b, n]`` and ``[..., N_b]``.
        warn: Issue a ``RuntimeWarning`` when any problem is rank deficient.
        what: Name of the problems for the warning message.

    Returns:
        The solution ``[..., p, n]`` and the rank-deficiency mask ``[...]``.

    Raises:
        ValueError: If there is no block.
    """
    gram, rhs, out_dtype = normal_equations(blocks)
    solution, deficient = solve_normal_equations(gram, rhs, warn=warn, what=what)
    return LstsqResult(solution.to(out_dtype), deficient)


def normal_equations(blocks: Iterable[tuple[Tensor, Tensor, Tensor | None]]) -> tuple[Tensor, Tensor, torch.dtype]:
    """The normal equations ``(Aᵀ W A, Aᵀ W B)`` accumulated over row blocks, as :func:`lstsq_blocks` forms them.

    For a caller that changes them before solving (a ridge penalty added to the Gram matrix) with
    :func:`solve_normal_equations`.

    Args:
        blocks: Triples ``(A_b, B_b, W_b)`` of row blocks, as for :func:`lstsq_blocks`.

    Returns:
        The Gram matrices ``[..., p, p]`` and right-hand sides ``[..., p, n]`` in the working precision
        (float64 for lower-precision inputs), and the dtype of ``B`` (the solution's dtype).

    Raises:
        ValueError: If there is no block.
    """
    gram = rhs = None
    out_dtype = None
    for a, b, weights in blocks:
        work = _work_dtype(a.dtype)
        out_dtype = b.dtype
        a, b = a.to(work), b.to(work)
        aw = a if weights is None else a * weights[..., None].to(work)
        g, r = aw.transpose(-1, -2) @ a, aw.transpose(-1, -2) @ b
        gram, rhs = (g, r) if gram is None else (gram + g, rhs + r)
    if gram is None:
        raise ValueError("lstsq_blocks: got no block of rows")
    return gram, rhs, out_dtype


def offset_scale(x: Tensor) -> float:
    """A power of two to divide the offsets of designs ``[1; x − c]`` by, so that their fits do not depend on the unit.

    The rank test of :func:`solve_normal_equations` is relative to the largest diagonal entry of the Gram
    matrix, so a design that mixes the constant column with offsets in micrometres (or in units of 1e8) sees
    its slope (or bias) directions fall under the floor. Dividing by ``2**(STEP j)``, the multiple of
    ``OFFSET_SCALE_STEP`` = 20 binary orders nearest the spread, keeps the spread within ``2**±10`` of 1, the
    range over which the rank decisions of well-posed fits do not depend on it. A power of two divides
    exactly, so well-posed solutions keep their bits, and data whose spread already lies in that range
    (positions in metres of any arm up to about 1 km) is not scaled at all: its fits are unchanged to the
    last bit. Input units that differ by a factor ``2**(20 j)`` (``~1e6 j``) give the same fit.

    Args:
        x: Points. Shape ``[N, m]``.

    Returns:
        ``2**(20 j)`` with ``j = round(log2(rms) / 20)``, ``rms`` the root mean squared distance of the points
        to their mean; 1.0 when that is zero or not finite.
    """
    rms = float((x - x.mean(dim=0)).square().sum(-1).mean().sqrt()) if x.shape[0] else 0.0
    if not (math.isfinite(rms) and rms > 0.0):
        return 1.0
    octave = math.frexp(rms)[1] - 1  # floor(log2(rms))
    return math.ldexp(1.0, OFFSET_SCALE_STEP * round(octave / OFFSET_SCALE_STEP))


def add_bias(x: Tensor) -> Tensor:
    """Prepend a constant 1 to the last dimension: ``[..., m] -> [..., 1 + m]``."""
    return torch.cat([torch.ones_like(x[..., :1]), x], dim=-1)


def quadratic_features(d: Tensor) -> Tensor:
    """The quadratic monomials ``d_j d_k`` (``j <= k``, the upper triangle, row by row) of the last dimension.

    For ``m = 2`` the columns are ``d_1², d_1 d_2, d_2²``; there are ``m (m + 1) / 2``. The local maps of
    degree 2 (LLM, KSOM) are linear in ``[1; d; quadratic_features(d)]``.

    Args:
        d: Offsets. Shape ``[..., m]``.

    Returns:
        The monomials. Shape ``[..., m (m + 1) / 2]``.
    """
    rows, cols = torch.triu_indices(d.shape[-1], d.shape[-1], device=d.device)
    return d[..., rows] * d[..., cols]


def damped_least_squares(jac: Tensor, err: Tensor, damping: float) -> Tensor:
    """Damped least-squares step ``Δ = Jᵀ (J Jᵀ + λ I)⁻¹ e`` for a batch of Jacobians.

    The damping keeps the step bounded near singular configurations; with ``λ = 0`` and a full-rank square
    ``J`` it is the Newton step ``J⁻¹ e``. A singular undamped system falls back to the minimum-norm step.

    Args:
        jac: Jacobians. Shape ``[B, r, d]``.
        err: Task-space errors. Shape ``[B, r]``.
        damping: λ ≥ 0.

    Returns:
        Joint steps. Shape ``[B, d]``.
    """
    if jac.ndim != 3 or err.shape != jac.shape[:2]:
        raise ValueError(
            f"damped_least_squares: expected jac [B, r, d] and err [B, r], got {tuple(jac.shape)} and {tuple(err.shape)}"
        )
    out_dtype = jac.dtype
    work = _work_dtype(jac.dtype)
    j = jac.to(work)
    gram = j @ j.transpose(-1, -2)
    gram = gram + damping * torch.eye(gram.shape[-1], dtype=work, device=gram.device)
    y = solve_normal_equations(gram, err.to(work)[..., None], warn=False, what="DLS step").solution
    return (j.transpose(-1, -2) @ y)[..., 0].to(out_dtype)


def spd_solve(gram: Tensor, rhs: Tensor) -> Tensor:
    """Solve a batch of small symmetric positive-definite systems ``G X = R`` by Cholesky, unchecked.

    The lean kernel of iterative solvers whose systems are positive definite by construction (a damped Gram
    matrix ``J Jᵀ + λ I`` with λ > 0): two tensor operations, no rank test, no host synchronisation.

    Args:
        gram: Positive-definite matrices. Shape ``[..., p, p]``.
        rhs: Right-hand sides. Shape ``[..., p, n]``.

    Returns:
        The solutions. Shape ``[..., p, n]``.
    """
    chol, _ = torch.linalg.cholesky_ex(gram)
    return torch.cholesky_solve(rhs, chol)
