"""LWR: locally weighted regression (Schaal, Atkeson and Vijayakumar), a lazy local model (study §5).

For a query ``x_q`` every stored sample gets the weight ``w_k = exp(−½ (x_k − x_q)ᵀ D (x_k − x_q))`` with
``D = diag(1/σ_j²)``; samples with ``w_k ≤ w_cut`` are dropped; an affine map is fitted on the rows
``[1; x_k − x_q]`` and the prediction is its constant term, the map's value at ``x_q``.

**Known issue** (study §5): the study's formula fits the kept samples by plain least squares; Schaal's LWR
weights the fit by ``w``. ``weighted=True`` (default) is Schaal's, ``weighted=False`` the study's.

Speed: no loop over queries. The weights of a chunk of queries are one ``[B, N]`` matrix and every
per-query normal equation is built from weighted moments of the stored samples (one matrix product of the
weights with ``[1, x, x xᵀ, θ, x θᵀ]``). The intercept is eliminated first, which leaves the weighted
covariance system ``C A = S`` of size m per query, solved for all queries in one ``solve_normal_equations``
call; the prediction is then ``θ̄_w + (x_q − x̄_w)ᵀ A``, algebraically the constant term of the fit on
``[1; x_k − x_q]``. Moments are taken in coordinates centred on the training mean and scaled by σ, which keeps
the covariance free of cancellation; predictions do not depend on that choice.

Fallbacks: a query whose weights all fall at or below the cutoff keeps its most heavily weighted
sample(s), so it is never left without data; a query whose kept samples do not determine the slope (fewer
than m + 1, or collinear) gets the minimum-norm slope, and with a single kept sample the prediction is that
sample's θ. Weights are normalized by each query's largest weight before the fit (a common factor does not
change a weighted least-squares solution), so queries far from the data give no 0/0.
"""

from __future__ import annotations

import math
from typing import Iterable, Sequence

import torch
from scipy.spatial import cKDTree
from torch import Tensor

from torchik._checks import check_bool, check_number
from torchik.linalg import solve_normal_equations
from torchik.models.base import LocalModel

__all__ = ["LWR"]

# Elements of the [queries, samples] weight block processed at once, and the most samples per block.
_CHUNK_ELEMENTS = 1 << 20
_SAMPLE_BLOCK = 1 << 14
# Above this many point-sample pairs, nearest-sample distances on the CPU come from a k-d tree (O(N log N))
# instead of blocked brute force (O(N²) for the training spacing).
_KDTREE_PAIRS = 1 << 26


class LWR(LocalModel):
    """Locally weighted regression: a weighted affine fit around every query (study §5, LWR).

    ``θ(x_q) = b_q`` where ``[b_q; A_q] = argmin Σ_{k: w_k > w_cut} ω_k ‖θ_k − b − A (x_k − x_q)‖²`` with
    ``w_k = exp(−½ Σ_j (x_kj − x_qj)² / σ_j²)`` and ``ω_k = w_k`` (``weighted=True``) or 1 (``weighted=False``).
    Fitting only stores the samples; all work happens at prediction.

    Args:
        bandwidth: σ, one scalar for all inputs or one per input (> 0, finite); None uses the per-input
            standard deviation of the training inputs (the study's ``D = diag(1/σ_j²)``).
        cutoff: Weight threshold ``w_cut`` in [0, 1); samples with ``w_k ≤ w_cut`` are dropped. Can be changed
            after fitting (``model.cutoff = ...``); see ``mean_weight`` and ``cutoff_grid``.
        weighted: Weight the local fit by ``w`` (Schaal) or not (the study's plain least squares).
        seed: Unused by the algorithm (it is deterministic); kept for the common interface.
        domain_factor: See ``LocalModel``.

    Attributes:
        x_: Stored training inputs. Shape ``[N, m]``.
        theta_: Stored training outputs. Shape ``[N, n]``.
        bandwidth_: σ per input. Shape ``[m]``.

    Shape:
        ``forward``: ``[..., m] -> [..., n]``.

    Example:
        >>> x = torch.rand(300, 2, dtype=torch.float64)
        >>> theta = torch.stack([x.sum(-1), x[:, 0] * x[:, 1]], dim=-1)
        >>> model = LWR(bandwidth=0.1).fit(x, theta)
        >>> model(x[:5]).shape
        torch.Size([5, 2])
    """

    _anchors_are_samples = True

    def __init__(
        self,
        *,
        bandwidth: float | Sequence[float] | None = None,
        cutoff: float = 0.0,
        weighted: bool = True,
        seed: int | None = None,
        domain_factor: float = 1.5,
    ) -> None:
        super().__init__(seed=seed, domain_factor=domain_factor)
        self.bandwidth = self._check_bandwidth(bandwidth)
        self.cutoff = cutoff
        self.weighted = check_bool("LWR", "weighted", weighted)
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
        # The cutoff and the weighting decide the predictions, so a saved model carries them.
        return {"cutoff": self._cutoff, "weighted": self.weighted}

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
        self.bandwidth_ = sigma
        self.x_ = x.clone()
        self.theta_ = theta.clone()
        return True

    def _predict(self, x: Tensor) -> Tensor:
        m, n = x.shape[1], self.theta_.shape[1]
        u, centre = self._scaled_samples()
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
        q = (x - centre) / self.bandwidth_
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
        total = None
        for s, e in blocks:
            logits = left @ right[s:e].t()
            if relative:
                keep = (logits > log_cut) | (logits == top)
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
        k = 2 if training and self.x_.shape[0] > 1 else 1
        dist, _ = cKDTree(self.x_.detach().numpy()).query(x.detach().numpy(), k=k)
        return torch.from_numpy(dist[:, -1] if k == 2 else dist).to(x.dtype)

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
