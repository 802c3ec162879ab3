"""Batch K-means (Lloyd's algorithm), the quantizer behind the RBF network and the local model network.

The study (§4) initializes the Q prototypes with Q random data points, assigns every sample to its nearest
prototype (its Voronoi cell), moves each prototype to the mean of its cell and stops when the relative
change of the quantization error ``|D(k+1) − D(k)| / D(k+1)`` falls below ``tol`` or after ``max_iter``
iterations; it also stops as soon as no sample changes cell (a fixed point, where every further iteration
would change nothing). One iteration here is one prototype update followed by the re-assignment, so that after every
iteration ``prototypes``, the cell labels and ``distortion_`` describe the same state.

An empty cell is re-seeded on the sample that is farthest from its own prototype (several empty cells take
the farthest samples in turn); the distortion still never increases, since re-seeding only adds candidates.

Large float64 runs on the CPU (N Q above 2²² scores) assign through
:mod:`torchik.quantizers._kmeans_kernels` when numba is installed (``pip install torchik[fast]``): per-sample
distance bounds over groups of centres skip most scores after the first iterations and give the same winners
as a full scan (N = 200,000, Q = 1000: 2-3x faster than scikit-learn's Lloyd, see ``scripts/bench_scale.py``).
``TORCHIK_NUMBA=0`` switches it off; then, as on other devices and dtypes, every score is computed.
"""

from __future__ import annotations

import math
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import torch
from torch import Tensor, nn

from torchik._checks import check_data, check_device, check_int, check_number, check_seed
from torchik._state import adopt_saved_buffers, allow_legacy_state
from torchik.exceptions import NotFittedError

__all__ = ["KMeans", "nearest", "squared_distances"]

# Elements of one block of the [N, Q] score matrix (32 MB in float64), for queries.
_BLOCK_ELEMENTS = 1 << 22
# Elements of one block of training scores when the samples are split over threads: below ATen's parallel
# grain (32768), so the product and the arg-min of a block run on the calling thread with no team to
# synchronize, and small enough (256 KiB) that the scores the product writes are still in cache when the
# arg-min reads them. Per-op threading on 32 MB blocks made a Lloyd pass several times slower at Q = 1000.
_THREAD_BLOCK_ELEMENTS = 1 << 15


def squared_distances(x: Tensor, c: Tensor) -> Tensor:
    """Squared Euclidean distances ``‖x_k − c_i‖²`` through one matrix product.

    Args:
        x: Points. Shape ``[N, d]``.
        c: Prototypes. Shape ``[Q, d]``.

    Returns:
        Non-negative squared distances. Shape ``[N, Q]``.
    """
    d2 = torch.addmm(c.pow(2).sum(-1), x, c.t(), alpha=-2.0)
    d2 += x.pow(2).sum(-1, keepdim=True)
    return d2.clamp_min_(0.0)


def nearest(x: Tensor, c: Tensor) -> tuple[Tensor, Tensor]:
    """Nearest prototype of every point and the squared distance to it.

    ``‖x‖²`` is the same for every prototype, so the arg-min runs on ``‖c‖² − 2 x·c`` and ``‖x‖²`` is added
    to the N minima only, which saves two passes over the ``[N, Q]`` matrix.

    Args:
        x: Points. Shape ``[N, d]``.
        c: Prototypes. Shape ``[Q, d]``.

    Returns:
        Squared distances ``[N]`` and winner indices ``[N]`` (long).
    """
    score, index = torch.addmm(c.pow(2).sum(-1), x, c.t(), alpha=-2.0).min(-1)
    return score.add_(x.pow(2).sum(-1)).clamp_min_(0.0), index


def _unit_scale(largest: float, dtype: torch.dtype, d: int) -> tuple[float, float, float] | None:
    """Exact powers of two ``(down, up1, up2)``, ``down = 1 / (up1 up2)``, that map ``largest`` into [0.5, 1).

    None when values up to ``largest`` in magnitude keep every squared distance and score of ``d``-dimensional
    points finite in ``dtype`` (each is at most 4 d largest², so below √(max / 8d): about 2.7e153 in float64 and
    3.8e18 in float32 for d = 3), which leaves ordinary data untouched. A power-of-two scale is exact, so the
    winners, and the means scaled back, equal an overflow-free computation's.
    """
    if not largest > math.sqrt(torch.finfo(dtype).max / (8 * max(1, d))):
        return None
    exp = math.frexp(largest)[1]
    return math.ldexp(1.0, -exp), math.ldexp(1.0, exp // 2), math.ldexp(1.0, exp - exp // 2)


class _Samples:
    """The fixed training samples of a K-means run, in the forms one Lloyd iteration needs.

    ``aug = [x | 1]`` gives the cell sums and counts in one ``index_add_`` and, against ``[−2c | ‖c‖²]``,
    the scores ``‖c‖² − 2 x·c`` in one matrix product (no broadcast bias to copy). ``‖x‖²`` is the same for
    every prototype, so the per-sample minimum score plus ``‖x‖²`` is the squared distance, and the mean
    score plus the mean ``‖x‖²`` is the distortion: squared distances are only formed when needed. The
    scores are formed for blocks of samples (one block at the study's sizes), so memory stays O(N + Q d)
    above the data, and the work buffers are allocated once per run: at the study's sizes allocation is a
    visible share of an iteration.
    Larger float64 runs on the CPU take the compiled bounded assignment when numba is there; otherwise
    larger runs on several CPU threads score one slice of samples per thread in blocks small enough to stay
    in that core's cache.
    """

    def __init__(self, x: Tensor, n_clusters: int) -> None:
        # Data so large that squares overflow are scored in exactly scaled units (prototypes stay in x's units).
        self.scale = _unit_scale(float(x.abs().max()), x.dtype, x.shape[1]) if x.numel() else None
        if self.scale is not None:
            x = x * self.scale[0]
        self.x = x
        self.d = x.shape[1]
        self.aug = torch.cat([x, torch.ones_like(x[:, :1])], dim=1)
        self.sq = x.pow(2).sum(-1)
        self.sq_mean = float(self.sq.mean())
        n = x.shape[0]
        self.rows = min(n, max(1, _BLOCK_ELEMENTS // n_clusters))
        self._c_aug = x.new_empty(n_clusters, self.d + 1)
        self.sums = x.new_empty(n_clusters, self.d + 1)
        # Large float64 runs on the CPU take the compiled bounded assignment when numba is there; it gives
        # the same winners as a full scan and skips most of the scores after the first iterations.
        self._grouped = None
        if n > self.rows and x.device.type == "cpu" and x.dtype == torch.float64:
            from torchik.quantizers import _kmeans_kernels  # imports numba: only when a large run needs it

            if _kmeans_kernels.ENABLED:
                self._grouped = _kmeans_kernels.GroupedAssignment(
                    np.ascontiguousarray(x.numpy()), n_clusters, self.sq.numpy()
                )
        # Otherwise large runs on the CPU split the samples into one slice per intra-op thread, each scored in
        # cache-sized blocks (as scikit-learn's Lloyd does with its OpenMP chunks); the ops release the GIL.
        threads = torch.get_num_threads() if x.device.type == "cpu" else 1
        if self._grouped is not None:
            self.threads, self._slices = 1, []
        elif n > self.rows and threads > 1:
            self.threads = threads
            self.rows = max(1, _THREAD_BLOCK_ELEMENTS // n_clusters)
            bounds = [n * t // threads for t in range(threads + 1)]
            self._slices = [(lo, hi, x.new_empty(self.rows, n_clusters)) for lo, hi in zip(bounds, bounds[1:])]
        else:
            self.threads = 1
            self._slices = [(0, n, x.new_empty(self.rows, n_clusters))]

    def nearest(self, c: Tensor) -> tuple[Tensor, Tensor]:
        """Per-sample minimum score ``min_i ‖c_i‖² − 2 x·c_i`` ``[N]`` and the winners ``[N]`` (c in x's units)."""
        if self.scale is not None:
            c = c * self.scale[0]
        if self._grouped is not None:
            score, index = self._grouped(c.numpy())
            return torch.from_numpy(score), torch.from_numpy(index)
        torch.mul(c, -2.0, out=self._c_aug[:, : self.d])
        torch.sum(c * c, dim=-1, keepdim=True, out=self._c_aug[:, self.d :])
        n = self.aug.shape[0]
        if self.rows == n:
            scores = self._slices[0][2]
            torch.mm(self.aug, self._c_aug.t(), out=scores)
            return scores.min(-1)
        score = self.x.new_empty(n)
        index = torch.empty(n, dtype=torch.long, device=self.x.device)

        if self.x.device.type == "cpu":
            # The blocked products on the CPU go through NumPy's BLAS (OpenBLAS): for these skinny products
            # (a few columns, cache-sized blocks) torch's MKL ran 4-5x slower on AMD CPUs of this machine kind
            # (0.67 s against 0.15 s per Lloyd pass, N = 200,000, Q = 1000). The arrays are views, no copies.
            aug, c_t = self.aug.numpy(), np.ascontiguousarray(self._c_aug.t().numpy())
            score_np, index_np = score.numpy(), index.numpy()

            def run(part: tuple[int, int, Tensor]) -> None:
                lo, hi, scores = part
                buf = scores.numpy()
                for s in range(lo, hi, self.rows):
                    e = min(s + self.rows, hi)
                    block = buf[: e - s]
                    np.matmul(aug[s:e], c_t, out=block)
                    idx = block.argmin(axis=1)
                    index_np[s:e] = idx
                    score_np[s:e] = block[np.arange(e - s), idx]
        else:
            def run(part: tuple[int, int, Tensor]) -> None:
                lo, hi, scores = part
                for s in range(lo, hi, self.rows):
                    e = min(s + self.rows, hi)
                    block = scores[: e - s]
                    torch.mm(self.aug[s:e], self._c_aug.t(), out=block)
                    torch.min(block, -1, out=(score[s:e], index[s:e]))

        if self.threads == 1:
            run(self._slices[0])
        else:
            with ThreadPoolExecutor(self.threads) as pool:
                for done in [pool.submit(run, part) for part in self._slices]:
                    done.result()
        return score, index

    def distortion(self, score: Tensor) -> float:
        value = float(score.mean()) + self.sq_mean
        if self.scale is not None:  # back to x's units (inf where the true value is beyond the dtype's range)
            value = value * self.scale[1] * self.scale[1] * self.scale[2] * self.scale[2]
        return value

    def unscaled(self, c: Tensor) -> Tensor:
        """Prototypes computed from the stored (possibly scaled) samples, in x's units."""
        return c if self.scale is None else c * self.scale[1] * self.scale[2]

    def squared_distances(self, score: Tensor) -> Tensor:
        return (score + self.sq).clamp_min_(0.0)


def _lloyd_step(
    samples: _Samples, prototypes: Tensor, score: Tensor, labels: Tensor, distortion: float, tol: float
) -> tuple[Tensor, Tensor, Tensor, float, bool]:
    """One Lloyd iteration on plain tensors: cell means (empty cells re-seeded), re-assignment, test."""
    d = samples.d
    sums = samples.sums.zero_().index_add_(0, labels, samples.aug)
    counts = sums[:, d:]
    new = sums[:, :d] / counts.clamp_min(1.0)
    empty = counts[:, 0] == 0
    if bool(empty.any()):
        # N >= Q, so there are always enough samples to re-seed every empty cell.
        cells = empty.nonzero().squeeze(1)
        new[cells] = samples.x[samples.squared_distances(score).topk(cells.numel()).indices]
    new = samples.unscaled(new)
    new_score, new_labels = samples.nearest(new)
    current = samples.distortion(new_score)
    if bool(torch.equal(labels, new_labels)):
        return new, new_score, new_labels, current, True  # a fixed point: nothing would change any more
    change = abs(distortion - current)
    return new, new_score, new_labels, current, change == 0.0 or change < tol * current


class KMeans(nn.Module):
    """Batch K-means quantizer (Lloyd's algorithm, study §4).

    Args:
        n_clusters: Number of prototypes Q.
        max_iter: Most iterations ``fit`` runs.
        tol: Relative tolerance ε on the change of the quantization error.
        seed: Seed of the quantizer's own ``torch.Generator`` (initial prototypes). None draws a fresh seed.

    Attributes:
        prototypes: The prototypes (a buffer). Shape ``[Q, d]``.
        distortion_: Quantization error D of the current prototypes: mean squared distance of the training
            samples to their nearest prototype (a scalar buffer).
        n_iter_: Iterations run since ``start`` (a scalar buffer).

    Example:
        >>> x = torch.cat([torch.randn(50, 2) - 5, torch.randn(50, 2) + 5])
        >>> km = KMeans(2, seed=0).fit(x)
        >>> km.prototypes.shape
        torch.Size([2, 2])
    """

    def __init__(self, n_clusters: int, *, max_iter: int = 100, tol: float = 1e-4, seed: int | None = None) -> None:
        super().__init__()
        self.n_clusters = check_int("KMeans", "n_clusters", n_clusters)
        self.max_iter = check_int("KMeans", "max_iter", max_iter)
        self.tol = check_number("KMeans", "tol", tol, positive=False)
        self.seed = check_seed("KMeans", "seed", seed)
        self.register_buffer("prototypes", torch.empty(0))
        self.register_buffer("distortion_", torch.empty(0))
        self.register_buffer("n_iter_", torch.zeros((), dtype=torch.long))
        self._labels: Tensor | None = None
        self._score: Tensor | None = None
        self._samples: _Samples | None = None

    @property
    def is_fitted(self) -> bool:
        return self.prototypes.ndim == 2

    @property
    def labels_(self) -> Tensor:
        """Cell of every training sample after the last iteration (training-time state). Shape ``[N]``."""
        if self._labels is None:
            raise NotFittedError("KMeans: call start(x) or fit(x) before reading labels_")
        return self._labels

    def fit(self, x: Tensor) -> "KMeans":
        """Run ``start`` and then ``step`` until convergence or ``max_iter``.

        Args:
            x: Training samples. Shape ``[N, d]``.

        Returns:
            self, fitted.
        """
        self.start(x)
        # The loop runs on local tensors and writes the buffers once: per-iteration module attribute
        # traffic is a noticeable share of an iteration at the study's sizes.
        prototypes, score, labels = self.prototypes, self._score, self._labels
        distortion, n_iter = float(self.distortion_), 0
        with torch.no_grad():
            while n_iter < self.max_iter:
                prototypes, score, labels, distortion, done = _lloyd_step(
                    self._samples, prototypes, score, labels, distortion, self.tol
                )
                n_iter += 1
                if done:
                    break
        self.prototypes, self._score, self._labels = prototypes, score, labels
        self.distortion_ = torch.tensor(distortion, dtype=x.dtype, device=x.device)
        self.n_iter_ = torch.tensor(n_iter, device=x.device)
        return self

    def start(self, x: Tensor, *, generator: torch.Generator | None = None) -> "KMeans":
        """Initialize the prototypes with Q distinct random samples and assign the samples to them.

        Args:
            x: Training samples. Shape ``[N, d]``.
            generator: Generator to draw the samples with (a model passes its own); None uses a new
                generator seeded with ``seed``.

        Returns:
            self, ready for ``step``.

        Raises:
            TypeError: If x is not a float32/float64 tensor.
            ValueError: If x is not a finite ``[N, d]`` tensor (d >= 1) with N >= n_clusters.
        """
        x = check_data("KMeans", "x", x).detach()
        if x.shape[0] < self.n_clusters:
            raise ValueError(f"KMeans: n_samples={x.shape[0]} should be >= n_clusters={self.n_clusters}")
        if generator is None:
            generator = torch.Generator(device=x.device)
            if self.seed is None:
                generator.seed()
            else:
                generator.manual_seed(self.seed)
        index = torch.randperm(x.shape[0], generator=generator, device=x.device)[: self.n_clusters]
        self.prototypes = x[index].clone()
        self.n_iter_ = torch.zeros((), dtype=torch.long, device=x.device)
        self._samples = _Samples(x, self.n_clusters)  # training-time state, like the labels
        self._score, self._labels = self._samples.nearest(self.prototypes)
        self.distortion_ = torch.tensor(self._samples.distortion(self._score), dtype=x.dtype, device=x.device)
        return self

    def step(self, x: Tensor) -> bool:
        """One Lloyd iteration: prototypes ← cell means (empty cells re-seeded), then re-assignment.

        Args:
            x: The training samples given to ``start``. Shape ``[N, d]``.

        Returns:
            True when converged: no sample changed cell, or ``|D(k+1) − D(k)| / D(k+1) < tol``.

        Raises:
            NotFittedError: If ``start`` was not called first.
            ValueError: If x does not have the shape given to ``start``.
        """
        if self._labels is None or self._score is None:
            raise NotFittedError("KMeans: call start(x) (or fit) before step()")
        # x was checked by start(); only its shape is re-checked here, since a model calls this every step.
        expected = (self._labels.shape[0], self.prototypes.shape[1])
        if not isinstance(x, Tensor) or tuple(x.shape) != expected:
            raise ValueError(
                f"KMeans.step: expected the samples given to start(), of shape {expected}, "
                f"got {tuple(getattr(x, 'shape', ()))}"
            )
        with torch.no_grad():
            prototypes, score, labels, distortion, done = _lloyd_step(
                self._samples, self.prototypes, self._score, self._labels, float(self.distortion_), self.tol
            )
        self.prototypes, self._score, self._labels = prototypes, score, labels
        self.distortion_ = torch.tensor(distortion, dtype=x.dtype, device=x.device)
        self.n_iter_ += 1
        return done

    def winner(self, x: Tensor) -> Tensor:
        """Index of the nearest prototype.

        Args:
            x: Points. Shape ``[..., d]``.

        Returns:
            Winner indices (long). Shape ``[...]``.
        """
        flat = self._check_query(x)
        return _blocked_nearest(flat, self.prototypes)[1].reshape(x.shape[:-1])

    def distortion(self, x: Tensor) -> Tensor:
        """Mean squared distance of ``x`` to the nearest prototype (the quantization error D on any data).

        Args:
            x: Points. Shape ``[..., d]``.

        Returns:
            Scalar tensor (NaN for no points).
        """
        flat = self._check_query(x)
        return _blocked_nearest(flat, self.prototypes)[0].mean()

    # ------------------------------------------------------------------ helpers
    def _check_query(self, x: Tensor) -> Tensor:
        if not self.is_fitted:
            raise NotFittedError("KMeans is not fitted yet: call fit(x) first")
        d = self.prototypes.shape[1]
        check_data("KMeans", "x", x, ndim=None, width=d)
        check_device("KMeans", "x", x, self.prototypes)
        return x.reshape(-1, d).to(self.prototypes.dtype)

    def get_extra_state(self) -> dict:
        # The number of prototypes a loaded state brings is adopted with them.
        return {"n_clusters": self.n_clusters}

    def set_extra_state(self, state: dict) -> None:
        self.n_clusters = check_int("KMeans", "n_clusters", state["n_clusters"])

    def _load_from_state_dict(self, state_dict, prefix, local_metadata, strict, missing_keys, unexpected_keys, error_msgs):
        adopt_saved_buffers(self, state_dict, prefix)
        super()._load_from_state_dict(
            state_dict, prefix, local_metadata, strict, missing_keys, unexpected_keys, error_msgs
        )
        allow_legacy_state(state_dict, prefix, missing_keys)


def _blocked_nearest(x: Tensor, c: Tensor) -> tuple[Tensor, Tensor]:
    """``nearest`` over blocks of queries, so no more than ``_BLOCK_ELEMENTS`` scores exist at once."""
    rows = max(1, _BLOCK_ELEMENTS // max(1, c.shape[0]))
    # Prototypes so large that their squares overflow: queries and prototypes are scored in exactly scaled
    # units (see _unit_scale) and the squared distances scaled back.
    scale = _unit_scale(float(c.abs().max()), c.dtype, c.shape[1]) if c.numel() else None
    if scale is not None:
        x, c = x * scale[0], c * scale[0]
    parts = [nearest(x[s : s + rows], c) for s in range(0, x.shape[0], rows)]
    if not parts:
        return x.new_zeros(0), torch.zeros(0, dtype=torch.long, device=x.device)
    d2 = torch.cat([p[0] for p in parts])
    if scale is not None:
        d2 = d2 * scale[1] * scale[1] * scale[2] * scale[2]
    return d2, torch.cat([p[1] for p in parts])
