"""CP: counterpropagation through a SOM trained on ``[x; theta]``, study §5."""

from __future__ import annotations

from torch import Tensor

from torchik.models._som_model import SOMModel
from torchik.quantizers.som import SOMSchedule, sq_distances

__all__ = ["CP"]


class CP(SOMModel):
    """Counterpropagation network: a SOM on the augmented vectors ``[x; theta]`` read out by its x-part.

    The map is trained on ``[x; theta]`` (each part scaled by one scalar, see
    ``torchik.models._som_model``). A query's winner is found by the x-part alone and its theta-part is the
    prediction (study §5)::

        i* = argmin_i ||x - w_i^x||,     theta = w_i*^theta.

    The prediction is piecewise constant, so its gradient with respect to ``x`` is zero.

    Args:
        grid: SOM grid ``(P1, P2)``; the study selected 121 units (planar), 256 (PUMA 560), 169 (HP6).
        schedule: The SOM's training schedule (``torchik.quantizers.SOMSchedule``: epochs, learning rate,
            neighbourhood, mode); None means its defaults (50 online epochs).
        seed: Seed of the model's generator; None draws one.
        domain_factor: See ``LocalModel.in_domain``.

    Attributes:
        som: The trained map, in scaled units; ``prototypes`` gives them in original units ``[Q, m + n]``.

    Shape:
        - fit: ``x [N, m]``, ``theta [N, n]`` with ``N >= Q``.
        - forward: ``x [..., m] -> theta [..., n]``.

    Example:
        >>> import torch
        >>> x = torch.rand(400, 2, dtype=torch.float64)
        >>> model = CP((6, 6), schedule=SOMSchedule(epochs=5), seed=0).fit(x, 2 * x)
        >>> model(x).shape
        torch.Size([400, 2])
    """

    _augmented = True

    def __init__(
        self,
        grid: tuple[int, int] = (12, 12),
        *,
        schedule: SOMSchedule | None = None,
        seed: int | None = None,
        domain_factor: float = 1.5,
    ) -> None:
        super().__init__(
            grid, schedule=schedule, seed=seed, domain_factor=domain_factor,
        )

    def _predict(self, x: Tensor) -> Tensor:
        m = x.shape[-1]
        protos = self.prototypes
        win = sq_distances(x[None], protos[None, :, :m])[0].argmin(-1)
        out = protos[win, m:]
        if x.requires_grad:
            # Keep the output in the autograd graph of x (with its true, zero, derivative).
            out = out + 0.0 * x.sum(-1, keepdim=True)
        return out
