"""What the three SOM-based models (LLM, KSOM, CP) share: the map, its training steps and batched runs.

A step is one SOM epoch followed by the model's closed-form refit (``_refit``). ``fit_ensemble`` trains the
maps of several models as one batched SOM (``SOM.run_together``), each with its model's generator, so the
result equals fitting every model on its own.

Models whose map lives on the augmented vectors ``[x; theta]`` (KSOM, CP) train it on a scaled copy: each
part is centred and divided by one scalar, its root-mean-square column standard deviation. Positions in
metres (spread ~0.1 m) next to angles in radians (spread ~1 rad) would otherwise leave the x-part out of
the quantization, and the x-part alone is what later finds the winners. One scalar per part (not per
column) keeps the geometry of each part, so nearest units by the x-part are the same in scaled and in
original units.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Sequence

import torch
from torch import Tensor

from torchik.models.base import LocalModel
from torchik.quantizers.som import SOM, SOMSchedule

__all__ = ["SOMModel"]


class SOMModel(LocalModel):
    """Base of the SOM-based local models; see the module docstring.

    Args:
        grid: SOM grid ``(P1, P2)``.
        schedule: The SOM's training schedule (``torchik.quantizers.SOMSchedule``, or a dict of its fields);
            None means its defaults.
        seed: Seed of the model's generator (SOM initialization and sample order).
        domain_factor: See ``LocalModel``.
    """

    #: True when the map is trained on ``[x; theta]`` rather than on ``x``.
    _augmented: bool = False

    def __init__(
        self,
        grid: tuple[int, int],
        *,
        schedule: SOMSchedule | None = None,
        seed: int | None = None,
        domain_factor: float = 1.5,
    ) -> None:
        super().__init__(seed=seed, domain_factor=domain_factor)
        if isinstance(schedule, Mapping):
            schedule = SOMSchedule(**schedule)  # the fields of a schedule, as a checkpoint's record stores them
        self.som = SOM(grid, schedule=schedule)
        if self._augmented:
            self.register_buffer("center_", torch.empty(0))
            self.register_buffer("scale_", torch.empty(0))

    @property
    def max_steps(self) -> int:
        return self.som.epochs

    @property
    def grid(self) -> tuple[int, int]:
        return self.som.grid

    @property
    def schedule(self) -> SOMSchedule:
        return self.som.schedule

    def _min_samples(self) -> int:
        return self.som.num_units

    @property
    def prototypes(self) -> Tensor:
        """The SOM's prototypes in original units: ``[Q, m]`` (LLM) or ``[Q, m + n]`` (``[x; theta]``)."""
        w = self.som.prototypes[0]
        return w * self.scale_ + self.center_ if self._augmented else w

    # ------------------------------------------------------------------ training
    def fit(self, x: Tensor, theta: Tensor) -> "SOMModel":
        """Fit the model: all SOM epochs, then one closed-form refit (``fit_ensemble`` of this model alone).

        The result equals ``start`` followed by ``step`` until it returns True; ``step`` refits after every
        epoch, which only loops that evaluate the model after every epoch need.

        Args:
            x: End-effector positions. Shape ``[N, m]``.
            theta: Joint angles. Shape ``[N, n]``.

        Returns:
            self, fitted.

        Raises:
            ValueError: On mismatched shapes, NaN or inf, or fewer samples than units.
        """
        return type(self).fit_ensemble([self], [x], [theta])[0]

    def _som_data(self, x: Tensor, theta: Tensor) -> Tensor:
        if not self._augmented:
            return x
        return (torch.cat([x, theta], dim=-1) - self.center_) / self.scale_

    def _fit_scaling(self, x: Tensor, theta: Tensor) -> None:
        parts = []
        for t in (x, theta):
            s = t.var(dim=0, unbiased=False).mean().sqrt() if t.shape[0] > 1 else t.new_zeros(())
            s = torch.where(s > 0, s, torch.ones_like(s))
            parts.append(s.expand(t.shape[-1]))
        self.center_ = torch.cat([x.mean(0), theta.mean(0)])
        self.scale_ = torch.cat(parts).clone()

    def _start(self, x: Tensor, theta: Tensor) -> None:
        if self._augmented:
            self._fit_scaling(x, theta)
        self._warned = False
        self.som.start(self._som_data(x, theta), generator=self._generator)

    def _step(self, x: Tensor, theta: Tensor) -> bool:
        # After the last epoch (e.g. once fit_ensemble has trained the map) a step only refits.
        if not self.som.done:
            self.som.step(self._som_data(x, theta))
        self._refit(x, theta)
        return self.som.done

    def _refit(self, x: Tensor, theta: Tensor) -> None:
        """Closed-form part of a step; models without per-unit state do nothing."""

    def _anchors(self) -> Tensor:
        return self.prototypes[:, : self.in_features] if self._augmented else self.som.prototypes[0]

    def _options(self) -> tuple:
        return (type(self), self.som.grid, self.som.schedule, self._model_options())

    def _model_options(self) -> tuple:
        return ()

    @classmethod
    def fit_ensemble(
        cls, models: Sequence["SOMModel"], xs: Sequence[Tensor], thetas: Sequence[Tensor]
    ) -> list["SOMModel"]:
        """Fit several models, training all their SOMs as one batched map (see ``LocalModel.fit_ensemble``).

        Each map keeps its model's own generator, so the result equals fitting each model alone with its
        seed. Data sets of different sizes or dtypes are trained one after another.

        Args:
            models: Unfitted models of this class with equal hyper-parameters (seeds may differ).
            xs: One position tensor per model. Shape ``[N, m]`` each.
            thetas: One joint-angle tensor per model. Shape ``[N, n]`` each.

        Returns:
            The fitted models, in order.

        Raises:
            ValueError: On mismatched lengths, a model of another class or other hyper-parameters.
        """
        if not (len(models) == len(xs) == len(thetas)):
            raise ValueError(
                f"{cls.__name__}.fit_ensemble: got {len(models)} models, {len(xs)} x and {len(thetas)} theta tensors"
            )
        for mdl in models:
            if not isinstance(mdl, cls) or mdl._options() != models[0]._options():
                raise ValueError(
                    f"{cls.__name__}.fit_ensemble: all models must be {cls.__name__} with equal hyper-parameters"
                )
        for mdl, x, t in zip(models, xs, thetas):
            mdl.start(x, t)
        data = [mdl._som_data(*mdl._check_training_data(x, t)) for mdl, x, t in zip(models, xs, thetas)]
        SOM.run_together([mdl.som for mdl in models], data)
        for mdl, x, t in zip(models, xs, thetas):
            mdl.step(x, t)
        return list(models)
