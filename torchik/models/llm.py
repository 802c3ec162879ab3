"""LLM: the local linear mapping (Walter and Ritter's SOM with one linear model per unit), study §5."""

from __future__ import annotations

import torch
from torch import Tensor

from torchik._checks import check_bool, check_int, warn
from torchik.linalg import add_bias, lstsq, lstsq_blocks, offset_scale, quadratic_features
from torchik.models._som_model import SOMModel
from torchik.quantizers.som import SOMSchedule, sq_distances

__all__ = ["LLM", "local_design"]

# Elements of one block of the units' [Q, B, p] cell designs (32 MB in float64).
_BLOCK_ELEMENTS = 1 << 22


def local_design(d: Tensor, degree: int) -> Tensor:
    """The local map's design ``[1; d]`` (degree 1) or ``[1; d; quadratic_features(d)]`` (degree 2).

    Args:
        d: Offsets from the unit's prototype. Shape ``[..., m]``.
        degree: 1 or 2.

    Returns:
        The design rows. Shape ``[..., 1 + m]`` or ``[..., 1 + m + m (m + 1) / 2]``.
    """
    a = add_bias(d)
    return a if degree == 1 else torch.cat([a, quadratic_features(d)], dim=-1)


def check_degree(owner: str, degree: object, bias: bool) -> int:
    """The local maps' degree, 1 or 2 (2 needs the affine form ``bias=True``)."""
    degree = check_int(owner, "degree", degree)
    if degree not in (1, 2):
        raise ValueError(f"{owner}: degree must be 1 (affine local maps) or 2 (quadratic), got {degree}")
    if degree == 2 and not bias:
        raise ValueError(f"{owner}: degree=2 needs bias=True (quadratic terms of x − w_i extend the affine map)")
    return degree


class LLM(SOMModel):
    """Local linear mapping: a SOM quantizes the input space and each unit holds its own linear map.

    A SOM with ``Q = P1 * P2`` units is trained on the positions ``x``. Unit ``i`` owns a coefficient
    matrix ``A_i`` fitted by least squares on the samples of its Voronoi cell, and a query is answered by
    its winner ``i* = argmin_i ||x - w_i||``::

        theta = A_i* [1; x - w_i*]      (bias=True, the default: an affine map centred on the prototype)
        theta = A_i* x                  (bias=False: the study's equation, no constant term)

    (study §5, "Known issue": torchik fits affine local maps by default.) With ``degree=2`` (beyond the study)
    each map also has the quadratic terms of ``d = x - w_i`` (``d_j d_k``, ``j <= k``)::

        theta = A_i* [1; d; d_1², d_1 d_2, ..., d_m²]

    which needs ``1 + m + m (m + 1) / 2`` independent samples in a cell (6 for m = 2, 10 for m = 3). A unit
    whose cell has fewer keeps its affine map (fitted, or borrowed as below) with zero quadratic terms,
    and a ``RuntimeWarning`` counts such units. The quadratic fit is solved on offsets divided by one
    scale (the root mean squared distance of the samples to their winners), which changes no
    well-posed solution but keeps the Gram matrices well scaled. All ``Q`` cell problems are solved
    in one batched weighted least-squares call (0/1 weights). ``step`` refits the maps after every SOM epoch,
    ``fit`` once, after the last.
    A unit whose cell is empty or too small (fewer samples than coefficients, or collinear samples) has no
    well-posed fit: it takes the map of the nearest unit (in input space) whose fit is well posed,
    re-centred on its own prototype, or the global fit if there is none; a ``RuntimeWarning`` says so once,
    for the final map (cells of the early, still contracted maps are often empty, which is expected).

    Args:
        grid: SOM grid ``(P1, P2)``; the study selected 121 units (planar) and 64 (PUMA 560, HP6).
        bias: Fit affine maps ``A_i [1; x - w_i]`` (True) or the study's linear ``A_i x`` (False).
        degree: 1 (affine or linear maps, the study's) or 2 (quadratic terms added; needs ``bias=True``).
        schedule: The SOM's training schedule (``torchik.quantizers.SOMSchedule``: epochs, learning rate,
            neighbourhood, mode); None means its defaults (50 online epochs).
        seed: Seed of the model's generator (SOM initialization and sample order); None draws one.
        domain_factor: See ``LocalModel.in_domain``.

    Attributes:
        som: The trained map; ``som.prototypes`` ``[Q, m]`` are the ``in_domain`` anchors.
        coef_: The units' maps ``A_i``. Shape ``[Q, 1 + m, n]`` (bias), ``[Q, m, n]`` (no bias) or
            ``[Q, 1 + m + m (m + 1) / 2, n]`` (degree 2).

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
        degree: int = 1,
        schedule: SOMSchedule | None = None,
        seed: int | None = None,
        domain_factor: float = 1.5,
    ) -> None:
        check_bool("LLM", "bias", bias)
        degree = check_degree("LLM", degree, bias)
        super().__init__(
            grid, schedule=schedule, seed=seed, domain_factor=domain_factor,
        )
        self.bias = bias
        self.degree = degree
        self._warned = False
        self.register_buffer("coef_", torch.empty(0))

    def _model_options(self) -> tuple:
        return (self.bias, self.degree)

    def _predict_options(self) -> dict:
        return {"bias": self.bias, "degree": self.degree}

    def _refit(self, x: Tensor, theta: Tensor) -> None:
        w = self.som.prototypes[0].to(x.dtype)
        q = w.shape[0]
        win = self.som.winner(x)
        final = self.som.done and not self._warned
        # Offsets in units of a power of two near the data's spread (offset_scale), so the cells' rank tests do
        # not depend on the input unit; the slopes are scaled back exactly.
        s = offset_scale(x) if self.bias else 1.0
        design = (lambda d: add_bias(d / s)) if self.bias else None
        coef, bad = self._cell_fits(x, theta, w, win, design)
        if self.bias:
            coef = torch.cat([coef[:, :1], coef[:, 1:] / s], dim=1)
        p = coef.shape[1]
        messages = []
        if bool(bad.any()):
            coef = self._borrow(coef, bad, w, x, theta)
            messages.append(
                f"LLM: {int(bad.sum())} of {q} units have an empty or too small Voronoi cell (fewer than "
                f"{p} independent samples); they use the map of the nearest well-posed unit"
            )
        if self.degree == 2:
            # Offsets in units of their root mean square (one scalar), then the coefficients scaled back.
            scale = (x - w[win]).pow(2).sum(-1).mean().sqrt()
            scale = torch.where(scale > 0, scale, torch.ones_like(scale))
            quad, bad2 = self._cell_fits(x, theta, w, win, lambda d: local_design(d / scale, 2))
            m = x.shape[1]
            powers = torch.cat([x.new_zeros(1), x.new_ones(m), x.new_full((m * (m + 1) // 2,), 2.0)])
            quad = quad / scale.pow(powers)[None, :, None]
            affine = torch.cat([coef, coef.new_zeros(q, quad.shape[1] - p, coef.shape[2])], dim=1)
            coef = torch.where(bad2[:, None, None], affine, quad)
            if bool(bad2.any()):
                messages.append(
                    f"LLM: {int(bad2.sum())} of {q} units have fewer than {quad.shape[1]} independent samples "
                    "for a quadratic map; they keep their affine map"
                )
        if final and messages:
            self._warned = True
            for message in messages:
                warn(message)
        self.coef_ = coef

    def _cell_fits(self, x: Tensor, theta: Tensor, w: Tensor, win: Tensor, design) -> tuple[Tensor, Tensor]:
        """Every unit's least-squares map on its own cell; ``design(d)`` of the offsets (None: the plain x)."""
        q = w.shape[0]
        units = torch.arange(q, device=x.device)[:, None]
        p = design(x[:1] - w[:1]).shape[-1] if design is not None else x.shape[1]

        def cells(s: int, e: int) -> tuple[Tensor, Tensor, Tensor]:
            # Every unit's problem over a block of samples, with 0/1 weights selecting its own cell.
            xb = x[s:e]
            a = design(xb[None] - w[:, None]) if design is not None else xb.expand(q, *xb.shape)
            return a, theta[s:e].expand(q, -1, -1), (win[None, s:e] == units).to(x.dtype)

        # Blocks of samples keep the [Q, B, p] designs bounded; one block at the study's sizes.
        rows = x.shape[0] if x.shape[0] * q * p <= _BLOCK_ELEMENTS else max(1, _BLOCK_ELEMENTS // (q * p))
        blocks = (cells(s, min(s + rows, x.shape[0])) for s in range(0, x.shape[0], rows))
        return lstsq_blocks(blocks, warn=False, what="LLM cell")

    def _borrow(self, coef: Tensor, bad: Tensor, w: Tensor, x: Tensor, theta: Tensor) -> Tensor:
        good = (~bad).nonzero().squeeze(-1)
        bad_idx = bad.nonzero().squeeze(-1)
        if good.numel() > 0:
            src = good[sq_distances(w[bad_idx][None], w[good][None])[0].argmin(-1)]
            borrowed, origin = coef[src], w[src]
        else:
            center = x.mean(0) if self.bias else torch.zeros_like(x[0])
            s = offset_scale(x) if self.bias else 1.0
            design = add_bias((x - center) / s) if self.bias else x
            borrowed = lstsq(design, theta, what="LLM global fit").solution
            if self.bias:
                borrowed = torch.cat([borrowed[:1], borrowed[1:] / s])
            borrowed = borrowed.expand(bad_idx.numel(), -1, -1)
            origin = center.expand(bad_idx.numel(), -1)
        if self.bias:
            # Re-centre the borrowed affine map b + B (x - origin) on the unit's own prototype.
            shift = torch.einsum("um,umn->un", w[bad_idx] - origin, borrowed[:, 1:])
            borrowed = torch.cat([(borrowed[:, 0] + shift)[:, None], borrowed[:, 1:]], dim=1)
        return coef.index_put((bad_idx,), borrowed)

    def _predict(self, x: Tensor) -> Tensor:
        win = self.som.winner(x)
        w = self.som.prototypes[0, win]
        design = local_design(x - w, self.degree) if self.bias else x
        if design.shape[-1] != self.coef_.shape[1]:
            raise ValueError(
                f"LLM: the maps were fitted with {self.coef_.shape[1]} coefficients per joint, but degree="
                f"{self.degree}, bias={self.bias} needs {design.shape[-1]}: refit after changing degree or bias"
            )
        return torch.einsum("bp,bpn->bn", design, self.coef_[win])
