"""LWR: locally weighted regression (Schaal, Atkeson and Vijayakumar), a lazy local model (study §5).

For a query ``x_q`` every stored sample gets the weight ``w_k = exp(−½ (x_k − x_q)ᵀ D (x_k − x_q))`` with
``D = diag(1/σ_j²)``; samples with ``w_k ≤ w_cut`` are dropped; a local polynomial is fitted on the rows
``[1; x_k − x_q]`` (``degree=1``, the study's affine map) or ``[1; x_k − x_q; upper((x_k − x_q)(x_k − x_q)ᵀ)]``
(``degree=2``, local quadratic terms), and the prediction is its constant term, the fit's value at ``x_q``.

**Known issue** (study §5): the study's formula fits the kept samples by plain least squares; Schaal's LWR
weights the fit by ``w``. ``weighted=True`` (default) is Schaal's, ``weighted=False`` the study's.

Speed: no loop over queries. Three paths give the same answer, and ``search="auto"`` picks the cheapest:

* **Dense moments** (``degree=1``, any device): the weights of a chunk of queries are one ``[B, N]`` matrix and
  every per-query normal equation is built from weighted moments of the stored samples (one matrix product of
  the weights with ``[1, x, x xᵀ, θ, x θᵀ]``), summed over blocks of samples. Moments are taken in
  coordinates centred on the training mean and scaled by σ.
* **Dense pairs** (``degree=2``, any device): the regressors of every (query, sample) pair are formed in
  query-centred, σ-scaled coordinates for blocks of queries and samples and their moments accumulated with
  batched matrix products.
* **Neighbour lists** (CPU only): a k-d tree (``scipy.spatial.cKDTree``) on the σ-scaled inputs, built at
  fit in O(N log N), gives each query the samples inside the radius beyond which a weight cannot matter
  (exact duplicates of an input are stored once, with their multiplicity and mean θ, which leaves every
  moment of the fit unchanged and keeps duplicate-heavy data at O(N log N); so does the k-d tree of the
  domain radius);
  they are gathered into padded ``[B, K]`` blocks and fitted as in the pair path. With ``w_cut > 0`` the
  radius is ``r = √(−2 ln w_cut)`` in σ units, so exactly the samples with ``w_k > w_cut`` are kept and the
  answer equals the dense one up to rounding. With ``w_cut = 0`` the radius is
  ``r_q² = d_min² + 2 ln(N / 1e-12)`` (``d_min``: the query's nearest-sample distance in σ units), so every
  dropped sample weighs less than ``1e-12 / N`` of the largest weight and all dropped samples together less
  than ``1e-12`` of it: each weighted moment changes by at most that fraction of the largest weight times
  the dropped samples' regressor magnitude, which is what the prediction can differ from the dense sum.
  ``auto`` takes this path on the CPU when there are at least ``2**14`` samples and the radius of a few
  probe queries holds on average at most 5 % of them (``degree=1``) or 40 % (``degree=2``), the measured
  break-even points; elsewhere, e.g. a wide bandwidth with ``w_cut = 0``, the dense path is cheaper. On
  CUDA ``auto`` always takes a dense path (chunked, no host copies); ``"tree"`` there is refused rather than
  copying the data to the host.

In every path the intercept is eliminated first, which leaves the weighted covariance system ``C A = S`` of
the regressors, solved for all queries of a block in one ``solve_normal_equations`` call; the prediction
is then ``θ̄_w + (a(x_q) − ā_w)ᵀ A`` (``a(x_q)`` is zero for the query-centred regressors), algebraically
the constant term of the fit. A regressor whose weighted variance is at the rounding level of its second
moment (a single kept sample, exact duplicates) is treated as absent rather than as data.

Fallbacks: a query whose weights all fall at or below the cutoff keeps its most heavily weighted
sample(s), so it is never left without data (the neighbour path finds them with a nearest-neighbour query,
keeping up to four exactly tied samples); a query whose kept samples do not determine the regressors'
coefficients (too few, or collinear) gets the minimum-norm coefficients, and with a single kept sample the
prediction is that sample's θ. Weights are normalized by each query's largest weight before the fit (a
common factor does not change a weighted least-squares solution), so queries far from the data give no 0/0.
"""

from __future__ import annotations

import itertools
import math
from typing import Iterable, Sequence

import numpy as np
import torch
from scipy.spatial import cKDTree
from torch import Tensor

from torchik._checks import check_bool, check_choice, check_int, check_number
from torchik.linalg import solve_normal_equations
from torchik.models.base import LocalModel

__all__ = ["LWR"]

# Elements of the [queries, samples] weight block processed at once, and the most samples per block.
_CHUNK_ELEMENTS = 1 << 20
_SAMPLE_BLOCK = 1 << 14
# Above this many point-sample pairs, nearest-sample distances on the CPU come from a k-d tree (O(N log N))
# instead of blocked brute force (O(N²) for the training spacing).
_KDTREE_PAIRS = 1 << 26
# Neighbour-list path: the fewest samples it is tried for, the largest fraction of the samples a query's
# radius may hold on average (probed on a few queries) for it to beat the dense path, the number of probe
# queries, the total weight it may neglect with cutoff = 0 (relative to the query's largest weight), and
# the (query, neighbour) slots of one gathered block.
# The fractions are the measured break-even (UR5 data, 1e5 samples, 2 threads): a gathered neighbour costs
# about 15x a sample of the dense degree-1 moments, and about as much as a pair of the dense degree-2 path.
_TREE_MIN_SAMPLES = 1 << 14
_TREE_FRACTION = {1: 0.05, 2: 0.4}
_TREE_PROBES = 32
_TAIL = 1e-12
_PAIR_ELEMENTS = 1 << 20
# Relative widening of the neighbour radius, so that rounding in the tree never drops a sample whose
# weight, computed here, is above the cutoff (the kept set is then decided by that weight alone).
_RADIUS_SLACK = 1e-9
# Nearest samples a query with nothing above the cutoff keeps when they are exactly tied.
_TIES = 4

_SEARCHES = ("auto", "dense", "tree")

#: ``bandwidth_factor`` of the standard-deviation rule when none is given (see ``LWR``).
DEFAULT_BANDWIDTH_FACTOR = 0.1


class LWR(LocalModel):
    """Locally weighted regression: a weighted local polynomial fit around every query (study §5, LWR).

    ``θ(x_q) = b_q`` where ``[b_q; A_q] = argmin Σ_{k: w_k > w_cut} ω_k ‖θ_k − b − A φ(x_k − x_q)‖²`` with
    ``w_k = exp(−½ Σ_j (x_kj − x_qj)² / σ_j²)``, ``ω_k = w_k`` (``weighted=True``) or 1 (``weighted=False``),
    and ``φ(d) = d`` (``degree=1``) or ``φ(d) = [d; d_i d_j for i ≤ j]`` (``degree=2``).
    Fitting only stores the samples (and, on the CPU for large N, builds a k-d tree); all work happens at
    prediction.

    Args:
        bandwidth: σ, one scalar for all inputs or one per input (> 0, finite); None uses the per-input
            standard deviation of the training inputs (the study's ``D = diag(1/σ_j²)``).
        bandwidth_factor: Multiplies σ, whether it comes from the standard-deviation rule or is given
            (> 0, finite). Read at fit: ``bandwidth_`` holds the product. None (the default) is 0.1 with the
            standard-deviation rule and 1 with a given ``bandwidth``. 0.1 is a tenth of the study's
            σ_j = std of input j (1 is the study's rule): on the study's three data sets
            (``scripts/bench_defaults.py``, ``benchmarks/bench_defaults.json``: test MS in rad², mean of runs
            0–2, ``degree=1``, ``cutoff=0``) planar2r 5.77e-4 against 2.91e-2, puma560 2.24e-4 against
            2.58e-3, hp6 1.75e-4 against 1.39e-3 (8–50× lower; 1/2, 1/4 and 1/8 of σ are better than σ on every
            robot too). Much larger data sets want a narrower factor: the MSE-optimal bandwidth of a local
            linear fit shrinks as N^(−1/(m+4)).
        degree: 1 for the local affine fit (the study's), 2 to add the local quadratic terms. Can be changed
            after fitting.
        cutoff: Weight threshold ``w_cut`` in [0, 1); samples with ``w_k ≤ w_cut`` are dropped. Can be changed
            after fitting (``model.cutoff = ...``); see ``mean_weight`` and ``cutoff_grid``.
        weighted: Weight the local fit by ``w`` (Schaal) or not (the study's plain least squares).
        search: How each query finds its samples: ``"auto"`` (the cheapest, see the module notes),
            ``"dense"`` (all stored samples, any device) or ``"tree"`` (k-d tree neighbour lists, CPU only).
            Gives the same predictions up to rounding (and, with ``cutoff=0``, the documented tail).
        seed: Unused by the algorithm (it is deterministic); kept for the common interface.
        domain_factor: See ``LocalModel``.

    Attributes:
        x_: Stored training inputs. Shape ``[N, m]``.
        theta_: Stored training outputs. Shape ``[N, n]``.
        bandwidth_: σ per input, ``bandwidth_factor`` included. Shape ``[m]``.

    Shape:
        - fit: ``x [N, m]``, ``theta [N, n]``.
        - forward: ``x [..., m] -> theta [..., n]``.

    Example:
        >>> x = torch.rand(300, 2, dtype=torch.float64)
        >>> theta = torch.stack([x.sum(-1), x[:, 0] * x[:, 1]], dim=-1)
        >>> model = LWR(bandwidth=0.1).fit(x, theta)
        >>> model(x[:5]).shape
        torch.Size([5, 2])
        >>> LWR(bandwidth_factor=0.5, degree=2).fit(x, theta)(x[:5]).shape
        torch.Size([5, 2])
    """

    _anchors_are_samples = True

    def __init__(
        self,
        *,
        bandwidth: float | Sequence[float] | None = None,
        bandwidth_factor: float | None = None,
        degree: int = 1,
        cutoff: float = 0.0,
        weighted: bool = True,
        search: str = "auto",
        seed: int | None = None,
        domain_factor: float = 1.5,
    ) -> None:
        super().__init__(seed=seed, domain_factor=domain_factor)
        self.bandwidth = self._check_bandwidth(bandwidth)
        if bandwidth_factor is None:
            bandwidth_factor = DEFAULT_BANDWIDTH_FACTOR if self.bandwidth is None else 1.0
        self.bandwidth_factor = check_number("LWR", "bandwidth_factor", bandwidth_factor)
        self.degree = degree
        self.cutoff = cutoff
        self.weighted = check_bool("LWR", "weighted", weighted)
        self.search = search
        self._tree: cKDTree | None = None
        self._tree_key: tuple | None = None
        self._packed: Tensor | None = None
        self._packed_counts: Tensor | None = None
        self.register_buffer("x_", torch.empty(0))
        self.register_buffer("theta_", torch.empty(0))
        self.register_buffer("bandwidth_", torch.empty(0))

    # ------------------------------------------------------------------ hyper-parameters
    @property
    def cutoff(self) -> float:
        """Weight threshold ``w_cut`` in [0, 1); may be changed after fitting."""
        return self._cutoff

    @cutoff.setter
    def cutoff(self, value: float) -> None:
        self._cutoff = check_number("LWR", "cutoff", value, positive=False, below=1.0)

    @property
    def degree(self) -> int:
        """Degree of the local polynomial, 1 (affine) or 2 (quadratic); may be changed after fitting."""
        return self._degree

    @degree.setter
    def degree(self, value: int) -> None:
        value = check_int("LWR", "degree", value)
        if value not in (1, 2):
            raise ValueError(f"LWR: degree must be 1 (local affine) or 2 (local quadratic), got {value}")
        self._degree = value

    @property
    def search(self) -> str:
        """Neighbour search, ``"auto"``, ``"dense"`` or ``"tree"``; may be changed after fitting."""
        return self._search

    @search.setter
    def search(self, value: str) -> None:
        self._search = check_choice("LWR", "search", value, _SEARCHES)

    @staticmethod
    def _check_bandwidth(bandwidth: float | Sequence[float] | None) -> tuple[float, ...] | None:
        if bandwidth is None:
            return None
        if isinstance(bandwidth, (str, bytes, Tensor)) or not isinstance(bandwidth, (Sequence, int, float)):
            raise TypeError(
                f"LWR: bandwidth must be a number, a sequence of numbers or None, got {type(bandwidth).__name__}"
            )
        values = (bandwidth,) if isinstance(bandwidth, (int, float)) else tuple(bandwidth)
        if not values:
            raise ValueError("LWR: bandwidth must hold at least one value, got an empty sequence")
        return tuple(check_number("LWR", "bandwidth", v) for v in values)

    def _predict_options(self) -> dict:
        # The cutoff, the weighting and the degree decide the predictions, so a saved model carries them;
        # the factor is already in bandwidth_ and is saved so that the loaded model reports it.
        return {"cutoff": self._cutoff, "weighted": self.weighted, "degree": self._degree,
                "bandwidth_factor": self.bandwidth_factor}

    # ------------------------------------------------------------------ study helpers
    def mean_weight(self, x: Tensor) -> Tensor:
        """Mean of the weights ``w_k(x_q)`` over the queries and all stored samples (the study's mean(W)).

        Args:
            x: Queries, e.g. the validation inputs. Shape ``[..., m]``.

        Returns:
            Scalar tensor in the model's dtype.
        """
        flat = self._check_query(x)
        total = flat.new_zeros(())
        u, _ = self._scaled_samples()
        for logits in self._chunks(flat, u):
            total = total + logits.exp().sum()
        return total / max(flat.shape[0] * self.x_.shape[0], 1)

    def cutoff_grid(self, x: Tensor, ks: Iterable[int] = range(-5, 6), step: float = 0.1) -> list[float]:
        """The study's cutoff grid ``w_cut = mean(W) + step·K``, kept inside [0, 1) and without repeats.

        Args:
            x: Queries the mean weight is taken over (the validation inputs). Shape ``[..., m]``.
            ks: The values of K.
            step: Grid step.

        Returns:
            Sorted cutoffs, each valid for ``model.cutoff``.
        """
        mean = float(self.mean_weight(x))
        top = math.nextafter(1.0, 0.0)
        return sorted({min(max(mean + step * k, 0.0), top) for k in ks})

    # ------------------------------------------------------------------ LocalModel hooks
    def _start(self, x: Tensor, theta: Tensor) -> None:
        if self.bandwidth is not None and len(self.bandwidth) not in (1, x.shape[1]):
            raise ValueError(
                f"LWR.fit: bandwidth has {len(self.bandwidth)} values, expected 1 or one per input ({x.shape[1]})"
            )

    def _step(self, x: Tensor, theta: Tensor) -> bool:
        if self.bandwidth is None:
            sigma = x.std(dim=0) if x.shape[0] > 1 else torch.zeros_like(x[0])
            # A constant input carries no distance information; a unit σ keeps D finite.
            sigma = torch.where(sigma > 0, sigma, torch.ones_like(sigma))
        else:
            sigma = torch.tensor(self.bandwidth, dtype=x.dtype, device=x.device).expand(x.shape[1]).clone()
        self.bandwidth_ = sigma * self.bandwidth_factor
        self.x_ = x.clone()
        self.theta_ = theta.clone()
        self._tree = self._tree_key = self._packed = self._packed_counts = None
        if self._search != "dense" and x.device.type == "cpu" and (
            self._search == "tree" or x.shape[0] >= _TREE_MIN_SAMPLES
        ):
            self._neighbour_tree(self._scaled_samples()[0])
        return True

    def _predict(self, x: Tensor) -> Tensor:
        u, centre = self._scaled_samples()
        q = (x - centre) / self.bandwidth_
        if self._use_tree(q, u):
            return self._predict_tree(q, u)
        if self._degree == 1:
            return self._predict_moments(q, u)
        return self._predict_pairs(q, u)

    # ------------------------------------------------------------------ dense moments (degree 1)
    def _predict_moments(self, q: Tensor, u: Tensor) -> Tensor:
        m, n = q.shape[1], self.theta_.shape[1]
        features = torch.cat(
            [
                torch.ones_like(u[:, :1]),
                u,
                (u[:, :, None] * u[:, None, :]).reshape(-1, m * m),
                self.theta_,
                (u[:, :, None] * self.theta_[:, None, :]).reshape(-1, m * n),
            ],
            dim=1,
        )
        right = _log_weight_factor(u)
        rows = _query_rows(u.shape[0])
        mom = torch.cat([self._moments(q[i : i + rows], right, features) for i in range(0, q.shape[0], rows)])
        # Rows whose kept weights are all zero or underflowed (or overflowed to NaN, far from the data) get the
        # same fit with weights relative to the largest one, keeping that sample at least when the cutoff
        # drops everything.
        weak = (~(mom[:, 0] >= math.sqrt(torch.finfo(mom.dtype).tiny))).nonzero().squeeze(1)
        for i in range(0, weak.numel(), rows):
            rows_i = weak[i : i + rows]
            mom = mom.index_put((rows_i,), self._moments(q[rows_i], right, features, relative=True))
        s0 = mom[:, :1]
        mean_u = mom[:, 1 : 1 + m] / s0
        o = 1 + m + m * m
        mean_t = mom[:, o : o + n] / s0
        cov = mom[:, 1 + m : o].reshape(-1, m, m) / s0[:, :, None] - mean_u[:, :, None] * mean_u[:, None, :]
        cross = mom[:, o + n :].reshape(-1, m, n) / s0[:, :, None] - mean_u[:, :, None] * mean_t[:, None, :]
        second = mom[:, 1 + m : o].reshape(-1, m, m).diagonal(dim1=1, dim2=2) / s0
        cov, cross = _drop_rounding_noise(cov, cross, second)
        slope = solve_normal_equations(cov, cross, what="LWR local fit").solution
        offset = q - mean_u
        out = mean_t
        for j in range(m):
            out = out + offset[:, j : j + 1] * slope[:, j]
        return out

    def _moments(self, q: Tensor, right: Tensor, features: Tensor, *, relative: bool = False) -> Tensor:
        """Weighted moments ``Σ_k ω_k f_k`` of the stored samples for scaled queries ``[B, m] -> [B, F]``.

        Summed over blocks of stored samples, so no more than ``B x _SAMPLE_BLOCK`` weights exist at once.
        """
        left = _log_weight_factor(q, query=True)
        blocks = _sample_blocks(right.shape[0])
        if relative:
            top = torch.stack([(left @ right[s:e].t()).amax(dim=1) for s, e in blocks]).amax(dim=0)[:, None]
            far = ~torch.isfinite(top[:, 0])
            log_cut = math.log(self._cutoff) if self._cutoff > 0 else -math.inf
            # Log-weights from the product form carry a rounding error of a few eps·(‖q‖² + ‖u‖²), which can
            # differ between equal samples in different rows of the product: samples within it of the top count
            # as tied with it.
            tie = 64 * torch.finfo(q.dtype).eps * (left[:, -2:-1].abs() + right[:, -1].abs().amax() + 1.0)
            top_tied = top - tie
        total = None
        for s, e in blocks:
            logits = left @ right[s:e].t()
            if relative:
                keep = (logits > log_cut) | (logits >= top_tied)
                w = (logits - top).exp() if self.weighted else torch.ones_like(logits)
                part = torch.where(keep, w, torch.zeros_like(w)) @ features[s:e]
            elif self.weighted:
                w = logits.exp_()
                # threshold keeps w where w > cutoff and zeroes the rest, in one fused pass.
                part = (torch.nn.functional.threshold(w, self._cutoff, 0.0) if self._cutoff > 0 else w) @ features[s:e]
            else:
                part = (logits.exp_() > self._cutoff).to(logits.dtype) @ features[s:e]
            total = part if total is None else total + part
        if relative and bool(far.any()):
            # So far from the data that ‖q‖² overflows: the limit of the weights is the nearest sample alone.
            total = total.index_put((far.nonzero().squeeze(1),), features[self._nearest_sample(q[far], right)])
        return total

    # ------------------------------------------------------------------ pair moments (degree 2, neighbour lists)
    def _pair_moments(self, q: Tensor, ut: Tensor, theta: Tensor, valid: Tensor | None, top: Tensor | None = None):
        """Moments of the regressors of (query, sample) pairs in query-centred, σ-scaled coordinates.

        Args:
            q: Scaled queries. Shape ``[B, m]``.
            ut: Their samples, scaled and transposed (``[B, m, K]``, or ``[1, m, K]`` for the same samples
                for every query).
            theta: The samples' outputs. Shape ``[B, K, n]``, or ``[K, n]`` for the same samples.
            valid: Which of the K slots hold a sample (None: all). Shape ``[B, K]``.
            top: Each query's largest log-weight over all its samples; None takes it over these K.

        Returns:
            ``M = Σ_k ω_k a_k [a_kᵀ, θ_kᵀ]`` with ``a_k = [1; φ(d_k)]`` (``[B, 1+p, 1+p+n]``) and ``top`` ``[B]``.
            Weights are relative to ``exp(top)``; the sample(s) at ``top`` are kept whatever the cutoff.
        """
        d = ut - q[:, :, None]
        logits = -0.5 * (d * d).sum(1)
        if valid is not None:
            logits = logits.masked_fill(~valid, -math.inf)
        if top is None:
            top = logits.amax(dim=1)
        log_cut = math.log(self._cutoff) if self._cutoff > 0 else -math.inf
        keep = (logits > log_cut) | (logits == top[:, None])
        if valid is not None:
            keep = keep & valid
        w = (logits - top[:, None]).exp() if self.weighted else torch.ones_like(logits)
        w = torch.where(keep, w, torch.zeros_like(w))
        # Regressors as rows [B, 1+p, K]: every row is contiguous, and the moments are two batched products.
        a = _regressor_rows(d, self._degree)
        aw = a * w[:, None, :]
        return torch.cat([aw @ a.transpose(1, 2), aw @ theta], dim=2), top

    def _finish(self, mom: Tensor) -> Tensor:
        """Prediction from pair moments ``[B, 1+p, 1+p+n] -> [B, n]`` (intercept eliminated, see module notes)."""
        p = mom.shape[1] - 1
        s0 = mom[:, 0, 0][:, None]
        mean_a = mom[:, 0, 1 : 1 + p] / s0
        mean_t = mom[:, 0, 1 + p :] / s0
        cov = mom[:, 1:, 1 : 1 + p] / s0[:, :, None] - mean_a[:, :, None] * mean_a[:, None, :]
        cross = mom[:, 1:, 1 + p :] / s0[:, :, None] - mean_a[:, :, None] * mean_t[:, None, :]
        cov = 0.5 * (cov + cov.transpose(1, 2))
        second = mom[:, 1:, 1 : 1 + p].diagonal(dim1=1, dim2=2) / s0
        cov, cross = _drop_rounding_noise(cov, cross, second)
        coef = solve_normal_equations(cov, cross, what="LWR local fit").solution
        return mean_t - (mean_a[:, None, :] @ coef)[:, 0]

    def _predict_pairs(self, q: Tensor, u: Tensor) -> Tensor:
        """Dense pair path: every stored sample for every query, in blocks of queries and samples."""
        n = self.theta_.shape[1]
        p = _regressor_count(q.shape[1], self._degree)
        cols = min(u.shape[0], max(1, _PAIR_ELEMENTS // (2 + 2 * p + n)))
        rows = max(1, _PAIR_ELEMENTS // cols)
        blocks = [(s, min(s + cols, u.shape[0])) for s in range(0, u.shape[0], cols)]
        ut = u.t().contiguous()
        out = []
        for i in range(0, q.shape[0], rows):
            qb = q[i : i + rows]
            top = None
            if len(blocks) > 1:
                top = torch.stack(
                    [(-0.5 * (ut[None, :, s:e] - qb[:, :, None]).square().sum(1)).amax(dim=1) for s, e in blocks]
                ).amax(dim=0)
            mom = None
            for s, e in blocks:
                part, top = self._pair_moments(qb, ut[None, :, s:e], self.theta_[s:e], None, top)
                mom = part if mom is None else mom + part
            out.append(self._finish_far(qb, mom, top, u))
        return torch.cat(out)

    def _finish_far(self, q: Tensor, mom: Tensor, top: Tensor, u: Tensor) -> Tensor:
        """``_finish``, with queries so far from the data that their log-weights overflow given the nearest θ."""
        far = ~torch.isfinite(top)
        if not bool(far.any()):
            return self._finish(mom)
        out = torch.empty(q.shape[0], self.theta_.shape[1], dtype=mom.dtype, device=mom.device)
        near = (~far).nonzero().squeeze(1)
        if near.numel():
            out[near] = self._finish(mom[near])
        out[far] = self.theta_[self._nearest_sample(q[far], _log_weight_factor(u))]
        return out

    # ------------------------------------------------------------------ neighbour lists (CPU)
    def _neighbour_tree(self, u: Tensor) -> cKDTree:
        """The k-d tree on the scaled samples, built once per stored data (rebuilt after a load or ``.to``).

        The samples are first put in the order of a tree on them (``_packed``: ``[1, u, θ]`` rows in that order),
        and the tree used is built on that copy, so the neighbours of a query are mostly adjacent rows and
        gathering them reads memory nearly in sequence. Exact duplicates of an input are stored once, with
        their mean θ and their multiplicity (``_packed_counts``, None when all inputs are distinct): every
        moment of the fit is linear in θ and equal across a group, so the fit is the same, and a query's
        neighbour list holds distinct inputs only (O(N log N) on duplicate-heavy data instead of O(N²)).
        """
        key = (self.x_.data_ptr(), self.x_._version, self.bandwidth_.data_ptr(), self.bandwidth_._version,
               tuple(self.x_.shape), self.x_.dtype)
        if self._tree is None or self._tree_key != key:
            self._tree = None  # free the old one before building
            u, theta, counts = u.detach(), self.theta_, None
            merged = _merge_duplicates(u, theta)
            if merged is not None:
                u, theta, counts = merged
            u64 = u.to(torch.float64).numpy()
            order = torch.from_numpy(cKDTree(u64).indices.astype(np.int64))
            self._packed = torch.cat([torch.ones_like(u[:, :1]), u, theta], dim=1)[order].contiguous()
            self._packed_counts = None if counts is None else counts[order].contiguous()
            self._tree = cKDTree(self._packed[:, 1 : 1 + u.shape[1]].to(torch.float64).numpy())
            self._tree_key = key
        return self._tree

    def _radius(self, tree: cKDTree, qn: np.ndarray) -> np.ndarray:
        """Per-query neighbour radius in σ units (see the module notes), widened by ``_RADIUS_SLACK``."""
        if self._cutoff > 0:
            r = np.full(qn.shape[0], math.sqrt(-2.0 * math.log(self._cutoff)))
        else:
            dmin, _ = tree.query(qn, k=1, workers=_workers())
            # The tail bound counts samples, duplicates included, not the tree's distinct points.
            r = np.sqrt(np.square(dmin) + 2.0 * math.log(self.x_.shape[0] / _TAIL))
        return r * (1.0 + _RADIUS_SLACK)

    def _use_tree(self, q: Tensor, u: Tensor) -> bool:
        if self._search == "dense":
            return False
        if q.device.type != "cpu":
            if self._search == "tree":
                raise ValueError(
                    f"LWR: search='tree' runs on the CPU, but the model is on {q.device}; use search='auto' or "
                    "'dense' there (the dense path stays on the device)"
                )
            return False
        if self._search == "tree":
            return True
        if u.shape[0] < _TREE_MIN_SAMPLES:
            return False
        tree = self._neighbour_tree(u)
        probe = q[torch.linspace(0, q.shape[0] - 1, min(_TREE_PROBES, q.shape[0])).long()]
        qn = probe.detach().to(torch.float64).numpy()
        if not np.isfinite(qn).all():
            return False
        counts = tree.query_ball_point(qn, self._radius(tree, qn), return_length=True, workers=_workers())
        return float(np.mean(counts)) <= _TREE_FRACTION[self._degree] * u.shape[0]

    def _predict_tree(self, q: Tensor, u: Tensor) -> Tensor:
        """Neighbour-list path: per query the samples inside its radius, fitted in padded blocks."""
        tree = self._neighbour_tree(u)
        qn = q.detach().to(torch.float64).numpy()
        finite = np.isfinite(qn).all(axis=1) & (np.abs(qn).max(axis=1, initial=0.0) < 1e150)
        out = torch.empty(q.shape[0], self.theta_.shape[1], dtype=q.dtype)
        if not finite.all():
            # Far beyond the data (the distances overflow): the limit is the nearest sample alone.
            far = torch.from_numpy(~finite)
            out[far] = self.theta_[self._nearest_sample(q[far], _log_weight_factor(u))]
        rows_left = np.flatnonzero(finite)
        radius = self._radius(tree, qn[rows_left]) if rows_left.size else np.zeros(0)
        chunk = 64
        start = 0
        while start < rows_left.size:
            rows = rows_left[start : start + chunk]
            lists = tree.query_ball_point(
                qn[rows], radius[start : start + chunk], return_sorted=False, workers=_workers()
            )
            counts = np.fromiter((len(x) for x in lists), dtype=np.int64, count=len(lists))
            empty = np.flatnonzero(counts == 0)
            if empty.size:
                # Nothing above the cutoff: the nearest sample(s) (exact ties kept) stand in, as in the dense path.
                k = min(_TIES, tree.n)
                dist, idx = tree.query(qn[rows[empty]], k=k, workers=_workers())
                dist, idx = dist.reshape(empty.size, k), idx.reshape(empty.size, k)
                for e, dd, ii in zip(empty, dist, idx):
                    lists[e] = ii[dd == dd[0]].tolist()
                    counts[e] = len(lists[e])
            flat = np.fromiter(itertools.chain.from_iterable(lists), dtype=np.int64, count=int(counts.sum()))
            self._fit_lists(q, rows, counts, flat, out)
            start += rows.size
            # The next chunk holds about _PAIR_ELEMENTS pairs at this chunk's mean count.
            chunk = int(min(4096, max(8, _PAIR_ELEMENTS // max(1.0, float(counts.mean())))))
        return out

    def _fit_lists(self, q: Tensor, rows: np.ndarray, counts: np.ndarray, flat: np.ndarray,
                   out: Tensor) -> None:
        """Fit the queries ``rows`` from their concatenated neighbour lists, in padded blocks sorted by length."""
        offsets = np.concatenate([[0], np.cumsum(counts)[:-1]])
        order = np.argsort(counts, kind="stable")
        sorted_counts = counts[order]
        i = 0
        while i < order.size:
            # The block grows while its padded size (rows x longest list, the last row's) stays in _PAIR_ELEMENTS.
            j = i + max(1, int(np.searchsorted(sorted_counts[i:] * np.arange(1, order.size - i + 1),
                                               _PAIR_ELEMENTS, side="right")))
            block = order[i:j]
            width = int(sorted_counts[j - 1])
            slots = np.arange(width)
            valid = slots[None, :] < counts[block][:, None]
            index = flat[np.where(valid, offsets[block][:, None] + slots[None, :], 0)]
            rows_b = torch.from_numpy(rows[block])
            flat_index = torch.from_numpy(index).view(-1)
            gathered = self._packed.index_select(0, flat_index).view(block.size, width, -1)
            counts_b = None
            if self._packed_counts is not None:
                counts_b = self._packed_counts.index_select(0, flat_index).view(block.size, width)
            out[rows_b] = self._finish(self._list_moments(q[rows_b], gathered, torch.from_numpy(valid), counts_b))
            i = j

    def _list_moments(self, q: Tensor, g: Tensor, valid: Tensor, counts: Tensor | None = None) -> Tensor:
        """``_pair_moments`` for gathered rows ``g = [1, u, θ]`` of the neighbours ``[B, K, 1+m+n]`` (overwritten).

        The rows stay in ``[B, K, ·]`` layout: ``u`` becomes ``d = u − q`` in place, so ``g`` is already
        ``[a, θ]`` for the affine fit, and the moments are one batched product ``(ω a)ᵀ [a, θ]``. ``counts``
        ``[B, K]`` are the multiplicities of merged duplicates (None: one sample per row).
        """
        m = q.shape[1]
        g[..., 1 : 1 + m] -= q[:, None, :]
        d = g[..., 1 : 1 + m]
        sq = d[..., 0] * d[..., 0]
        for j in range(1, m):
            sq.addcmul_(d[..., j], d[..., j])
        logits = sq.mul_(-0.5).masked_fill_(~valid, -math.inf)
        top = logits.amax(dim=1, keepdim=True)
        log_cut = math.log(self._cutoff) if self._cutoff > 0 else -math.inf
        keep = ((logits > log_cut) | (logits == top)) & valid
        # Out of place from here: the weights' exp output is needed for the gradient with respect to the queries.
        w = (logits - top).exp() if self.weighted else torch.ones_like(logits)
        w = torch.where(keep, w, torch.zeros_like(w))
        if counts is not None:
            w = w * counts
        if self._degree == 2:
            i, j = torch.triu_indices(m, m)
            g = torch.cat([g[..., : 1 + m], d[..., i] * d[..., j], g[..., 1 + m :]], dim=-1)
        p = _regressor_count(m, self._degree)
        return (g[..., : 1 + p] * w[..., None]).transpose(1, 2) @ g

    # ------------------------------------------------------------------ shared
    def _nearest_sample(self, q: Tensor, right: Tensor) -> Tensor:
        """Index of the nearest stored sample for queries whose squared distances overflow ``[B, m] -> [B]``."""
        u = right[:, : q.shape[1]]
        # ‖q − u‖² = ‖q‖² + (‖u‖² − 2 q·u): the first term is common, and the rest divided by the query's
        # magnitude stays finite and keeps its order.
        scale = q.abs().amax(dim=1, keepdim=True)
        best = index = None
        for s, e in _sample_blocks(u.shape[0]):
            score = u[s:e].square().sum(-1) / scale - 2.0 * (q / scale) @ u[s:e].t()
            value, block_index = score.min(dim=1)
            if best is None:
                best, index = value, block_index
            else:
                better = value < best
                best, index = torch.where(better, value, best), torch.where(better, block_index + s, index)
        return index

    def _anchors(self) -> Tensor:
        return self.x_

    def _nearest_anchor_distance(self, x: Tensor, *, training: bool = False) -> Tensor:
        if x.device.type != "cpu" or x.shape[0] * self.x_.shape[0] <= _KDTREE_PAIRS:
            return super()._nearest_anchor_distance(x, training=training)
        samples = self.x_.detach().numpy()
        groups = _distinct_rows(samples)
        if groups is None:
            k = 2 if training and self.x_.shape[0] > 1 else 1
            dist, _ = cKDTree(samples).query(x.detach().numpy(), k=k, workers=_workers())
            return torch.from_numpy(dist[:, -1] if k == 2 else dist).to(x.dtype)
        # The tree holds each distinct input once: a k-d tree scans a leaf of identical points in full, so
        # duplicate-heavy data would cost O(N²). A duplicated training input's spacing is zero. (training:
        # x is the stored x_ itself.)
        first, inverse, counts = groups
        anchors = samples[first]
        tree = cKDTree(anchors)
        if not training:
            dist, _ = tree.query(x.detach().numpy(), k=1, workers=_workers())
            return torch.from_numpy(dist).to(x.dtype)
        if anchors.shape[0] == 1:
            return x.new_zeros(x.shape[0])
        dist, _ = tree.query(anchors, k=2, workers=_workers())
        spacing = np.where(counts > 1, 0.0, dist[:, 1])
        return torch.from_numpy(spacing[inverse]).to(x.dtype)

    # ------------------------------------------------------------------ helpers
    def _scaled_samples(self) -> tuple[Tensor, Tensor]:
        """Stored inputs centred on their mean and divided by σ ``[N, m]``, and that mean ``[m]``."""
        centre = self.x_.mean(dim=0)
        return (self.x_ - centre) / self.bandwidth_, centre

    def _chunks(self, x: Tensor, u: Tensor) -> Iterable[Tensor]:
        """Log-weights ``−½ ‖(x_k − x_q)/σ‖²`` for blocks of queries and samples (u: ``_scaled_samples``)."""
        q = (x - self.x_.mean(dim=0)) / self.bandwidth_
        right = _log_weight_factor(u)
        rows = _query_rows(u.shape[0])
        for start in range(0, q.shape[0], rows):
            left = _log_weight_factor(q[start : start + rows], query=True)
            for s, e in _sample_blocks(u.shape[0]):
                yield left @ right[s:e].t()


def _distinct_rows(v: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """Groups of equal rows of ``v [N, m]``: ``(first [D], inverse [N], counts [D])``, or None if all differ.

    ``first`` indexes one row of each group, ``inverse`` maps every row to its group. One lexicographic sort,
    O(N log N) (``torch.unique(dim=0)`` costs several times as much).
    """
    if v.shape[0] < 2:
        return None
    order = np.lexsort(v.T[::-1])
    ordered = v[order]
    new = np.empty(v.shape[0], dtype=bool)
    new[0] = True
    np.any(ordered[1:] != ordered[:-1], axis=1, out=new[1:])
    if new.all():
        return None
    group = np.cumsum(new) - 1
    inverse = np.empty(v.shape[0], dtype=np.int64)
    inverse[order] = group
    return order[new], inverse, np.bincount(group)


def _merge_duplicates(u: Tensor, theta: Tensor) -> tuple[Tensor, Tensor, Tensor] | None:
    """Distinct rows of ``u [N, m]``, the mean ``theta`` of each and its multiplicity, or None if all differ.

    Returns:
        ``(u [D, m], theta [D, n], counts [D])`` in the dtype of ``u``, or None when ``D = N``.
    """
    groups = _distinct_rows(u.numpy())
    if groups is None:
        return None
    first, inverse, counts = (torch.from_numpy(a) for a in groups)
    counts = counts.to(u.dtype)
    mean = theta.new_zeros(first.shape[0], theta.shape[1]).index_add_(0, inverse, theta) / counts[:, None]
    return u[first], mean, counts


def _drop_rounding_noise(cov: Tensor, cross: Tensor, second: Tensor) -> tuple[Tensor, Tensor]:
    """Zero the rows and columns of regressors whose weighted variance is rounding noise.

    The covariance ``E[a aᵀ] − ā āᵀ`` is a difference of moments: where the kept samples do not vary along a
    regressor (one sample, or exact duplicates), what remains is rounding of the size ``eps·E[a_j²]``, and the
    relative rank test of ``solve_normal_equations`` would take it for data. Zeroed, the direction is
    absent, and the minimum-norm solution gives it no coefficient.

    Args:
        cov: Weighted covariances. Shape ``[B, p, p]``.
        cross: Weighted cross-covariances with θ. Shape ``[B, p, n]``.
        second: The regressors' weighted second moments ``E[a_j²]``. Shape ``[B, p]``.
    """
    noise = cov.diagonal(dim1=1, dim2=2) <= 1e3 * torch.finfo(cov.dtype).eps * second.abs()
    if not bool(noise.any()):
        return cov, cross
    keep = (~noise).to(cov.dtype)
    return cov * keep[:, :, None] * keep[:, None, :], cross * keep[:, :, None]


def _regressor_count(m: int, degree: int) -> int:
    """Width p of ``φ(d)``: m, plus the m(m+1)/2 products of the upper triangle for degree 2."""
    return m + (m * (m + 1) // 2 if degree == 2 else 0)


def _regressor_rows(d: Tensor, degree: int) -> Tensor:
    """``[1; φ(d)]`` as rows ``[B, m, K] -> [B, 1+p, K]``: ``d``, and for degree 2 ``d_i d_j``, ``i ≤ j``, row-major."""
    parts = [torch.ones_like(d[:, :1]), d]
    if degree == 2:
        parts += [d[:, i : i + 1] * d[:, i:] for i in range(d.shape[1])]
    return torch.cat(parts, dim=1)


def _sample_blocks(n: int) -> list[tuple[int, int]]:
    """``(start, end)`` of the blocks of stored samples (one block for the study's sizes)."""
    return [(s, min(s + _SAMPLE_BLOCK, n)) for s in range(0, n, _SAMPLE_BLOCK)]


def _query_rows(n: int) -> int:
    """Queries per block: ``_CHUNK_ELEMENTS`` weights for one block of samples, 4 times that for several.

    Large data sets take the larger blocks: the moment products are then wide enough to run near the
    matrix-product peak (3x faster than 32-query blocks, measured on 2e5 samples).
    """
    if n <= _SAMPLE_BLOCK:
        return max(1, _CHUNK_ELEMENTS // max(n, 1))
    return 4 * _CHUNK_ELEMENTS // _SAMPLE_BLOCK


def _log_weight_factor(v: Tensor, *, query: bool = False) -> Tensor:
    """One side of ``−½ ‖q − u‖² = [q, −½‖q‖², 1] · [u, 1, −½‖u‖²]``, so log-weights are one matrix product."""
    half = -0.5 * v.pow(2).sum(-1, keepdim=True)
    ones = torch.ones_like(half)
    return torch.cat([v, half, ones] if query else [v, ones, half], dim=-1)


def _workers() -> int:
    """Threads of the k-d tree queries: torch's intra-op setting (the queries are exact in any split)."""
    return torch.get_num_threads()
