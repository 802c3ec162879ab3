"""InputMetric: any local model on standardized, per-dimension rescaled inputs (an ARD input metric).

The local models measure closeness of positions with one isotropic Euclidean metric: RBFN and LMN widths,
LLM, KSOM and CP winner searches, LWR's kernel (which standardizes each coordinate but weighs them alike).
:class:`InputMetric` gives every one of them a diagonal metric without touching its code: it fits the
wrapped model on

    ``z = (x − μ) ⊙ w / s``

with μ and s the training inputs' mean and standard deviation per coordinate (``standardize=True``; μ = 0,
s = 1 otherwise) and ``w`` the per-dimension weights (``scale``), so that the wrapped model's distances are
``‖z − z'‖² = Σ_j w_j² (x_j − x'_j)² / s_j²``: automatic relevance determination (ARD) weights on the
coordinates. A large ``w_j`` makes coordinate j count more (a shorter length scale along it).

Which weights to use is an empirical question; :func:`select_input_scale` picks them on validation data by
coordinate search over a log grid of factors (each coordinate's weight in turn, repeated until no factor
lowers the validation MS). Models whose widths follow the data's spread (RBFN, LMN with the width rule; LWR
with ``bandwidth=None``, which divides by each coordinate's own standard deviation again) are invariant to a
common factor on all weights, and LWR is invariant to any weights unless its bandwidth is given: wrap
``LWR(bandwidth=h)``, whose bandwidth then reads in standardized units (``h`` = the factor on σ_j).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import torch
from torch import Tensor

from torchik import metrics
from torchik._checks import check_bool, check_data, check_int, check_number
from torchik.models.base import LocalModel
from torchik.models.gp import check_validation_pair

__all__ = ["InputMetric", "ScaleSelection", "select_input_scale"]

#: Factors on one coordinate's weight tried in each step of :func:`select_input_scale`.
DEFAULT_FACTORS = (0.25, 0.5, 2.0, 4.0)


def _check_scale(scale: Sequence[float] | None) -> tuple[float, ...] | None:
    if scale is None:
        return None
    if isinstance(scale, (str, bytes)) or not isinstance(scale, Sequence) or not scale:
        raise TypeError(f"InputMetric: scale must be None or a non-empty sequence of positive numbers, got {scale!r}")
    return tuple(check_number("InputMetric", "scale", v) for v in scale)


class InputMetric(LocalModel):
    """A local model fitted and queried on ``z = (x − μ) ⊙ w / s`` (see the module docstring).

    Args:
        model: The wrapped, unfitted model (any :class:`LocalModel`: RBFN, LMN, LLM, KSOM, LWR, CP, GP, MLP).
        scale: Per-dimension weights ``w`` (> 0), one per input coordinate; None weighs every coordinate 1.
        standardize: Centre and divide each coordinate by its training standard deviation before weighting.
        domain_factor: See ``LocalModel``; ``in_domain`` uses the wrapped model's anchors and distances in z
            units, with this factor (the wrapped model's own ``in_domain`` uses its own).

    Attributes:
        model: The wrapped model, fitted on z by ``fit``.
        offset_: μ. Shape ``[m]``.
        factor_: ``w / s`` per coordinate. Shape ``[m]``.

    Shape:
        ``forward``: ``[..., m] -> [..., n]``.

    Raises:
        TypeError: If ``model`` is not a LocalModel or ``scale`` not a sequence of numbers.
        ValueError: If a weight is not positive and finite; at ``fit``, if ``scale`` has not one weight per input
            coordinate.

    Example:
        >>> from torchik.models import RBFN
        >>> x = torch.rand(200, 2, dtype=torch.float64)
        >>> theta = torch.stack([x.sum(-1), (5 * x[:, 0]).sin()], dim=-1)
        >>> model = InputMetric(RBFN(20, seed=0), scale=(2.0, 0.5)).fit(x, theta)
        >>> model(x[:5]).shape
        torch.Size([5, 2])
    """

    def __init__(self, model: LocalModel, scale: Sequence[float] | None = None, *, standardize: bool = True,
                 domain_factor: float = 1.5) -> None:
        super().__init__(seed=None, domain_factor=domain_factor)
        if not isinstance(model, LocalModel) or isinstance(model, InputMetric):
            raise TypeError(f"InputMetric: model must be a LocalModel other than an InputMetric, got "
                            f"{type(model).__name__}")
        self.model = model
        self.scale = _check_scale(scale)
        self.standardize = check_bool("InputMetric", "standardize", standardize)
        self._fitting = False
        self.register_buffer("offset_", torch.empty(0))
        self.register_buffer("factor_", torch.empty(0))

    @property
    def max_steps(self) -> int:
        return self.model.max_steps

    def fit(self, x: Tensor, theta: Tensor, val: tuple[Tensor, Tensor] | None = None) -> "InputMetric":
        """Fit the wrapped model on the rescaled inputs (its own ``fit``, so its one-refit shortcuts apply).

        Args:
            x: Training positions. Shape ``[N, m]``.
            theta: Training joint angles. Shape ``[N, n]``.
            val: Optional validation pair ``(x_val [V, m], theta_val [V, n])``, rescaled and passed on to a
                wrapped model whose ``fit`` takes one (GP, MLP).

        Returns:
            self, fitted.

        Raises:
            ValueError: As the wrapped model's ``fit``, or if ``scale`` does not match the input width.
        """
        x, theta = self._check_training_data(x, theta)
        val = check_validation_pair("InputMetric", val, x, theta)
        # start() sets the transform; the wrapped model's own fit starts it, so start() must not.
        self._fitting = True
        try:
            self.start(x, theta)
        finally:
            self._fitting = False
        z = self._map(x)
        if val is None:
            self.model.fit(z, theta)
        else:
            self.model.fit(z, theta, val=(self._map(val[0].to(x.dtype)), val[1]))
        self._mark_fitted(x, theta.shape[-1])
        return self

    # ------------------------------------------------------------------ LocalModel hooks
    def _min_samples(self) -> int:
        return self.model._min_samples()

    def _buffer_dtype(self) -> torch.dtype:
        return self.factor_.dtype

    def _start(self, x: Tensor, theta: Tensor) -> None:
        m = x.shape[-1]
        if self.scale is not None and len(self.scale) != m:
            raise ValueError(f"InputMetric.fit: scale has {len(self.scale)} weights but x has {m} coordinates "
                             f"(x [N, {m}]); expected one weight per coordinate")
        weight = x.new_ones(m) if self.scale is None else torch.tensor(self.scale, dtype=x.dtype, device=x.device)
        if self.standardize:
            spread = x.std(0) if x.shape[0] > 1 else torch.ones_like(x[0])
            # A constant coordinate keeps unit spread: the standardization stays finite.
            spread = torch.where(spread > 0, spread, torch.ones_like(spread))
            self.offset_, self.factor_ = x.mean(0), weight / spread
        else:
            self.offset_, self.factor_ = x.new_zeros(m), weight
        if not self._fitting:
            self.model.start(self._map(x), theta)

    def _step(self, x: Tensor, theta: Tensor) -> bool:
        return self.model.step(self._map(x), theta)

    def _predict(self, x: Tensor) -> Tensor:
        return self.model(self._map(x))

    def _nearest_anchor_distance(self, x: Tensor, *, training: bool = False) -> Tensor:
        # The wrapped model's anchors and distances, in z units where it measures them (so no _anchors here).
        return self.model._nearest_anchor_distance(self._map(x), training=training)

    def _predict_options(self) -> dict:
        return {"scale": self.scale, "standardize": self.standardize}

    def _map(self, x: Tensor) -> Tensor:
        """``z = (x − μ) ⊙ w / s`` ``[B, m] -> [B, m]``."""
        return (x - self.offset_.to(x.dtype)) * self.factor_.to(x.dtype)


@dataclass(frozen=True)
class ScaleSelection:
    """The result of :func:`select_input_scale`.

    Attributes:
        scale: The selected weights ``w``, one per input coordinate.
        val_ms: The validation MS (rad²) of the model fitted with them.
        model: That fitted model (an :class:`InputMetric`).
        trials: ``(weights, validation MS)`` of every fit tried, in order.
    """

    scale: tuple[float, ...]
    val_ms: float
    model: InputMetric
    trials: tuple[tuple[tuple[float, ...], float], ...]


def _as_splits(owner: str, name: str, value) -> list[Tensor]:
    if isinstance(value, Tensor):
        return [value]
    if isinstance(value, (list, tuple)) and value and all(isinstance(v, Tensor) for v in value):
        return list(value)
    raise TypeError(f"{owner}: {name} must be a tensor or a non-empty sequence of tensors (one per re-split), "
                    f"got {type(value).__name__}")


def select_input_scale(build: Callable[[], LocalModel], x, theta, x_val, theta_val, *,
                       factors: Sequence[float] = DEFAULT_FACTORS, rounds: int = 3,
                       start: Sequence[float] | None = None, standardize: bool = True) -> ScaleSelection:
    """Choose per-dimension input weights on validation data by coordinate search.

    From ``start`` (all ones by default), each round visits the coordinates in order and, for each, fits
    ``InputMetric(build(), w')`` for every ``w'`` that multiplies that coordinate's current weight by one of
    ``factors``; the weights with the least validation MS (mean of the per-joint MSE) are kept before the
    next coordinate. The search stops after a round that changed nothing, or after ``rounds`` rounds. A trial
    that fails to fit (a ``ValueError``, e.g. too few samples in a cell) counts as infinitely bad.

    Given several re-splits (sequences of tensors, one per split), every trial is fitted on each split's
    training data and scored by the mean of the splits' validation MS, which makes the choice less dependent on
    one split.

    Args:
        build: Returns a fresh, unfitted model with fixed hyper-parameters (and seed), e.g.
            ``lambda: RBFN(100, seed=0)``.
        x: Training positions. Shape ``[N, m]``, or a sequence of such tensors (one per re-split).
        theta: Training joint angles. Shape ``[N, n]`` (or a sequence, as ``x``).
        x_val: Validation positions. Shape ``[V, m]`` (or a sequence, as ``x``).
        theta_val: Validation joint angles. Shape ``[V, n]`` (or a sequence, as ``x``).
        factors: Multipliers (> 0, none equal to 1) tried on one weight at a time.
        rounds: Most passes over the coordinates.
        start: Initial weights (one per coordinate); None for all ones.
        standardize: See :class:`InputMetric`.

    Returns:
        The selected weights, their (mean) validation MS, the model fitted with them on the first split and every
        trial.

    Raises:
        TypeError: If ``build`` is not callable or does not return a LocalModel.
        ValueError: On bad data, factors or rounds, or if no trial could be fitted.
    """
    owner = "select_input_scale"
    if not callable(build) or isinstance(build, torch.nn.Module):
        raise TypeError(f"{owner}: build must be a callable returning an unfitted model (e.g. lambda: RBFN(50, "
                        f"seed=0)), got {type(build).__name__}")
    splits = [_as_splits(owner, n, v) for n, v in (("x", x), ("theta", theta), ("x_val", x_val),
                                                     ("theta_val", theta_val))]
    if len({len(v) for v in splits}) != 1:
        raise ValueError(f"{owner}: x, theta, x_val and theta_val must hold the same number of re-splits, got "
                         f"{[len(v) for v in splits]}")
    splits = list(zip(*splits))
    for xs, ts, xv, tv in splits:
        check_data(owner, "x", xs)
        check_data(owner, "theta", ts)
        check_validation_pair(owner, (xv, tv), xs, ts)
    if isinstance(factors, (str, bytes)) or not isinstance(factors, Sequence) or not factors:
        raise TypeError(f"{owner}: factors must be a non-empty sequence of positive numbers, got {factors!r}")
    factors = tuple(check_number(owner, "factors", f) for f in factors)
    if any(f == 1.0 for f in factors):
        raise ValueError(f"{owner}: factors must not contain 1 (the current weight is always kept), got {factors}")
    rounds = check_int(owner, "rounds", rounds)
    m = splits[0][0].shape[-1]
    weights = (1.0,) * m if start is None else _check_scale(start)
    if len(weights) != m:
        raise ValueError(f"{owner}: start has {len(weights)} weights but x has {m} coordinates; expected {m}")

    trials: list[tuple[tuple[float, ...], float]] = []

    def score(w: tuple[float, ...]) -> tuple[float, InputMetric]:
        total, first = 0.0, None
        for xs, ts, xv, tv in splits:
            inner = build()
            if not isinstance(inner, LocalModel):
                raise TypeError(f"{owner}: build must return a LocalModel, got {type(inner).__name__}")
            model = InputMetric(inner, w, standardize=standardize)
            try:
                model.fit(xs, ts)
                with torch.no_grad():
                    total += float(metrics.selection_metric(metrics.joint_mse(model(xv), tv.to(xs.dtype))))
            except ValueError:
                total = math.inf
            first = model if first is None else first
            if not math.isfinite(total):
                break
        ms = total / len(splits) if math.isfinite(total) else math.inf
        trials.append((w, ms))
        return ms, first

    best_ms, best_model = score(weights)
    for _ in range(rounds):
        changed = False
        for j in range(m):
            current = weights
            for f in factors:
                w = tuple(v * f if i == j else v for i, v in enumerate(current))
                ms, model = score(w)
                # Strict improvement only: a tie keeps the weights found first.
                if ms < best_ms:
                    weights, best_ms, best_model, changed = w, ms, model, True
        if not changed:
            break
    if not math.isfinite(best_ms):
        raise ValueError(f"{owner}: no trial could be fitted ({len(trials)} tried); check the model's hyper-parameters")
    return ScaleSelection(scale=weights, val_ms=best_ms, model=best_model, trials=tuple(trials))
