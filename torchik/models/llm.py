"""LLM: the local linear mapping (Walter and Ritter's SOM with one linear model per unit), study §5."""

from __future__ import annotations

import torch
from torch import Tensor

from torchik._checks import check_bool, warn
from torchik.linalg import add_bias, lstsq, lstsq_blocks
from torchik.models._som_model import SOMModel
from torchik.quantizers.som import SOMSchedule, sq_distances

__all__ = ["LLM"]

# Elements of one block of the units' [Q, B, p] cell designs (32 MB in float64).
_BLOCK_ELEMENTS = 1 << 22


class LLM(SOMModel):
    """Local linear mapping: a SOM quantizes the input space and each unit holds its own linear map.

    A SOM with ``Q = P1 * P2`` units is trained on the positions ``x``. Unit ``i`` owns a coefficient
    matrix ``A_i`` fitted by least squares on the samples of its Voronoi cell, and a query is answered by
    its winner ``i* = argmin_i ||x - w_i||``::

        theta = A_i* [1; x - w_i*]      (bias=True, the default: an affine map centred on the prototype)
        theta = A_i* x                  (bias=False: the study's equation, no constant term)

    (study §5, "Known issue": torchik fits affine local maps by default.) All ``Q`` cell problems are solved
    in one batched weighted least-squares call (0/1 weights). The maps are refitted after every SOM epoch.
    A unit whose cell is empty or too small (fewer samples than coefficients, or collinear samples) has no
    well-posed fit: it takes the map of the nearest unit (in input space) whose fit is well posed,
    re-centred on its own prototype, or the global fit if there is none; a ``RuntimeWarning`` says so once,
    for the final map (cells of the early, still contracted maps are often empty, which is expected).

    Args:
        grid: SOM grid ``(P1, P2)``; the study selected 121 units (planar) and 64 (PUMA 560, HP6).
        bias: Fit affine maps ``A_i [1; x - w_i]`` (True) or the study's linear ``A_i x`` (False).
        schedule: The SOM's training schedule (``torchik.quantizers.SOMSchedule``: epochs, learning rate,
            neighbourhood, mode); None means its defaults (50 online epochs).
        seed: Seed of the model's generator (SOM initialization and sample order); None draws one.
        domain_factor: See ``LocalModel.in_domain``.

    Attributes:
        som: The trained map; ``som.prototypes`` ``[Q, m]`` are the ``in_domain`` anchors.
        coef_: The units' maps ``A_i``. Shape ``[Q, 1 + m, n]`` (bias) or ``[Q, m, n]``.

    Shape:
        - fit: ``x [N, m]``, ``theta [N, n]`` with ``N >= Q``.
        - forward: ``x [..., m] -> theta [..., n]``.

    Example:
        >>> x = torch.rand(400, 2, dtype=torch.float64)
        >>> theta = x @ torch.tensor([[1.0, 2.0], [3.0, -1.0]], dtype=torch.float64) + 0.5
        >>> model = LLM((3, 3), schedule=SOMSchedule(epochs=5), seed=0).fit(x, theta)
        >>> bool(torch.allclose(model(x), theta))
        True
    """

    def __init__(
        self,
        grid: tuple[int, int] = (8, 8),
        *,
        bias: bool = True,
        schedule: SOMSchedule | None = None,
        seed: int | None = None,
        domain_factor: float = 1.5,
    ) -> None:
        check_bool("LLM", "bias", bias)
        super().__init__(
            grid, schedule=schedule, seed=seed, domain_factor=domain_factor,
        )
        self.bias = bias
        self._warned = False
        self.register_buffer("coef_", torch.empty(0))

    def _model_options(self) -> tuple:
        return (self.bias,)

    def _predict_options(self) -> dict:
        return {"bias": self.bias}

    def _refit(self, x: Tensor, theta: Tensor) -> None:
        w = self.som.prototypes[0].to(x.dtype)
        q = w.shape[0]
        win = self.som.winner(x)
        units = torch.arange(q, device=x.device)[:, None]
        p = x.shape[1] + 1 if self.bias else x.shape[1]

        def cells(s: int, e: int) -> tuple[Tensor, Tensor, Tensor]:
            # Every unit's problem over a block of samples, with 0/1 weights selecting its own cell.
            xb = x[s:e]
            a = add_bias(xb[None] - w[:, None]) if self.bias else xb.expand(q, *xb.shape)
            return a, theta[s:e].expand(q, -1, -1), (win[None, s:e] == units).to(x.dtype)

        # Blocks of samples keep the [Q, B, p] designs bounded; one block at the study's sizes.
        rows = x.shape[0] if x.shape[0] * q * p <= _BLOCK_ELEMENTS else max(1, _BLOCK_ELEMENTS // (q * p))
        blocks = (cells(s, min(s + rows, x.shape[0])) for s in range(0, x.shape[0], rows))
        coef, bad = lstsq_blocks(blocks, warn=False, what="LLM cell")
        if bool(bad.any()):
            coef = self._borrow(coef, bad, w, x, theta)
            if self.som.done and not self._warned:
                self._warned = True
                warn(
                    f"LLM: {int(bad.sum())} of {q} units have an empty or too small Voronoi cell (fewer than "
                    f"{p} independent samples); they use the map of the nearest well-posed unit"
                )
        self.coef_ = coef

    def _borrow(self, coef: Tensor, bad: Tensor, w: Tensor, x: Tensor, theta: Tensor) -> Tensor:
        good = (~bad).nonzero().squeeze(-1)
        bad_idx = bad.nonzero().squeeze(-1)
        if good.numel() > 0:
            src = good[sq_distances(w[bad_idx][None], w[good][None])[0].argmin(-1)]
            borrowed, origin = coef[src], w[src]
        else:
            center = x.mean(0) if self.bias else torch.zeros_like(x[0])
            design = add_bias(x - center) if self.bias else x
            borrowed = lstsq(design, theta, what="LLM global fit").solution.expand(bad_idx.numel(), -1, -1)
            origin = center.expand(bad_idx.numel(), -1)
        if self.bias:
            # Re-centre the borrowed affine map b + B (x - origin) on the unit's own prototype.
            shift = torch.einsum("um,umn->un", w[bad_idx] - origin, borrowed[:, 1:])
            borrowed = torch.cat([(borrowed[:, 0] + shift)[:, None], borrowed[:, 1:]], dim=1)
        return coef.index_put((bad_idx,), borrowed)

    def _predict(self, x: Tensor) -> Tensor:
        win = self.som.winner(x)
        w = self.som.prototypes[0, win]
        design = add_bias(x - w) if self.bias else x
        return torch.einsum("bp,bpn->bn", design, self.coef_[win])
