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
TorchScript function of seven tiny ops writing into buffers allocated once (prototypes transposed to
``[R, d, Q]`` so that the distance reduction is contiguous); and it runs ``R`` independent maps as one tensor,
one sample per map per update. A map is always stored as ``R`` maps, ``[R, Q, d]`` (``R = 1`` for a single
map); ``R`` maps are how the study's repeated runs are trained at once (``x`` of shape ``[R, N, d]``, or
``SOM.run_together``). Every op is elementwise, a per-map reduction or a gather, so ``R``
maps trained together equal each map trained alone bit for bit. An online epoch runs on one intra-op thread
(see ``torchik.quantizers._som_kernels.one_thread``).

Memory is O(Q d) per map above the data: the squared grid distances are formed per update from the units'
grid coordinates (a ``Q x Q`` table only for maps of at most ``_TABLE_UNITS`` units, where it is small and
saves the per-update arithmetic), and an online epoch is scheduled in blocks of updates.

All options of the training schedule live in one record, :class:`SOMSchedule`, which the SOM-based models
take as it is (and which the YAML configs spell out as ``schedule: {epochs: ..., ...}``).
"""

from __future__ import annotations

import contextlib
from dataclasses import dataclass
from typing import Sequence

import torch
from torch import Tensor, nn

from torchik._checks import check_choice, check_data, check_device, check_int, check_number, check_seed
from torchik._state import adopt_saved_buffers, allow_legacy_state
from torchik.exceptions import NotFittedError
from torchik.quantizers._som_kernels import one_thread, online_epoch, sq_distances

__all__ = ["SOM", "SOMSchedule", "sq_distances"]

_MODES = ("online", "batch")

# Maps of at most this many units look the squared grid distance of an update up in a Q x Q table
# (8 MB of int64 at the limit); larger ones compute it from the grid coordinates.
_TABLE_UNITS = 1024

# Online updates scheduled at once: the per-epoch table of eta(k) h is [updates, G] values.
_UPDATE_BLOCK = 1 << 15


@dataclass(frozen=True)
class SOMSchedule:
    """The training schedule of a SOM: its epochs and the decay of the learning rate and the neighbourhood.

    Args:
        epochs: Number of passes over the data (>= 1).
        eta0: Initial learning rate ``eta(0)`` (online mode).
        eta_f: Final learning rate, ``0 < eta_f <= eta0`` (online mode).
        sigma0: Initial neighbourhood width in grid units; None means ``max(P1, P2) / 2`` of the map's grid.
        sigma_f: Final neighbourhood width, ``0 < sigma_f <= sigma0``.
        mode: ``"online"`` (the study's per-sample rule, decaying over the ``kmax = epochs * N`` updates as
            ``eta(k) = eta0 (eta_f/eta0)^(k/kmax)`` for ``k = 0 .. kmax-1``) or ``"batch"`` (Kohonen's batch
            map; ``sigma`` decays per epoch ``e = 0 .. epochs-1`` as ``sigma0 (sigma_f/sigma0)^(e/(epochs-1))``,
            so the last epoch uses ``sigma_f``; the learning rate is unused).

    The defaults (50 epochs, ``eta`` 0.5 -> 0.01, ``sigma`` ``max(P1, P2)/2`` -> 0.5) give an ordered map
    whose quantization error no longer improves noticeably with more epochs on the study's data sets
    (about 1000-2000 samples, 16-121 units).

    Raises:
        TypeError: On a wrong type.
        ValueError: On an invalid value (the message names it).
    """

    epochs: int = 50
    eta0: float = 0.5
    eta_f: float = 0.01
    sigma0: float | None = None
    sigma_f: float = 0.5
    mode: str = "online"

    def __post_init__(self) -> None:
        owner = "SOMSchedule"
        check_int(owner, "epochs", self.epochs)
        for name in ("eta0", "eta_f", "sigma_f") + (() if self.sigma0 is None else ("sigma0",)):
            check_number(owner, name, getattr(self, name))
        if self.eta_f > self.eta0:
            raise ValueError(f"{owner}: eta_f must be <= eta0 = {self.eta0}, got {self.eta_f}")
        if self.sigma0 is not None and self.sigma_f > self.sigma0:
            raise ValueError(f"{owner}: sigma_f must be <= sigma0 = {self.sigma0}, got {self.sigma_f}")
        check_choice(owner, "mode", self.mode, _MODES)

    def initial_sigma(self, grid: tuple[int, int]) -> float:
        """``sigma0``, or ``max(P1, P2) / 2`` of ``grid`` when it is None.

        Raises:
            ValueError: If the default ``sigma0`` is below ``sigma_f``.
        """
        sigma0 = max(grid) / 2 if self.sigma0 is None else float(self.sigma0)
        if self.sigma_f > sigma0:
            raise ValueError(f"SOMSchedule: sigma_f must be <= sigma0 = max{tuple(grid)} / 2 = {sigma0}, got {self.sigma_f}")
        return sigma0

    def online(self, grid: tuple[int, int], k: Tensor, kmax: int) -> tuple[Tensor, Tensor]:
        """``eta(k) = eta0 (eta_f/eta0)^(k/kmax)`` and ``sigma(k) = sigma0 (sigma_f/sigma0)^(k/kmax)``.

        Args:
            grid: The map's grid (for the default ``sigma0``).
            k: Update indices, counted over the whole training (``0 .. kmax-1``). Shape ``[K]``.
            kmax: Total number of updates, ``epochs * N``.

        Returns:
            ``eta`` and ``sigma`` in float64. Shape ``[K]`` each.
        """
        sigma0 = self.initial_sigma(grid)
        frac = k.to(torch.float64) / kmax
        eta = self.eta0 * (self.eta_f / self.eta0) ** frac
        sigma = sigma0 * (self.sigma_f / sigma0) ** frac
        return eta, sigma

    def batch_sigma(self, grid: tuple[int, int], e: int) -> float:
        """Neighbourhood width of batch epoch ``e`` (``0 .. epochs-1``), ending at ``sigma_f``."""
        sigma0 = self.initial_sigma(grid)
        if self.epochs == 1:
            return sigma0
        return sigma0 * (self.sigma_f / sigma0) ** (e / (self.epochs - 1))


class SOM(nn.Module):
    """Self-organizing map (Kohonen), trained online (the study's rule) or as a batch map; ``R`` maps at once.

    The quantizer protocol is the one of :class:`torchik.quantizers.KMeans`: ``start(x)``, ``step(x) -> bool``
    (one epoch; True after the last one), ``distortion(x)`` and ``fit(x)``.

    Args:
        grid: Grid size ``(P1, P2)``; the map has ``Q = P1 * P2`` units.
        schedule: The training schedule; None means ``SOMSchedule()``.
        seed: Seed of the map's generator (initialization from random samples, sample order). For ``R``
            maps trained together, a sequence of ``R`` seeds, or one int ``s`` meaning seeds ``s, s+1, ...``.
            None draws fresh seeds.

    Attributes:
        prototypes: The units' weight vectors ``w_i`` of the ``R`` maps (a buffer). Shape ``[R, Q, d]``.
        n_epochs_: Epochs run so far (a scalar buffer).

    Raises:
        TypeError: On a wrong type.
        ValueError: On an invalid grid or seed.

    Example:
        >>> x = torch.rand(500, 2, dtype=torch.float64)
        >>> som = SOM((5, 5), schedule=SOMSchedule(epochs=10), seed=0).fit(x)
        >>> som.prototypes.shape, som.winner(x[:3]).shape
        (torch.Size([1, 25, 2]), torch.Size([3]))
    """

    def __init__(
        self,
        grid: tuple[int, int] = (10, 10),
        *,
        schedule: SOMSchedule | None = None,
        seed: int | Sequence[int] | None = None,
    ) -> None:
        super().__init__()
        self.grid = _check_grid("SOM", grid)
        if schedule is None:
            schedule = SOMSchedule()
        if not isinstance(schedule, SOMSchedule):
            raise TypeError(f"SOM: schedule must be a SOMSchedule or None, got {type(schedule).__name__}")
        schedule.initial_sigma(self.grid)
        self.schedule = schedule
        if isinstance(seed, Sequence) and not isinstance(seed, str):
            self.seed = tuple(check_seed("SOM", "seed", s) for s in seed)
        else:
            self.seed = check_seed("SOM", "seed", seed)
        self._generators: list[torch.Generator] | None = None
        self._shape: tuple[int, int, int] | None = None
        self.register_buffer("prototypes", torch.empty(0))
        self.register_buffer("n_epochs_", torch.zeros((), dtype=torch.long))

    # ------------------------------------------------------------------ properties
    @property
    def num_units(self) -> int:
        """Number of units ``Q = P1 * P2``."""
        return self.grid[0] * self.grid[1]

    @property
    def num_maps(self) -> int:
        """Number of maps ``R`` (1 before ``start``)."""
        return self.prototypes.shape[0] if self.is_fitted else 1

    @property
    def epochs(self) -> int:
        """Number of epochs of the schedule."""
        return self.schedule.epochs

    @property
    def is_fitted(self) -> bool:
        """True once ``start`` has initialized the prototypes (or a fitted state was loaded)."""
        return self.prototypes.numel() > 0

    @property
    def done(self) -> bool:
        """True once all ``epochs`` have run."""
        return int(self.n_epochs_) >= self.schedule.epochs

    def extra_repr(self) -> str:
        return f"grid={self.grid}, schedule={self.schedule}"

    def coordinates(self, device: torch.device | str | None = None) -> Tensor:
        """Integer grid coordinates ``r_i`` of the units, row-major. Shape ``[Q, 2]`` (long)."""
        rows = torch.arange(self.grid[0], device=device).repeat_interleave(self.grid[1])
        cols = torch.arange(self.grid[1], device=device).repeat(self.grid[0])
        return torch.stack([rows, cols], dim=-1)

    # ------------------------------------------------------------------ training
    def fit(self, x: Tensor) -> "SOM":
        """Train the map: ``start`` and then ``step`` until the last epoch.

        Args:
            x: Training vectors, or one set per map for ``R`` maps. Shape ``[N, d]`` or ``[R, N, d]``.

        Returns:
            self, trained.
        """
        with one_thread() if self.schedule.mode == "online" else contextlib.nullcontext():
            self.start(x)
            while not self.step(x):
                pass
        return self

    def start(self, x: Tensor, *, generator: torch.Generator | Sequence[torch.Generator] | None = None) -> "SOM":
        """Initialize the prototypes from ``Q`` distinct random samples (per map) and reset the schedule.

        Args:
            x: Training vectors. Shape ``[N, d]`` or ``[R, N, d]``.
            generator: Generators to use instead of the map's seeds (one, or one per map); a model passes
                its own generator here.

        Returns:
            self, ready for ``step``.

        Raises:
            TypeError: If x is not a float32/float64 tensor.
            ValueError: On a bad shape, NaN or inf, fewer samples than units, or a seed count not ``R``.
        """
        x3 = self._check_training(x)
        r, n, _ = x3.shape
        if generator is None:
            gens = self._make_generators(r, x3.device)
        else:
            gens = [generator] if isinstance(generator, torch.Generator) else list(generator)
            if len(gens) != r:
                raise ValueError(f"SOM.start: got {len(gens)} generators for {r} maps")
        idx = torch.stack([torch.randperm(n, generator=g, device=x3.device)[: self.num_units] for g in gens])
        protos = torch.gather(x3, 1, idx[..., None].expand(-1, -1, x3.shape[-1])).clone()
        self._resume(protos, gens, torch.zeros((), dtype=torch.long, device=x3.device), tuple(x3.shape))
        return self

    def step(self, x: Tensor) -> bool:
        """Run one epoch (one shuffled pass of online updates, or one batch-map step).

        Args:
            x: The training vectors given to ``start``. Shape ``[N, d]`` or ``[R, N, d]``.

        Returns:
            True when the schedule is over (that was the last epoch).

        Raises:
            NotFittedError: If ``start`` was not called first.
            ValueError: If the shape differs from ``start``'s or all epochs have already run.
        """
        if self._generators is None:
            raise NotFittedError("SOM: call start(x) (or fit) before step()")
        x3 = self._check_training(x)
        if tuple(x3.shape) != self._shape:
            raise ValueError(f"SOM.step: expected x of shape {self._shape}, got {tuple(x3.shape)}")
        if self.done:
            raise ValueError(f"SOM.step: all {self.schedule.epochs} epochs have already run")
        w = self.prototypes.to(x3.dtype)
        e = int(self.n_epochs_)
        with torch.no_grad():
            if self.schedule.mode == "online":
                with one_thread():
                    w = self._online(x3.detach(), w, e)
            else:
                w = self._batch(x3.detach(), w, e)
        self.prototypes = w
        self.n_epochs_ = self.n_epochs_ + 1
        return self.done

    def _online(self, x: Tensor, w: Tensor, e: int) -> Tensor:
        r, n, d = x.shape
        order = torch.stack([torch.randperm(n, generator=g, device=x.device) for g in self._generators])
        xs = torch.gather(x, 1, order[..., None].expand(r, n, d))
        coords = self.coordinates(x.device)
        # The grid's squared distances are integers 0 .. G-1, so the step's eta(k) h(i*, i; k) is a lookup in
        # a table of G values per update, computed per block of updates: no exp or multiply per update.
        table = (coords[:, None] - coords[None]).square().sum(-1) if self.num_units <= _TABLE_UNITS else None
        g = torch.arange((self.grid[0] - 1) ** 2 + (self.grid[1] - 1) ** 2 + 1, dtype=torch.float64)
        wt = w.transpose(1, 2).contiguous()
        kernel_fn = online_epoch()
        for s in range(0, n, _UPDATE_BLOCK):
            t = min(s + _UPDATE_BLOCK, n)
            k = torch.arange(e * n + s, e * n + t, dtype=torch.float64)
            eta, sigma = self.schedule.online(self.grid, k, self.schedule.epochs * n)
            kernel = eta[:, None] * torch.exp(g * (-0.5 / sigma.square())[:, None])
            kernel = kernel.to(device=x.device, dtype=x.dtype)
            # A weight below the smallest normal number moves a prototype by less than tiny |x - w|, lost in
            # the rounding of any w not itself within ~1e-30 of zero; but subnormal arithmetic is slow on CPUs
            # (float32 maps ran 15-20 % slower than float64 ones): flush such weights to zero.
            kernel.masked_fill_(kernel < torch.finfo(x.dtype).tiny, 0.0)
            # Inference mode skips the dispatcher's view and version-counter bookkeeping of every tiny op
            # (10-15 % more updates per second than no_grad alone); wt is updated in place, so no inference
            # tensor escapes.
            with torch.inference_mode():
                kernel_fn(coords, table, kernel, xs[:, s:t], wt)
        return wt.transpose(1, 2).contiguous()

    def _batch(self, x: Tensor, w: Tensor, e: int) -> Tensor:
        coords = self.coordinates(x.device)
        scale = -0.5 / self.schedule.batch_sigma(self.grid, e) ** 2
        r, n, _ = x.shape
        q = self.num_units
        num = torch.zeros_like(w)
        den = w.new_zeros(r, q)
        # Blocks of samples keep the [R, B, Q] neighbourhood weights bounded; one block at the study's sizes.
        rows = max(1, (1 << 22) // max(1, r * q))
        for s in range(0, n, rows):
            xb = x[:, s : s + rows]
            win = sq_distances(xb, w).argmin(-1)
            h = (coords[win][..., None, :] - coords).square().sum(-1).to(x.dtype).mul_(scale).exp_()
            # One product per map (not one batched bmm) so that R maps together equal each map alone bit for bit.
            num += torch.stack([hr.transpose(0, 1) @ xr for hr, xr in zip(h, xb)])
            den += h.sum(1)
        # A unit far from every winner can underflow to zero weight (small sigma, float32): keep it.
        return torch.where(den[..., None] > 0, num / den.clamp_min(torch.finfo(x.dtype).tiny)[..., None], w)

    @staticmethod
    def run_together(soms: Sequence["SOM"], xs: Sequence[Tensor]) -> list["SOM"]:
        """Run the remaining epochs of several started single maps as one batched map.

        Each map keeps its own generator, so the result equals running each on its own. Maps whose grid,
        schedule, progress, data shape, dtype or device differ are run one after another.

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
            s.generators is not None
            and s.num_maps == 1
            and (s.grid, s.schedule) == (first.grid, first.schedule)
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
                    s.step(x)
            return list(soms)
        data = torch.stack(list(xs))
        big = SOM(first.grid, schedule=first.schedule).to(x0.device)
        big._check_training(data)
        protos = torch.cat([s.prototypes.to(data.dtype) for s in soms])
        big._resume(protos, [g for s in soms for g in s.generators], first.n_epochs_.clone(), tuple(data.shape))
        while not big.step(data):
            pass
        for r, s in enumerate(soms):
            s._resume(big.prototypes[r : r + 1].clone(), s.generators, big.n_epochs_.clone(), (1, *data.shape[1:]))
        return list(soms)

    @property
    def generators(self) -> list[torch.Generator] | None:
        """The maps' generators after ``start`` (one per map), None before."""
        return self._generators

    def _resume(self, prototypes: Tensor, generators: list, n_epochs: Tensor, shape: tuple) -> None:
        """The one place that sets the training state (``start``, and ``run_together`` on each map itself)."""
        self.prototypes = prototypes
        self._generators = list(generators)
        self.n_epochs_ = n_epochs
        self._shape = shape

    # ------------------------------------------------------------------ inference
    def winner(self, x: Tensor) -> Tensor:
        """Index of the nearest unit, ``i* = argmin_i ||x - w_i||``, of each map.

        Args:
            x: Vectors. Shape ``[..., d]`` for one map; ``[R, ..., d]`` for ``R`` maps (each map answers
                its own rows).

        Returns:
            Unit indices (long). Shape ``[...]`` (``[R, ...]`` for ``R`` maps).

        Raises:
            NotFittedError: If the map has no prototypes yet.
            ValueError: On a wrong shape, NaN or inf.
        """
        flat = self._check_query(x)
        return sq_distances(flat, self.prototypes).argmin(-1).reshape(x.shape[:-1])

    def distortion(self, x: Tensor) -> Tensor:
        """Mean squared distance of vectors to their nearest unit (the quantization error D, as K-means').

        Args:
            x: Vectors. Shape ``[N, d]`` for one map, ``[R, N, d]`` for ``R`` maps.

        Returns:
            The error. Shape ``[]`` (``[R]`` for ``R`` maps).
        """
        flat = self._check_query(x)
        return sq_distances(flat, self.prototypes).amin(-1).mean(-1).reshape(x.shape[:-2])

    # ------------------------------------------------------------------ helpers
    def _make_generators(self, r: int, device: torch.device) -> list[torch.Generator]:
        if self.seed is None:
            seeds = [None] * r
        elif isinstance(self.seed, int):
            seeds = [self.seed + i for i in range(r)]
        else:
            seeds = list(self.seed)
            if len(seeds) != r:
                raise ValueError(f"SOM: got {len(seeds)} seeds for {r} maps")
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
        check_data("SOM", "x", x, ndim=None)
        if x.ndim not in (2, 3):
            raise ValueError(f"SOM: expected x of shape [N, d] or [R, N, d], got {tuple(x.shape)}")
        x3 = x if x.ndim == 3 else x[None]
        if x3.shape[1] < self.num_units:
            raise ValueError(
                f"SOM: n_samples={x3.shape[1]} should be >= the number of units {self.num_units} (grid {self.grid})"
            )
        return x3

    def _check_query(self, x: Tensor) -> Tensor:
        """``x`` as ``[R, B, d]`` in the prototypes' dtype."""
        if not self.is_fitted:
            raise NotFittedError("SOM is not fitted yet: call fit(x) first")
        r, _, d = self.prototypes.shape
        check_data("SOM", "x", x, ndim=None)
        if x.shape[-1] != d or (r > 1 and (x.ndim < 2 or x.shape[0] != r)):
            lead = f"{r}, ..., " if r > 1 else "..., "
            raise ValueError(f"SOM: expected x of shape [{lead}{d}], got {tuple(x.shape)}")
        check_device("SOM", "x", x, self.prototypes)
        return x.reshape(r, -1, d).to(self.prototypes.dtype)

    def get_extra_state(self) -> dict:
        # The grid decides the number of units a loaded state must have; a saved map brings its own.
        return {"grid": self.grid}

    def set_extra_state(self, state: dict) -> None:
        self.grid = _check_grid("SOM", tuple(state["grid"]))

    def _load_from_state_dict(self, state_dict, prefix, local_metadata, strict, missing_keys, unexpected_keys, error_msgs):
        adopt_saved_buffers(self, state_dict, prefix)
        super()._load_from_state_dict(
            state_dict, prefix, local_metadata, strict, missing_keys, unexpected_keys, error_msgs
        )
        allow_legacy_state(state_dict, prefix, missing_keys)


def _check_grid(owner: str, grid: object) -> tuple[int, int]:
    if not (isinstance(grid, (tuple, list)) and len(grid) == 2):
        raise TypeError(f"{owner}: grid must be a pair (P1, P2), got {grid!r}")
    return (check_int(owner, "grid[0]", grid[0]), check_int(owner, "grid[1]", grid[1]))
