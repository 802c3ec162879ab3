"""RBFN: radial basis function network with normalized Gaussian units and K-means centres (study §5).

The centres ``c_i`` are the prototypes of a batch K-means quantizer; the basis responses
``z_i(x) = exp(−‖x − c_i‖² / (2γ²))`` are normalized to sum 1 and the output layer is linear,
``θ = M [1; z]``, fitted by ordinary least squares (or ridge regression, ``ridge > 0``, beyond the study).

Because the normalized responses sum to 1, the constant row of ``[1; z]`` is the sum of the others and the
study's design matrix is rank deficient by exactly one: every least-squares solution gives the same
predictions. torchik therefore folds the bias into the unit weights, ``θ = Σ_i z_i w_i`` with
``w_i = b + m_i``, whose least-squares problem is well posed and gives the study's predictions.

The normalized basis is a softmax of ``−‖x − c_i‖² / (2γ²)``; ``‖x‖²`` is the same for every unit and drops
out, so the logits are one affine map of x (one matrix product) and a query far from every centre gets the
nearest centre's weight instead of 0/0.
"""

from __future__ import annotations

import itertools
import math

import torch
from torch import Tensor

from torchik._checks import check_bool, check_int, check_number
from torchik.exceptions import NotFittedError
from torchik.linalg import normal_equations, solve_normal_equations
from torchik.models.base import LocalModel
from torchik.quantizers.kmeans import KMeans

__all__ = [
    "GaussianUnits", "RBFN", "default_width", "gaussian_basis", "monomials", "normalized_basis", "normalized_mixture",
    "sample_blocks", "add_consensus_ridge", "ridge_rcond",
]

_CHUNK = 8192
#: RBFN's ``width_factor`` on the width rule when none is given (see ``RBFN``).
DEFAULT_WIDTH_FACTOR = 2.0
# Elements of one block of [N, Q] responses in a fit (32 MB in float64): larger fits accumulate over blocks.
_BLOCK_ELEMENTS = 1 << 22


def default_width(centers: Tensor, distortion: Tensor) -> Tensor:
    """The study's common width ``γ = d_max / √(2Q)``, ``d_max`` the largest distance between centres.

    With a single centre (or coincident centres) ``d_max = 0``; the width then falls back to the root
    mean squared distance of the training samples to their centre (``√D``), or 1 if that is zero too. With
    one centre the normalized response is 1 everywhere, so this fallback does not change any prediction.

    Args:
        centers: The centres. Shape ``[Q, m]``.
        distortion: K-means quantization error D (mean squared distance to the nearest centre). Shape ``[]``.

    Returns:
        The width γ. Shape ``[]``.
    """
    q = centers.shape[0]
    dmax = torch.pdist(centers).amax() if q > 1 else centers.new_zeros(())
    if float(dmax) > 0:
        return dmax / math.sqrt(2 * q)
    fallback = distortion.to(centers.dtype).sqrt()
    return fallback if float(fallback) > 0 else torch.ones((), dtype=centers.dtype, device=centers.device)


def normalized_mixture(x: Tensor, centers: Tensor, width: Tensor, values: Tensor, *, linear: bool = False) -> Tensor:
    """``Σ_i z_i(x) v_i`` with the normalized Gaussian responses ``z(x)`` (the kernel of RBFN and LMN).

    Computed chunk by chunk as ``e @ [V | 1]`` divided by its last column, ``e`` the exponentials shifted
    by their row maximum, so normalization costs no extra pass over the ``[B, Q]`` responses. With
    ``linear=True`` the values are ``[o | A_1 | … | A_m]`` (k columns each) and the result is
    ``Σ_i z_i (o_i + Σ_j x_j A_ij)`` (LMN), contracted before the single division.

    Args:
        x: Queries. Shape ``[B, m]``.
        centers: Centres. Shape ``[Q, m]``.
        width: Common width γ. Shape ``[]``.
        values: Per-unit values to mix. Shape ``[Q, k]`` (``[Q, (1 + m) k]`` with ``linear``).
        linear: Contract the mixed values with x as above.

    Returns:
        The mixtures. Shape ``[B, k]``.
    """
    extended = torch.cat([values, torch.ones_like(values[:, :1])], dim=1)
    m = x.shape[1]
    k = values.shape[1] // (1 + m) if linear else values.shape[1]
    logit_map = _LogitMap(centers, width, x.dtype)
    out = []
    for start in range(0, x.shape[0], _CHUNK):
        chunk = x[start : start + _CHUNK]
        logits = logit_map.shifted(chunk)
        mixed = logits.exp_() @ extended
        numerator = mixed[:, :k]
        if linear:
            for j in range(m):
                numerator = torch.addcmul(numerator, chunk[:, j : j + 1], mixed[:, k * (j + 1) : k * (j + 2)])
        out.append(numerator / mixed[:, -1:])
    return torch.cat(out) if len(out) != 1 else out[0]


def normalized_basis(x: Tensor, centers: Tensor, width: Tensor) -> Tensor:
    """The normalized Gaussian responses ``z(x)`` (rows sum to 1). Shapes ``[N, m] -> [N, Q]``."""
    return torch.softmax(_LogitMap(centers, width, x.dtype).shifted(x), dim=-1)


def sample_blocks(n: int, q: int) -> list[tuple[int, int]]:
    """``(start, rows)`` of blocks of samples whose ``[rows, Q]`` responses hold at most ``_BLOCK_ELEMENTS``."""
    rows = n if n * q <= _BLOCK_ELEMENTS else max(1, _BLOCK_ELEMENTS // q)
    return [(s, rows) for s in range(0, n, rows)]


def add_consensus_ridge(gram: Tensor, q: int, p: int, ridge: float) -> Tensor:
    """The ridge penalty of the models on normalized Gaussian units, added to their normal equations.

    The coefficients are ``Q`` units × ``p`` per-unit features (row ``i p + j`` of ``gram`` is unit i's
    feature j). For each feature j the units' coefficients ``β_{·j}`` are penalized by
    ``λ s_j ‖P β_{·j}‖²`` with ``P = I − 11ᵀ/Q`` (the deviation from the units' mean) and ``s_j`` the mean
    of the Gram matrix's diagonal over feature j's rows (the units' mean squared feature, summed over the
    samples): ``λ s_j P`` is added to feature j's ``[Q, Q]`` block. The mean over the units is not penalized:
    since the normalized responses sum to 1, it is the bias of ``θ = b + Σ_i z_i m_i`` (RBFN, ``p = 1``), or
    the shared affine map of LMN. ``s_j`` makes λ free of the number of samples and of the features' units.

    Args:
        gram: Normal-equation matrix, modified in place. Shape ``[Q p, Q p]``.
        q: Number of units Q.
        p: Features per unit.
        ridge: λ >= 0; 0 returns ``gram`` unchanged.

    Returns:
        ``gram``.
    """
    if ridge == 0 or q < 2:
        return gram
    proj = torch.eye(q, dtype=gram.dtype, device=gram.device) - 1.0 / q
    for j in range(p):
        idx = torch.arange(q, device=gram.device) * p + j
        block = (idx[:, None], idx[None, :])
        s_j = gram[idx, idx].mean()
        gram.index_put_(block, gram[block] + ridge * s_j * proj)
    return gram


def ridge_rcond(ridge: float, p: int) -> float | None:
    """The rank floor of ``solve_normal_equations`` for normal equations with a ridge λ added.

    The penalty bounds the penalized directions' eigenvalues from below by about ``λ s``, so the default
    floor (``1e3 p ε``, which truncates anything flatter, and dominates a ridge below it) is lowered to
    ``λ / 100``, but not below ``10 p ε``, the rounding of the accumulated Gram matrix: under that, a ridge
    of ``1e-14`` would amplify rounding errors instead of damping them. None (the default floor) for no ridge.
    """
    if ridge == 0:
        return None
    eps = torch.finfo(torch.float64).eps
    return min(1e3 * p * eps, max(ridge / 100, 10 * p * eps))


def monomials(z: Tensor, degree: int, *, constant: bool = True) -> Tensor:
    """All monomials of the columns of ``z`` up to total ``degree``, in graded order ``[1, z_1, …, z_1², z_1 z_2, …]``.

    Args:
        z: Inputs. Shape ``[N, m]``.
        degree: Highest total degree (>= 0).
        constant: Include the constant monomial 1.

    Returns:
        Shape ``[N, T]`` with ``T = C(m + degree, degree)`` (one fewer without the constant).
    """
    cols = [torch.ones_like(z[:, :1])] if constant else []
    for d in range(1, degree + 1):
        for combo in itertools.combinations_with_replacement(range(z.shape[1]), d):
            col = z[:, combo[0]]
            for j in combo[1:]:
                col = col * z[:, j]
            cols.append(col[:, None])
    return torch.cat(cols, dim=1) if cols else z[:, :0]


def gaussian_basis(x: Tensor, centers: Tensor, width: Tensor) -> Tensor:
    """The plain (unnormalized) Gaussian responses ``exp(−‖x − c_i‖² / (2γ²))``. Shapes ``[N, m] -> [N, Q]``."""
    d2 = (x[:, None, :] - centers.to(x.dtype)[None]).square().sum(-1)
    return torch.exp(d2 * (-0.5 / width.to(x.dtype) ** 2))


class _LogitMap:
    """``−‖x − c_i‖² / (2γ²)`` up to a per-row constant, shifted so that each row's largest logit is 0.

    ``‖x‖²`` is the same for every unit and drops out: the logits are one affine map of x. A width so small
    that ``1/γ²`` overflows (1e-20 in float32, 1e-200 in float64) would make that map inf and the responses
    NaN; such rows are recomputed as scores ``x·c_i − ½‖c_i‖²`` shifted first and scaled after, which turns
    the limit into what it is, the nearest centre's response 1.
    """

    def __init__(self, centers: Tensor, width: Tensor, dtype: torch.dtype) -> None:
        self.centers = centers
        self.inv = width.to(dtype).pow(-2)
        self.weight = (centers * self.inv).t()
        self.offset = centers.pow(2).sum(-1) * (-0.5 * self.inv)

    def shifted(self, x: Tensor) -> Tensor:
        logits = torch.addmm(self.offset, x, self.weight)
        # The shift cancels in the ratio, so it needs no gradient.
        top = logits.detach().amax(-1, keepdim=True)
        if bool(torch.isfinite(top).all()):
            return logits - top
        scores = torch.addmm(self.centers.pow(2).sum(-1) * -0.5, x, self.centers.t())
        scores = scores - scores.detach().amax(-1, keepdim=True)
        return scores * self.inv.clamp_max(torch.finfo(x.dtype).max)


class GaussianUnits(LocalModel):
    """Shared training of the models on normalized Gaussian units over K-means centres (RBFN, LMN).

    One step is one K-means iteration, the width update (the ``γ = d_max / √(2Q)`` rule unless a width is
    given, times ``width_factor``) and the subclass's closed-form ``_refit``. ``fit`` runs the K-means
    iterations alone and refits once, after the last: the intermediate output layers of ``step`` are only
    wanted by loops that evaluate the model after every step (validation curves, Lightning epochs), and
    ``fit``'s result is the same as that of ``start`` and ``step`` until convergence.
    """

    def __init__(
        self,
        n_centers: int,
        *,
        width: float | None,
        width_factor: float = 1.0,
        ridge: float = 0.0,
        max_iter: int,
        tol: float,
        seed: int | None,
        domain_factor: float,
    ) -> None:
        super().__init__(seed=seed, domain_factor=domain_factor)
        name = type(self).__name__
        # Checked here under the model's name, so that the quantizer's own checks never fire (no doubled prefix).
        n_centers = check_int(name, "n_centers", n_centers)
        max_iter = check_int(name, "max_iter", max_iter)
        tol = check_number(name, "tol", tol, positive=False)
        self.width = None if width is None else check_number(name, "width", width)
        self.width_factor = check_number(name, "width_factor", width_factor)
        self.ridge = check_number(name, "ridge", ridge, positive=False)
        self.kmeans = KMeans(n_centers, max_iter=max_iter, tol=tol, seed=seed)
        self.register_buffer("width_", torch.empty(0))
        self.register_buffer("coef_", torch.empty(0))

    @property
    def n_centers(self) -> int:
        """Number of centres Q (the quantizer's, so a loaded state brings its own)."""
        return self.kmeans.n_clusters

    @property
    def centers_(self) -> Tensor:
        return self.kmeans.prototypes

    @property
    def max_steps(self) -> int:
        return self.kmeans.max_iter

    def fit(self, x: Tensor, theta: Tensor) -> "GaussianUnits":
        """Fit the model: K-means until convergence or ``max_iter``, then one closed-form refit.

        The result equals ``start`` followed by ``step`` until it returns True (or ``max_steps`` steps).

        Args:
            x: End-effector positions. Shape ``[N, m]``.
            theta: Joint angles. Shape ``[N, n]``.

        Returns:
            self, fitted.

        Raises:
            ValueError: On mismatched shapes, NaN or inf, or fewer samples than centres.
        """
        self.start(x, theta)
        x, theta = self._check_training_data(x, theta)
        for _ in range(self.max_steps):
            if self.kmeans.step(x):
                break
        self._finish(x, theta, warn=True)
        self._mark_fitted(x, theta.shape[-1])
        return self

    def refit(self, x: Tensor, theta: Tensor) -> "GaussianUnits":
        """Re-solve the closed-form part on the current centres, after changing ``width_factor`` or ``ridge``.

        No K-means step runs: the centres do not depend on the width or the ridge, so this equals a fresh
        ``fit`` with the new settings and the same seed, at the cost of one least-squares solve. It lets a
        sweep evaluate several widths and ridges on one set of centres.

        Args:
            x: The training positions given to ``fit``. Shape ``[N, m]``.
            theta: The training joint angles given to ``fit``. Shape ``[N, n]``.

        Returns:
            self, refitted.

        Raises:
            NotFittedError: If the model was not fitted.
            ValueError: If x and theta are not the fit's widths, or not finite.
        """
        if not self.is_fitted:
            raise NotFittedError(f"{type(self).__name__}: call fit(x, theta) before refit()")
        x, theta = self._check_training_data(x, theta)
        if (x.shape[-1], theta.shape[-1]) != (self.in_features, self.out_features):
            raise ValueError(
                f"{type(self).__name__}.refit: got x [N, {x.shape[-1]}] and theta [N, {theta.shape[-1]}], "
                f"but the model was fitted with widths ({self.in_features}, {self.out_features})"
            )
        self.width_factor = check_number(type(self).__name__, "width_factor", self.width_factor)
        self.ridge = check_number(type(self).__name__, "ridge", self.ridge, positive=False)
        self._finish(x, theta, warn=True)
        return self

    def _predict_options(self) -> dict:
        return {"width_factor": self.width_factor, "ridge": self.ridge}

    def _start(self, x: Tensor, theta: Tensor) -> None:
        if self.n_centers > x.shape[0]:
            raise ValueError(
                f"{type(self).__name__}.fit: n_centers={self.n_centers} must be <= the number of training "
                f"samples, got N={x.shape[0]}"
            )
        self.kmeans.start(x, generator=self._generator)

    def _step(self, x: Tensor, theta: Tensor) -> bool:
        converged = self.kmeans.step(x)
        final = converged or int(self.kmeans.n_iter_) >= self.kmeans.max_iter
        # Rank-deficiency warnings only for the final refit, not for every intermediate K-means step.
        self._finish(x, theta, warn=final)
        return converged

    def _finish(self, x: Tensor, theta: Tensor, *, warn: bool) -> None:
        """The width of the current centres and the closed-form refit."""
        if self.width is None:
            width = default_width(self.centers_, self.kmeans.distortion_)
        else:
            width = torch.tensor(self.width, dtype=x.dtype, device=x.device)
        self.width_ = width * self.width_factor
        self.coef_ = self._refit(x, theta, warn=warn)

    def _refit(self, x: Tensor, theta: Tensor, *, warn: bool) -> Tensor:
        raise NotImplementedError

    def _anchors(self) -> Tensor:
        return self.centers_


class RBFN(GaussianUnits):
    """Radial basis function network: normalized Gaussian units on K-means centres (study §5, RBFN).

    ``θ(x) = M [1; z(x)]`` with ``z_i(x) = exp(−‖x − c_i‖² / (2γ²)) / Σ_j exp(−‖x − c_j‖² / (2γ²))``;
    the bias is folded into the unit weights (see the module docstring), so ``θ(x) = Σ_i z_i(x) w_i``.
    One training step is one K-means iteration followed by the least-squares refit of the output layer;
    ``fit`` refits once, after the last iteration (see ``GaussianUnits``).

    Beyond the study, ``width_factor`` widens the units and ``ridge`` regularizes the output layer: the
    weights solve ``(ΦᵀΦ + λ s P) w = Φᵀθ`` with ``Φ`` the ``[N, Q]`` normalized responses,
    ``s = tr(ΦᵀΦ) / Q`` and ``P = I − 11ᵀ/Q``. That is ridge regression on the study's form
    ``θ = b + Σ_i z_i m_i`` with the penalty ``λ s ‖m‖²`` and the bias b unpenalized (minimizing over b
    leaves ``‖P w‖²``, ``w_i = b + m_i``); see ``add_consensus_ridge``. Wide units make ``ΦᵀΦ`` badly
    conditioned, and the ridge is what keeps the weights bounded there.

    Also beyond the study, the classical RBF network with a polynomial tail: ``trend=d`` adds a global
    polynomial of total degree d in the standardized inputs ``u = (x − μ) / s`` (μ, s: the training inputs'
    mean and standard deviation), ``θ(x) = Σ_i φ_i(x) w_i + Σ_t p_t(u) b_t``, fitted jointly by least squares
    with the polynomial part unpenalized by the ridge. Normalized units already sum to 1, so their tail
    drops the constant monomial (the units' mean is the bias). Units that extrapolate as a constant (the
    normalized ones) or decay to 0 (``normalized=False``, plain Gaussians ``φ_i = exp(−‖x − c_i‖² / (2γ²))``,
    whose ridge is ``λ s ‖w‖²`` with ``s = tr(ΦᵀΦ) / Q``) leave the smooth global part of the map to the tail.

    Args:
        n_centers: Number of centres Q (>= 1, at most the number of training samples).
        width: Common width γ (> 0); None uses the study's rule ``γ = d_max / √(2Q)``, recomputed as the
            centres move (see ``default_width`` for Q = 1).
        width_factor: Multiplies the width, the rule's or the given one (> 0). None (the default) is 2 with
            the rule and 1 with a given ``width``. 2 is twice the study's rule (1 is the study's): on the
            study's three data sets (``scripts/bench_defaults.py``, ``benchmarks/bench_defaults.json``: test MS
            in rad², mean of runs 0–2, no ridge) it is better than the rule at every Q measured on every robot,
            e.g. at Q = 50: planar2r 6.11e-4 against 2.00e-3, puma560 4.32e-4 against 3.47e-3, hp6 2.78e-4
            against 2.25e-3 (Q = 25, 50, 100: 2.0–11× lower). Factors 3–4 suit the 6R arms better still but
            the planar arm worse than 2 at every Q.
        ridge: λ >= 0 of the output layer's ridge penalty above (0: ordinary least squares, the study's).
        normalized: Normalized Gaussian units (True, the study's) or plain Gaussians (False).
        trend: Degree (0..4) of the global polynomial tail above, or None for none (the study's).
        max_iter: Most K-means iterations (training steps).
        tol: K-means relative tolerance on the quantization error.
        seed: Seed of the model's generator (initial centres).
        domain_factor: See ``LocalModel``.

    Attributes:
        centers_: The centres, the K-means prototypes. Shape ``[Q, m]``.
        width_: The width in use, ``width_factor`` times γ (a scalar buffer).
        coef_: Output weights ``w_i``. Shape ``[Q, n]``.
        trend_coef_: Coefficients ``b_t`` of the polynomial tail. Shape ``[T, n]`` (``T = 0`` without one).
        trend_center_, trend_scale_: μ and s of the tail's standardization. Shape ``[m]`` (empty without one).

    Shape:
        - fit: ``x [N, m]``, ``theta [N, n]`` with ``N >= Q``.
        - forward: ``x [..., m] -> theta [..., n]``.

    Example:
        >>> x = torch.rand(200, 2, dtype=torch.float64)
        >>> theta = torch.stack([x.sum(-1), x[:, 0] * x[:, 1]], dim=-1)
        >>> model = RBFN(20, seed=0).fit(x, theta)
        >>> model(x[:5]).shape
        torch.Size([5, 2])
    """

    def __init__(
        self,
        n_centers: int,
        *,
        width: float | None = None,
        width_factor: float | None = None,
        ridge: float = 0.0,
        normalized: bool = True,
        trend: int | None = None,
        max_iter: int = 100,
        tol: float = 1e-4,
        seed: int | None = None,
        domain_factor: float = 1.5,
    ) -> None:
        if width_factor is None:
            width_factor = DEFAULT_WIDTH_FACTOR if width is None else 1.0
        super().__init__(
            n_centers, width=width, width_factor=width_factor, ridge=ridge, max_iter=max_iter, tol=tol,
            seed=seed, domain_factor=domain_factor,
        )
        self.normalized = check_bool("RBFN", "normalized", normalized)
        if trend is not None:
            trend = check_int("RBFN", "trend", trend, minimum=0)
            if trend > 4:
                raise ValueError(f"RBFN: trend must be None or a polynomial degree in 0..4, got {trend}")
        self.trend = trend
        self.register_buffer("trend_coef_", torch.empty(0))
        self.register_buffer("trend_center_", torch.empty(0))
        self.register_buffer("trend_scale_", torch.empty(0))

    def _predict_options(self) -> dict:
        return {**super()._predict_options(), "normalized": self.normalized, "trend": self.trend}

    def _units(self, x: Tensor) -> Tensor:
        if self.normalized:
            return normalized_basis(x, self.centers_, self.width_)
        return gaussian_basis(x, self.centers_, self.width_)

    def _tail(self, x: Tensor) -> Tensor:
        u = (x - self.trend_center_.to(x.dtype)) / self.trend_scale_.to(x.dtype)
        return monomials(u, self.trend, constant=not self.normalized)

    def _refit(self, x: Tensor, theta: Tensor, *, warn: bool) -> Tensor:
        q = self.n_centers
        if self.trend is None:
            self.trend_center_, self.trend_scale_ = x.new_zeros(0), x.new_zeros(0)
            self.trend_coef_ = theta.new_zeros(0, theta.shape[1])
        else:
            scale = x.std(dim=0) if x.shape[0] > 1 else torch.ones_like(x[0])
            # A constant input carries no trend; a unit scale keeps the standardization finite.
            self.trend_center_, self.trend_scale_ = x.mean(dim=0), torch.where(scale > 0, scale, torch.ones_like(scale))

        def design(xb: Tensor) -> Tensor:
            units = self._units(xb)
            return units if self.trend is None else torch.cat([units, self._tail(xb)], dim=1)

        # Normal equations accumulated over blocks of samples: no [N, Q] design matrix for large N.
        blocks = ((design(x[s : s + rows]), theta[s : s + rows], None) for s, rows in sample_blocks(x.shape[0], q))
        gram, rhs, dtype = normal_equations(blocks)
        if self.normalized:
            add_consensus_ridge(gram, q, 1, self.ridge)
        elif self.ridge > 0:
            # Plain Gaussians have no sum-to-one bias to spare: the ridge is on all unit weights.
            idx = torch.arange(q, device=gram.device)
            gram[idx, idx] += self.ridge * gram[idx, idx].mean()
        rcond = ridge_rcond(self.ridge, gram.shape[-1])
        coef = solve_normal_equations(gram, rhs, warn=warn, what="RBFN output layer", rcond=rcond).solution.to(dtype)
        self.trend_coef_ = coef[q:]
        return coef[:q]

    def _predict(self, x: Tensor) -> Tensor:
        if self.normalized:
            out = normalized_mixture(x, self.centers_, self.width_, self.coef_)
        else:
            out = torch.cat([gaussian_basis(x[s : s + _CHUNK], self.centers_, self.width_) @ self.coef_
                             for s in range(0, x.shape[0], _CHUNK)]) if x.shape[0] else x.new_zeros(0, self.coef_.shape[1])
        if self.trend is not None:
            out = out + self._tail(x) @ self.trend_coef_
        return out
