"""Kohonen's self-organizing map (SOM), online and batch, with a batch of independent maps.

The online rule is the study's (§4): for each training sample ``x`` (update ``k`` of ``kmax`` over the whole
training), the winner is ``i* = argmin_i ||x - w_i||`` and every unit moves towards ``x``::

    w_i <- w_i + eta(k) h(i*, i; k) (x - w_i),     h = exp(-||r_i - r_i*||² / (2 sigma(k)²)),
    eta(k) = eta0 (eta_f / eta0)^(k / kmax),       sigma(k) = sigma0 (sigma_f / sigma0)^(k / kmax),

with ``r_i`` the unit's integer coordinates on the ``P1 x P2`` grid. An epoch is one pass over the data in
an order drawn from the map's own ``torch.Generator``. Kohonen's batch map (``mode="batch"``) replaces an
epoch of updates by ``w_i = Σ_k h(i*(k), i) x_k / Σ_k h(i*(k), i)`` with ``sigma`` decaying per epoch.

The online rule is sequential, so its speed is set by the per-update overhead. Three things keep it low:
the per-update schedule is precomputed per epoch as a table of ``eta(k) h`` over the integer squared grid
distances (so an update does a lookup, not an ``exp``), along with the sample order; the inner loop is a
TorchScript function of seven tiny ops writing into buffers allocated once (prototypes stored ``[R, d, Q]``
so that the distance reduction is contiguous); and it runs ``R`` independent maps as one tensor, one sample
per map per update. ``R`` maps are how the study's repeated runs are trained at once (``x`` of shape
``[R, N, d]``, or ``SOM.run_together``). Every op is elementwise, a per-map reduction or a gather, so ``R``
maps trained together equal each map trained alone bit for bit. An online epoch runs on one intra-op thread
(see ``torchik.quantizers._som_kernels.one_thread``).
"""

from __future__ import annotations

import contextlib
import math
from typing import Sequence

import torch
from torch import Tensor, nn

from torchik._state import adopt_saved_buffers
from torchik.exceptions import NotFittedError
from torchik.quantizers._som_kernels import one_thread, online_epoch, sq_distances

__all__ = ["SOM", "sq_distances"]

_MODES = ("online", "batch")


class SOM(nn.Module):
    """Self-organizing map (Kohonen), trained online (the study's rule) or as a batch map.

    Args:
        grid: Grid size ``(P1, P2)``; the map has ``Q = P1 * P2`` units.
        epochs: Number of passes over the data.
        eta0: Initial learning rate ``eta(0)`` (online mode).
        eta_f: Final learning rate, ``0 < eta_f <= eta0`` (online mode).
        sigma0: Initial neighbourhood width in grid units; None means ``max(P1, P2) / 2``.
        sigma_f: Final neighbourhood width, ``0 < sigma_f <= sigma0``.
        mode: ``"online"`` (the study's per-sample rule, decays over the ``kmax = epochs * N`` updates as
            ``eta(k) = eta0 (eta_f/eta0)^(k/kmax)`` for ``k = 0 .. kmax-1``) or ``"batch"`` (Kohonen's batch
            map; ``sigma`` decays per epoch ``e = 0 .. epochs-1`` as ``sigma0 (sigma_f/sigma0)^(e/(epochs-1))``,
            so the last epoch uses ``sigma_f``; the learning rate is unused).
        seed: Seed of the map's generator (initialization from random samples, sample order). For ``R``
            maps trained together, a sequence of ``R`` seeds, or one int ``s`` meaning seeds ``s, s+1, ...``.
            None draws fresh seeds.

    The defaults (50 epochs, ``eta`` 0.5 -> 0.01, ``sigma`` ``max(P1, P2)/2`` -> 0.5) give an ordered map
    whose quantization error no longer improves noticeably with more epochs on the study's data sets
    (about 1000-2000 samples, 16-121 units).

    Attributes:
        prototypes: The units' weight vectors ``w_i`` (a buffer). Shape ``[Q, d]``, or ``[R, Q, d]`` for
            ``R`` maps trained together.
        n_epochs_: Epochs run so far (a scalar buffer).

    Raises:
        ValueError: On an invalid hyper-parameter (the message names it).

    Example:
        >>> x = torch.rand(500, 2, dtype=torch.float64)
        >>> som = SOM((5, 5), epochs=10, seed=0).fit(x)
        >>> som.prototypes.shape, som.winner(x[:3]).shape
        (torch.Size([25, 2]), torch.Size([3]))
    """

    def __init__(
        self,
        grid: tuple[int, int] = (10, 10),
        *,
        epochs: int = 50,
        eta0: float = 0.5,
        eta_f: float = 0.01,
        sigma0: float | None = None,
        sigma_f: float = 0.5,
        mode: str = "online",
        seed: int | Sequence[int] | None = None,
    ) -> None:
        super().__init__()
        name = type(self).__name__
        if not (isinstance(grid, (tuple, list)) and len(grid) == 2):
            raise TypeError(f"{name}: grid must be a pair (P1, P2), got {grid!r}")
        for g in grid:
            if isinstance(g, bool) or not isinstance(g, int):
                raise TypeError(f"{name}: grid entries must be ints, got {grid!r}")
            if g < 1:
                raise ValueError(f"{name}: grid entries must be >= 1, got {tuple(grid)}")
        if isinstance(epochs, bool) or not isinstance(epochs, int):
            raise TypeError(f"{name}: epochs must be an int, got {type(epochs).__name__}")
        if epochs < 1:
            raise ValueError(f"{name}: epochs must be >= 1, got {epochs}")
        if sigma0 is None:
            sigma0 = max(grid) / 2
        for pname, value in (("eta0", eta0), ("eta_f", eta_f), ("sigma0", sigma0), ("sigma_f", sigma_f)):
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise TypeError(f"{name}: {pname} must be a number, got {type(value).__name__}")
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name}: {pname} must be a finite number > 0, got {value}")
        if eta_f > eta0:
            raise ValueError(f"{name}: eta_f must be <= eta0 = {eta0}, got {eta_f}")
        if sigma_f > sigma0:
            raise ValueError(f"{name}: sigma_f must be <= sigma0 = {sigma0}, got {sigma_f}")
        if mode not in _MODES:
            raise ValueError(f"{name}: mode must be one of {_MODES}, got {mode!r}")
        if seed is not None and not isinstance(seed, int):
            if not (isinstance(seed, Sequence) and all(isinstance(s, int) and not isinstance(s, bool) for s in seed)):
                raise TypeError(f"{name}: seed must be an int, a sequence of ints or None, got {seed!r}")
        if isinstance(seed, bool):
            raise TypeError(f"{name}: seed must be an int, a sequence of ints or None, got {seed!r}")
        self.grid = (int(grid[0]), int(grid[1]))
        self.epochs = epochs
        self.eta0, self.eta_f = float(eta0), float(eta_f)
        self.sigma0, self.sigma_f = float(sigma0), float(sigma_f)
        self.mode = mode
        self.seed = seed
        self._generators: list[torch.Generator] | None = None
        self._shape: tuple[int, int, int] | None = None
        self._batched = False
        coords = torch.cartesian_prod(torch.arange(self.grid[0]), torch.arange(self.grid[1])).reshape(-1, 2)
        grid_d2 = (coords[:, None, :] - coords[None, :, :]).square().sum(-1).to(torch.float64)
        self.register_buffer("grid_d2", grid_d2, persistent=False)
        self.register_buffer("prototypes", torch.empty(0))
        self.register_buffer("n_epochs_", torch.zeros((), dtype=torch.long))

    # ------------------------------------------------------------------ properties
    @property
    def num_units(self) -> int:
        """Number of units ``Q = P1 * P2``."""
        return self.grid[0] * self.grid[1]

    @property
    def is_fitted(self) -> bool:
        """True once ``start`` has initialized the prototypes (or a fitted state was loaded)."""
        return self.prototypes.numel() > 0

    @property
    def done(self) -> bool:
        """True once all ``epochs`` have run."""
        return int(self.n_epochs_) >= self.epochs

    def extra_repr(self) -> str:
        return (
            f"grid={self.grid}, epochs={self.epochs}, eta0={self.eta0}, eta_f={self.eta_f}, "
            f"sigma0={self.sigma0}, sigma_f={self.sigma_f}, mode={self.mode!r}"
        )

    # ------------------------------------------------------------------ schedules
    def schedule(self, k: Tensor, kmax: int) -> tuple[Tensor, Tensor]:
        """The online decay: ``eta(k) = eta0 (eta_f/eta0)^(k/kmax)``, ``sigma(k) = sigma0 (sigma_f/sigma0)^(k/kmax)``.

        Args:
            k: Update indices, counted over the whole training (``0 .. kmax-1``). Shape ``[K]``.
            kmax: Total number of updates, ``epochs * N``.

        Returns:
            ``eta`` and ``sigma`` in float64. Shape ``[K]`` each.
        """
        frac = k.to(torch.float64) / kmax
        eta = self.eta0 * (self.eta_f / self.eta0) ** frac
        sigma = self.sigma0 * (self.sigma_f / self.sigma0) ** frac
        return eta, sigma

    def batch_sigma(self, e: int) -> float:
        """Neighbourhood width of batch epoch ``e`` (``0 .. epochs-1``), ending at ``sigma_f``."""
        if self.epochs == 1:
            return self.sigma0
        return self.sigma0 * (self.sigma_f / self.sigma0) ** (e / (self.epochs - 1))

    # ------------------------------------------------------------------ training
    def fit(self, x: Tensor) -> "SOM":
        """Train the map: ``start`` and then ``epochs`` times ``epoch``.

        Args:
            x: Training vectors, or one set per map for ``R`` maps. Shape ``[N, d]`` or ``[R, N, d]``.

        Returns:
            self, trained.
        """
        with one_thread() if self.mode == "online" else contextlib.nullcontext():
            self.start(x)
            while not self.done:
                self.epoch(x)
        return self

    def start(self, x: Tensor, *, generator: torch.Generator | Sequence[torch.Generator] | None = None) -> "SOM":
        """Initialize the prototypes from ``Q`` distinct random samples (per map) and reset the schedule.

        Args:
            x: Training vectors. Shape ``[N, d]`` or ``[R, N, d]``.
            generator: Generators to use instead of the map's seeds (one, or one per map); a model passes
                its own generator here.

        Returns:
            self, ready for ``epoch``.

        Raises:
            ValueError: On a bad shape, NaN or inf, fewer samples than units, or a seed count not ``R``.
        """
        x3 = self._check_training(x)
        r, n, _ = x3.shape
        if generator is None:
            gens = self._make_generators(r, x3.device)
        else:
            gens = [generator] if isinstance(generator, torch.Generator) else list(generator)
            if len(gens) != r:
                raise ValueError(f"{type(self).__name__}.start: got {len(gens)} generators for {r} maps")
        idx = torch.stack([torch.randperm(n, generator=g, device=x3.device)[: self.num_units] for g in gens])
        protos = torch.gather(x3, 1, idx[..., None].expand(-1, -1, x3.shape[-1])).clone()
        self._generators = gens
        self._shape = tuple(x3.shape)
        self._batched = x.ndim == 3
        self.prototypes = protos if self._batched else protos[0]
        self.n_epochs_ = torch.zeros((), dtype=torch.long, device=x3.device)
        return self

    def epoch(self, x: Tensor) -> "SOM":
        """Run one epoch (one shuffled pass of online updates, or one batch-map step).

        Args:
            x: The training vectors given to ``start``. Shape ``[N, d]`` or ``[R, N, d]``.

        Returns:
            self.

        Raises:
            NotFittedError: If ``start`` was not called first.
            ValueError: If the shape differs from ``start``'s or all epochs have already run.
        """
        name = type(self).__name__
        if self._generators is None:
            raise NotFittedError(f"{name}: call start(x) (or fit) before epoch()")
        with one_thread() if self.mode == "online" else contextlib.nullcontext():
            return self._epoch(x)

    def _epoch(self, x: Tensor) -> "SOM":
        name = type(self).__name__
        x3 = self._check_training(x)
        if tuple(x3.shape) != self._shape:
            raise ValueError(f"{name}.epoch: expected x of shape {self._shape}, got {tuple(x3.shape)}")
        if self.done:
            raise ValueError(f"{name}.epoch: all {self.epochs} epochs have already run")
        w = self.prototypes if self._batched else self.prototypes[None]
        w = w.to(x3.dtype)
        e = int(self.n_epochs_)
        with torch.no_grad():
            if self.mode == "online":
                w = self._online(x3.detach(), w, e)
            else:
                w = self._batch(x3.detach(), w, self.grid_d2.to(device=x3.device, dtype=x3.dtype), e)
        self.prototypes = w if self._batched else w[0]
        self.n_epochs_ = self.n_epochs_ + 1
        return self

    def _online(self, x: Tensor, w: Tensor, e: int) -> Tensor:
        r, n, d = x.shape
        order = torch.stack([torch.randperm(n, generator=g, device=x.device) for g in self._generators])
        xs = torch.gather(x, 1, order[..., None].expand(r, n, d))
        k = torch.arange(e * n, (e + 1) * n, dtype=torch.float64)
        eta, sigma = self.schedule(k, self.epochs * n)
        # The grid's squared distances are integers 0 .. G-1, so the step's eta(k) h(i*, i; k) is a lookup in
        # a table of G values per update, computed here for the whole epoch: no exp or multiply per update.
        grid_index = self.grid_d2.to(device=x.device, dtype=torch.long)
        g = torch.arange(int(grid_index.max()) + 1, dtype=torch.float64)
        kernel = eta[:, None] * torch.exp(g * (-0.5 / sigma.square())[:, None])
        kernel = kernel.to(device=x.device, dtype=x.dtype)
        # A weight below the smallest normal number moves a prototype by less than tiny |x - w|, lost in the
        # rounding of any w not itself within ~1e-30 of zero; but subnormal arithmetic is slow on CPUs (float32
        # maps ran 15-20 % slower than float64 ones): flush such weights to zero.
        kernel.masked_fill_(kernel < torch.finfo(x.dtype).tiny, 0.0)
        wt = w.transpose(1, 2).contiguous()
        # Inference mode skips the dispatcher's view and version-counter bookkeeping of every tiny op (10-15 %
        # more updates per second than no_grad alone); wt is updated in place, so no inference tensor escapes.
        with torch.inference_mode():
            online_epoch()(grid_index, kernel, xs, wt)
        return wt.transpose(1, 2).contiguous()

    def _batch(self, x: Tensor, w: Tensor, d2: Tensor, e: int) -> Tensor:
        win = sq_distances(x, w).argmin(-1)
        h = d2[win].mul_(-0.5 / self.batch_sigma(e) ** 2).exp_()
        # One product per map (not one batched bmm) so that R maps together equal each map alone bit for bit.
        num = torch.stack([hr.transpose(0, 1) @ xr for hr, xr in zip(h, x)])
        den = h.sum(1)
        # A unit far from every winner can underflow to zero weight (small sigma, float32): keep it.
        return torch.where(den[..., None] > 0, num / den.clamp_min(torch.finfo(x.dtype).tiny)[..., None], w)

    @staticmethod
    def run_together(soms: Sequence["SOM"], xs: Sequence[Tensor]) -> list["SOM"]:
        """Run the remaining epochs of several started single maps as one batched map.

        Each map keeps its own generator, so the result equals running each on its own. Maps whose
        hyper-parameters, progress, data shape, dtype or device differ are run one after another.

        Args:
            soms: Single maps after ``start`` (each with its own generator).
            xs: Each map's training vectors. Shape ``[N, d]`` each.

        Returns:
            The maps, trained to their last epoch.
        """
        if len(soms) != len(xs):
            raise ValueError(f"SOM.run_together: got {len(soms)} maps and {len(xs)} data tensors")
        if not soms:
            return []
        first, x0 = soms[0], xs[0]
        compatible = all(
            s._generators is not None
            and not s._batched
            and s._hparams() == first._hparams()
            and int(s.n_epochs_) == int(first.n_epochs_)
            and isinstance(x, Tensor)
            and x.shape == x0.shape
            and x.dtype == x0.dtype
            and x.device == x0.device
            for s, x in zip(soms, xs)
        )
        if not compatible or len(soms) == 1:
            for s, x in zip(soms, xs):
                while not s.done:
                    s.epoch(x)
            return list(soms)
        big = SOM(first.grid, **first._hparams()[1])
        big = big.to(x0.device)
        data = torch.stack(list(xs))
        big._check_training(data)
        big._generators = [g for s in soms for g in s._generators]
        big._shape = tuple(data.shape)
        big._batched = True
        big.prototypes = torch.stack([s.prototypes.to(data.dtype) for s in soms])
        big.n_epochs_ = first.n_epochs_.clone()
        while not big.done:
            big.epoch(data)
        for r, s in enumerate(soms):
            s.prototypes = big.prototypes[r].clone()
            s.n_epochs_ = big.n_epochs_.clone()
        return list(soms)

    # ------------------------------------------------------------------ inference
    def winner(self, x: Tensor) -> Tensor:
        """Index of the nearest unit, ``i* = argmin_i ||x - w_i||``.

        Args:
            x: Vectors. Shape ``[..., d]``; for ``R`` maps ``[R, ..., d]`` (each map answers its own rows).

        Returns:
            Unit indices (long). Shape ``[...]`` (``[R, ...]`` for ``R`` maps).

        Raises:
            NotFittedError: If the map has no prototypes yet.
            ValueError: On a wrong width, NaN or inf.
        """
        w = self._check_query(x)
        if w.ndim == 3:
            flat = x.reshape(x.shape[0], -1, x.shape[-1]).to(w.dtype)
            return sq_distances(flat, w).argmin(-1).reshape(x.shape[:-1])
        flat = x.reshape(1, -1, x.shape[-1]).to(w.dtype)
        return sq_distances(flat, w[None]).argmin(-1).reshape(x.shape[:-1])

    def quantization_error(self, x: Tensor) -> Tensor:
        """Mean distance between vectors and their winners' prototypes.

        Args:
            x: Vectors. Shape ``[N, d]`` (``[R, N, d]`` for ``R`` maps).

        Returns:
            The error. Shape ``[]`` (``[R]`` for ``R`` maps).
        """
        w = self._check_query(x)
        w3 = w if w.ndim == 3 else w[None]
        flat = x.reshape(w3.shape[0], -1, x.shape[-1]).to(w.dtype)
        err = sq_distances(flat, w3).amin(-1).sqrt().mean(-1)
        return err if w.ndim == 3 else err[0]

    # ------------------------------------------------------------------ helpers
    def _hparams(self) -> tuple:
        opts = dict(
            epochs=self.epochs, eta0=self.eta0, eta_f=self.eta_f, sigma0=self.sigma0, sigma_f=self.sigma_f, mode=self.mode
        )
        return (self.grid, opts)

    def _make_generators(self, r: int, device: torch.device) -> list[torch.Generator]:
        if self.seed is None:
            seeds = [None] * r
        elif isinstance(self.seed, int):
            seeds = [self.seed + i for i in range(r)]
        else:
            seeds = list(self.seed)
            if len(seeds) != r:
                raise ValueError(f"{type(self).__name__}: got {len(seeds)} seeds for {r} maps")
        gens = []
        for s in seeds:
            g = torch.Generator(device=device)
            if s is None:
                g.seed()
            else:
                g.manual_seed(s)
            gens.append(g)
        return gens

    def _check_training(self, x: Tensor) -> Tensor:
        name = type(self).__name__
        if not isinstance(x, Tensor):
            raise TypeError(f"{name}: x must be a torch.Tensor, got {type(x).__name__}")
        if not x.is_floating_point():
            raise TypeError(f"{name}: x must be a floating-point tensor, got {x.dtype}")
        if x.ndim not in (2, 3):
            raise ValueError(f"{name}: expected x of shape [N, d] or [R, N, d], got {tuple(x.shape)}")
        if not bool(torch.isfinite(x).all()):
            raise ValueError(f"{name}: x contains NaN or inf; expected finite values")
        x3 = x if x.ndim == 3 else x[None]
        if x3.shape[1] < self.num_units:
            raise ValueError(
                f"{name}: n_samples={x3.shape[1]} should be >= the number of units {self.num_units} "
                f"(grid {self.grid})"
            )
        return x3

    def _check_query(self, x: Tensor) -> Tensor:
        name = type(self).__name__
        if not self.is_fitted:
            raise NotFittedError(f"{name} is not fitted yet: call fit(x) first")
        if not isinstance(x, Tensor):
            raise TypeError(f"{name}: x must be a torch.Tensor, got {type(x).__name__}")
        w = self.prototypes
        d = w.shape[-1]
        if x.ndim < 1 or x.shape[-1] != d or (w.ndim == 3 and (x.ndim < 2 or x.shape[0] != w.shape[0])):
            lead = f"{w.shape[0]}, ..., " if w.ndim == 3 else "..., "
            raise ValueError(f"{name}: expected x of shape [{lead}{d}], got {tuple(x.shape)}")
        if not bool(torch.isfinite(x).all()):
            raise ValueError(f"{name}: x contains NaN or inf; expected finite values")
        return w

    def _load_from_state_dict(self, state_dict, prefix, local_metadata, strict, missing_keys, unexpected_keys, error_msgs):
        adopt_saved_buffers(self, state_dict, prefix)
        self._batched = self.prototypes.ndim == 3
        super()._load_from_state_dict(
            state_dict, prefix, local_metadata, strict, missing_keys, unexpected_keys, error_msgs
        )
