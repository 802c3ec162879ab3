"""LMN: local model network, the RBF network with a linear model per unit (study §5).

``θ(x) = Σ_i z_i(x) M_i [1; x − c_i]`` with the normalized Gaussian responses ``z_i`` of the RBF network
(K-means centres, common width). Each ``M_i`` is fitted by least squares on the samples whose largest basis
response is i, that is on the Voronoi cell of ``c_i`` (the width is common, so the largest response is the
nearest centre). All cells are solved in one batched weighted least-squares problem with 0/1 weights (one
``solve_normal_equations`` call).

**Known issue** (study §5): the study writes the local models without a constant, ``M_i x``; that form is
``bias=False``. The affine form centred on the unit is the default.

A cell with too few samples (or collinear ones) does not determine its local map. Its map is taken as the
global least-squares map (affine, or linear for ``bias=False``) corrected by the minimum-norm least-squares
fit of the cell's residuals: an empty cell gets the global map, a tiny one fits its samples where it can
and follows the global map in the directions they leave open. A ``RuntimeWarning`` counts such cells.
Well-posed cells get their plain least-squares map (the correction of an exact fit is the fit itself).

``fitting="global"`` (beyond the study, the default) fits all local maps jointly, by one least-squares problem
through the blended output ``θ(x) = Σ_i z_i(x) M_i [1; x − c_i]``, which is linear in the stacked ``M_i`` (the
training of local model networks by Murray-Smith and Johansen). The local fit (``fitting="local"``, the
study's) ignores the blending: with the study's width each prediction mixes several neighbours' maps
extrapolated out of their cells, which on the planar arm makes it ten times worse than using the winner's map
alone; the global fit removes that error. Measured on the study's three data sets (``scripts/bench_defaults.py``,
``benchmarks/bench_defaults.json``: test MS in rad², mean of runs 0–2 of ``split(data, seed=0, run=r)``, the
width rule, no ridge), the global fit is better at every Q measured on every robot, e.g. at Q = 50: planar2r
3.45e-4 against 1.34e-2 (local), puma560 2.35e-4 against 7.53e-4, hp6 1.37e-4 against 5.52e-4 (Q = 10..100:
2.7–44× lower). The study's protocol passes ``fitting="local"`` (``torchik.study.registry.STUDY_SETTINGS``).

Beyond the study, ``width_factor`` widens the units and ``ridge`` regularizes the maps. In the global fit the
penalty is ``λ Σ_j s_j ‖P β_{·j}‖²`` over the units' coefficients β of each local feature j (offset, and the
slope of each input or each input's linear coefficient), ``P = I − 11ᵀ/Q``: the units' deviations from their
mean map are penalized, not the mean map (``torchik.models.rbfn.add_consensus_ridge``). In the local fit
each cell's correction of the global map is penalized on its slopes, ``λ s_i ‖Δ A_i‖²`` with ``s_i`` the
mean diagonal of the cell's slope Gram matrix (``tr(Σ_k d_k d_kᵀ) / m`` over the cell's samples,
``d_k = x_k − c_i``, or ``x_k`` for ``bias=False``): the offset is free and a large λ gives every cell the
global slopes.
"""

from __future__ import annotations

import torch
from torch import Tensor

from torchik._checks import check_bool, check_choice
from torchik._checks import warn as warn_user
from torchik.linalg import add_bias, lstsq, normal_equations, offset_scale, solve_normal_equations
from torchik.models.rbfn import (
    GaussianUnits, add_consensus_ridge, normalized_basis, normalized_mixture, ridge_rcond, sample_blocks,
)

__all__ = ["LMN"]


class LMN(GaussianUnits):
    """Local model network: normalized Gaussian units, each with its own linear map (study §5, LMN).

    ``θ(x) = Σ_i z_i(x) M_i [1; x − c_i]`` (``bias=True``) or ``Σ_i z_i(x) M_i x`` (``bias=False``, the
    study's literal form). With one centre it is the global affine least-squares fit.

    Args:
        n_centers: Number of centres Q (>= 1, at most the number of training samples).
        width: Common width γ (> 0); None uses the study's rule ``γ = d_max / √(2Q)`` (see
            ``torchik.models.rbfn.default_width``).
        width_factor: Multiplies the width, the rule's or the given one (> 0; 1 is the study's).
        ridge: λ >= 0 of the ridge penalty of the module docstring (0: ordinary least squares, the study's).
        bias: Fit affine local maps on ``[1; x − c_i]`` (True) or linear maps on ``x`` (False).
        fitting: ``"global"`` (the default: all maps jointly through the normalized-Gaussian blend;
            ``Q (1 + m)`` coefficients per joint, so keep ``Q (1 + m)`` well below the number of samples) or
            ``"local"`` (the study's: each map by least squares on its own cell). The default is the measured
            better of the two on the study's three data sets (module docstring).
        max_iter: Most K-means iterations (training steps).
        tol: K-means relative tolerance on the quantization error.
        seed: Seed of the model's generator (initial centres).
        domain_factor: See ``LocalModel``.

    Attributes:
        centers_: The centres, the K-means prototypes. Shape ``[Q, m]``.
        width_: The width γ in use (a scalar buffer).
        coef_: Local maps ``M_iᵀ``: ``θ_i = [1; x − c_i]ᵀ coef_[i]``. Shape ``[Q, 1 + m, n]``
            (``[Q, m, n]`` with ``θ_i = xᵀ coef_[i]`` for ``bias=False``).

    Shape:
        - fit: ``x [N, m]``, ``theta [N, n]`` with ``N >= Q``.
        - forward: ``x [..., m] -> theta [..., n]``.

    Example:
        >>> x = torch.rand(200, 2, dtype=torch.float64)
        >>> theta = torch.stack([x.sum(-1), x[:, 0] * x[:, 1]], dim=-1)
        >>> model = LMN(10, seed=0).fit(x, theta)
        >>> model(x[:5]).shape
        torch.Size([5, 2])
    """

    def __init__(
        self,
        n_centers: int,
        *,
        width: float | None = None,
        width_factor: float = 1.0,
        ridge: float = 0.0,
        bias: bool = True,
        fitting: str = "global",
        max_iter: int = 100,
        tol: float = 1e-4,
        seed: int | None = None,
        domain_factor: float = 1.5,
    ) -> None:
        check_bool("LMN", "bias", bias)
        check_choice("LMN", "fitting", fitting, ("local", "global"))
        super().__init__(
            n_centers, width=width, width_factor=width_factor, ridge=ridge, max_iter=max_iter, tol=tol,
            seed=seed, domain_factor=domain_factor,
        )
        self.bias = bias
        self.fitting = fitting

    def _predict_options(self) -> dict:
        return {**super()._predict_options(), "bias": self.bias, "fitting": self.fitting}

    def _refit(self, x: Tensor, theta: Tensor, *, warn: bool) -> Tensor:
        if self.fitting == "global":
            return self._fit_global(x, theta, warn=warn)
        # The K-means cells of the training samples; a refit after loading a state finds them anew.
        labels = self.kmeans._labels
        if labels is None or labels.shape[0] != x.shape[0]:
            labels = self.kmeans.winner(x)
        return self._fit_cells(x, theta, labels, warn=warn)

    def _fit_global(self, x: Tensor, theta: Tensor, *, warn: bool) -> Tensor:
        c = self.centers_
        q, n = c.shape[0], theta.shape[1]
        p = x.shape[1] + 1 if self.bias else x.shape[1]
        # Offsets in units of a power of two near the data's spread, so the rank test does not depend on the
        # input unit (see offset_scale); the slope rows are scaled back at the end, exactly.
        s = offset_scale(x) if self.bias else 1.0

        def features(xb: Tensor) -> Tensor:
            z = normalized_basis(xb, c, self.width_)  # [B, Q]
            local = add_bias((xb[:, None, :] - c) / s) if self.bias else xb[:, None, :].expand(-1, q, -1)  # [B, Q, p]
            return (z[:, :, None] * local).reshape(xb.shape[0], -1)

        # Normal equations accumulated over blocks of samples: no [N, Q p] design matrix for large N.
        blocks = ((features(x[s : s + rows]), theta[s : s + rows], None) for s, rows in sample_blocks(x.shape[0], q * p))
        gram, rhs, dtype = normal_equations(blocks)
        add_consensus_ridge(gram, q, p, self.ridge)
        solution, deficient = solve_normal_equations(gram, rhs, warn=False, rcond=ridge_rcond(self.ridge, q * p))
        solution = solution.to(dtype)
        if warn and bool(deficient):
            warn_user(
                f"LMN: the global fit of {q} local maps ({q * p} coefficients per joint from "
                f"{x.shape[0]} samples) is rank deficient; its minimum-norm solution is used. Fewer centres "
                "or a wider width make it well posed."
            )
        solution = solution.reshape(q, -1, n)
        return torch.cat([solution[:, :1], solution[:, 1:] / s], dim=1) if self.bias else solution

    def _fit_cells(self, x: Tensor, theta: Tensor, labels: Tensor, *, warn: bool) -> Tensor:
        c = self.centers_
        q, n = c.shape[0], theta.shape[1]
        # Offsets in units of a power of two near the data's spread (offset_scale): the rank tests of the
        # cells and of the global map do not depend on the input unit, and the slopes are scaled back exactly.
        s = offset_scale(x) if self.bias else 1.0
        if self.bias:
            xs, c = x / s, c / s
            design = add_bias(xs - c[labels])  # row [1; x_k − c_i] of sample k in its cell i
            glob = lstsq(add_bias(xs), theta, what="LMN global affine fit").solution
            # The global map θ = g0 + xᵀ G1 written in cell i's coordinates: [g0 + c_iᵀ G1; G1].
            prior = torch.cat([(glob[:1] + c @ glob[1:])[:, None], glob[1:].expand(q, -1, -1)], dim=1)
        else:
            design = x
            glob = lstsq(x, theta, what="LMN global linear fit").solution
            prior = glob.expand(q, -1, -1)
        p = design.shape[1]
        # The cells' weighted problems (0/1 weights: a sample belongs to its own cell only) share one batched
        # solve; their Gram matrices are accumulated sample by sample instead of over a [Q, N, p] design.
        work = torch.promote_types(x.dtype, torch.float64)
        a = design.to(work)
        residual = (theta - torch.einsum("kp,kpn->kn", design, prior[labels])).to(work)
        gram = a.new_zeros(q, p * p).index_add_(0, labels, (a[:, :, None] * a[:, None, :]).reshape(-1, p * p))
        rhs = a.new_zeros(q, p * n).index_add_(0, labels, (a[:, :, None] * residual[:, None, :]).reshape(-1, p * n))
        gram = gram.reshape(q, p, p)
        if self.ridge > 0:
            # λ s_i on the diagonal of the slope rows (all rows without bias); s_i their mean diagonal.
            first = 1 if self.bias else 0
            slopes = gram.diagonal(dim1=-2, dim2=-1)[:, first:]
            penalty = gram.new_zeros(q, p)
            penalty[:, first:] = self.ridge * slopes.mean(-1, keepdim=True)
            gram = gram + torch.diag_embed(penalty)
        delta, deficient = solve_normal_equations(gram, rhs.reshape(q, p, n), warn=False)
        n_bad = int(deficient.sum())
        if warn and n_bad:
            warn_user(
                f"LMN: {n_bad} of {q} cells have too few (or collinear) samples to determine their local "
                f"map; they follow the global {'affine' if self.bias else 'linear'} fit where their samples "
                "leave it open."
            )
        coef = prior + delta.to(x.dtype)
        return torch.cat([coef[:, :1], coef[:, 1:] / s], dim=1) if self.bias else coef

    def _predict(self, x: Tensor) -> Tensor:
        c, coef = self.centers_, self.coef_
        q, n, m = c.shape[0], coef.shape[-1], x.shape[-1]
        bias = self.bias
        slopes = coef[:, 1:] if bias else coef  # [Q, m, n]
        # Σ z_i (o_i + xᵀ A_i): one mixture of [o_i | A_i], contracted with x before normalizing.
        offsets = coef[:, 0] - torch.einsum("qm,qmn->qn", c, slopes) if bias else slopes.new_zeros(q, n)
        values = torch.cat([offsets, slopes.reshape(q, m * n)], dim=1)
        return normalized_mixture(x, c, self.width_, values, linear=True)


