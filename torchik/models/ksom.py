"""KSOM: local linear mapping over the K nearest units of a SOM trained on ``[x; theta]``, study §5."""

from __future__ import annotations

import torch
from torch import Tensor

from torchik._checks import check_bool, check_int
from torchik.linalg import lstsq, quadratic_features
from torchik.models._som_model import SOMModel
from torchik.models.llm import check_degree
from torchik.quantizers.som import SOMSchedule, sq_distances

__all__ = ["KSOM"]


class KSOM(SOMModel):
    """Local linear mapping over K winners: a lazy linear fit to the K prototypes nearest to each query.

    A SOM is trained on the augmented vectors ``[x; theta]`` (each part scaled by one scalar, see
    ``torchik.models._som_model``); nothing is stored per unit. For a query ``x`` the ``k`` units whose
    x-parts ``w_x`` are nearest are taken, and ``theta`` is predicted by the least-squares map through their
    pairs ``(w_x, w_theta)`` (study §5, ``M = W_out W_inᵀ (W_in W_inᵀ)⁻¹``)::

        theta = mean(w_theta) + M (x - mean(w_x))     (bias=True, the default: the affine fit θ = M [1; x])
        theta = M x                                   (bias=False: the study's equation)

    Centring on the neighbours' means is the affine least-squares fit itself, written so that it stays
    sensible when it is rank deficient: with ``k < m + 1`` (affine) or ``k < m`` (linear) prototypes, or
    collinear ones, ``M`` is the minimum-norm solution (``torchik.linalg.lstsq``), so ``k = 1`` predicts
    the nearest prototype's ``theta`` and ``k = 2`` interpolates along the line through two prototypes.
    All queries are solved in one batched least-squares call.

    With ``degree=2`` (beyond the study) the local map also has the quadratic terms of the offsets
    ``d_j = w_x,j − x`` of the neighbours from the query: ``theta`` is the value at ``d = 0`` of the
    least-squares fit ``θ ≈ b + Aᵀ d + Cᵀ q(d)``, ``q(d)`` the monomials ``d_a d_b`` (``a <= b``), with the
    intercept b unpenalized as above (features and targets centred on the neighbours' means) and the
    offsets divided by their root mean square per query (no well-posed solution changes). That needs
    ``k >= 1 + m + m (m + 1) / 2`` neighbours (6 for m = 2, 10 for m = 3) in general position; with fewer,
    the coefficients are the minimum-norm least-squares solution, as for the affine map.

    Args:
        grid: SOM grid ``(P1, P2)``; the study selected 529 units / K = 100 (planar), 121 / 4 (PUMA 560)
            and 36 / 16 (HP6).
        k: Number of nearest units per query, ``1 <= k <= P1 * P2``. Settable after fit, so that several
            values can be evaluated on one trained map.
        bias: Fit the affine map (True) or the study's linear ``theta = M x`` (False).
        degree: 1 (affine or linear map, the study's) or 2 (quadratic terms added; needs ``bias=True``).
            Nothing is fitted per degree, so it can be changed after fit, like ``k``.
        schedule: The SOM's training schedule (``torchik.quantizers.SOMSchedule``: epochs, learning rate,
            neighbourhood, mode); None means its defaults (50 online epochs).
        seed: Seed of the model's generator; None draws one.
        domain_factor: See ``LocalModel.in_domain``.

    Attributes:
        som: The trained map, in scaled units; ``prototypes`` gives them in original units ``[Q, m + n]``.

    Shape:
        - fit: ``x [N, m]``, ``theta [N, n]`` with ``N >= Q``.
        - forward: ``x [..., m] -> theta [..., n]``.

    Raises:
        ValueError: If ``k`` is not in ``1 .. P1 * P2``.

    Example:
        >>> x = torch.rand(400, 2, dtype=torch.float64)
        >>> theta = x @ torch.tensor([[1.0, 2.0], [3.0, -1.0]], dtype=torch.float64) + 0.5
        >>> model = KSOM((5, 5), k=6, schedule=SOMSchedule(epochs=5), seed=0).fit(x, theta)
        >>> bool(torch.allclose(model(x), theta))
        True
    """

    _augmented = True

    def __init__(
        self,
        grid: tuple[int, int] = (10, 10),
        k: int = 8,
        *,
        bias: bool = True,
        degree: int = 1,
        schedule: SOMSchedule | None = None,
        seed: int | None = None,
        domain_factor: float = 1.5,
    ) -> None:
        check_bool("KSOM", "bias", bias)
        super().__init__(
            grid, schedule=schedule, seed=seed, domain_factor=domain_factor,
        )
        self.bias = bias
        self.degree = degree
        self.k = k

    @property
    def degree(self) -> int:
        """Degree of each query's local map, 1 (affine or linear) or 2 (quadratic, needs ``bias=True``)."""
        return self._degree

    @degree.setter
    def degree(self, value: int) -> None:
        self._degree = check_degree("KSOM", value, self.bias)

    @property
    def k(self) -> int:
        """Number of nearest units each query's map is fitted to."""
        return self._k

    @k.setter
    def k(self, value: int) -> None:
        value = check_int("KSOM", "k", value)
        if value > self.som.num_units:
            raise ValueError(f"KSOM: k must be <= the number of units {self.som.num_units} (grid {self.grid}), got {value}")
        self._k = value

    def _model_options(self) -> tuple:
        return (self.bias, self.degree)

    def _predict_options(self) -> dict:
        return {"bias": self.bias, "k": self.k, "degree": self.degree}

    def set_extra_state(self, state: dict) -> None:
        # Not compared with this instance's grid: the map adopts its saved grid after this (submodules load
        # after their parent), and the saved k fits the saved grid.
        self.bias = check_bool("KSOM", "bias", state["bias"])
        self._k = check_int("KSOM", "k", state["k"])
        # A state saved before degree existed holds affine (or linear) maps.
        self.degree = check_degree("KSOM", state.get("degree", 1), self.bias)

    def _predict(self, x: Tensor) -> Tensor:
        m = x.shape[-1]
        protos = self.prototypes
        px, pt = protos[:, :m], protos[:, m:]
        idx = sq_distances(x[None], px[None])[0].topk(self.k, dim=-1, largest=False).indices
        nx, nt = px[idx], pt[idx]
        if self.degree == 2:
            return self._predict_quadratic(x, nx, nt)
        # A system that is rank deficient by construction (too few neighbours) is documented, not warned.
        warn = self.k > m if self.bias else self.k >= m
        if self.bias:
            mx, mt = nx.mean(1), nt.mean(1)
            coef = lstsq(nx - mx[:, None], nt - mt[:, None], warn=warn, what="KSOM query").solution
            return mt + ((x - mx)[:, None, :] @ coef)[:, 0]
        coef = lstsq(nx, nt, warn=warn, what="KSOM query").solution
        return (x[:, None, :] @ coef)[:, 0]

    def _predict_quadratic(self, x: Tensor, nx: Tensor, nt: Tensor) -> Tensor:
        """Value at the query of the quadratic fit through the neighbours ``nx [B, k, m]``, ``nt [B, k, n]``."""
        m = x.shape[-1]
        d = nx - x[:, None, :]
        scale = d.pow(2).sum(-1).mean(-1).sqrt()
        d = d / torch.where(scale > 0, scale, torch.ones_like(scale))[:, None, None]
        f = torch.cat([d, quadratic_features(d)], dim=-1)
        fm, mt = f.mean(1), nt.mean(1)
        warn = self.k > f.shape[-1]  # fewer neighbours than coefficients is documented, not warned
        coef = lstsq(f - fm[:, None], nt - mt[:, None], warn=warn, what="KSOM query").solution
        # The fit's value at d = 0, where every feature is 0.
        return mt - (fm[:, None, :] @ coef)[:, 0]
