"""The common interface of torchik's local models.

A local model learns the inverse kinematic map ``theta = f⁻¹(x)`` from samples ``(x, theta)``. Training is
a sequence of *steps*: one K-means iteration or one SOM epoch followed by the closed-form least-squares
refit of the local maps (lazy models such as LWR finish in one step). ``fit`` runs ``start`` and then
``step`` until the model reports convergence or ``max_steps`` is reached; a training loop that wants to log
after every epoch calls ``start`` and ``step`` itself.

Everything a model learns is a registered buffer, so ``state_dict`` / ``load_state_dict`` round-trips a
fitted model into a fresh, unfitted instance (buffers whose shape depends on the data are resized on
load), ``.to(device, dtype)`` moves it, and ``torch.load(..., weights_only=True)`` reads a saved state.
"""

from __future__ import annotations

import math
from typing import Sequence

import torch
from torch import Tensor, nn

from torchik._state import adopt_saved_buffers
from torchik.exceptions import NotFittedError

__all__ = ["LocalModel", "check_finite", "check_positive_int"]


def check_finite(name: str, owner: str, t: Tensor) -> None:
    """Raise ``ValueError`` if ``t`` holds NaN or inf."""
    if not bool(torch.isfinite(t).all()):
        raise ValueError(f"{owner}: {name} contains NaN or inf; expected finite values")


def check_positive_int(owner: str, name: str, value: object, *, minimum: int = 1) -> int:
    """Validate an integer hyper-parameter at construction time."""
    if isinstance(value, bool) or not isinstance(value, int):
        raise TypeError(f"{owner}: {name} must be an int, got {type(value).__name__}")
    if value < minimum:
        raise ValueError(f"{owner}: {name} must be >= {minimum}, got {value}")
    return value


class LocalModel(nn.Module):
    """Base class of the local models (RBFN, LMN, LLM, KSOM, LWR, CP).

    Subclasses implement ``_start`` (initialization from the training data), ``_step`` (one training step
    ending with the closed-form refit; returns True when converged), ``_predict`` (``[B, m] -> [B, n]`` in
    the model's dtype, no Python loop over queries) and ``_anchors`` (points of the input space that the
    model covers: prototypes, centres or stored samples, used by ``in_domain``).

    Args:
        seed: Seed of the model's own ``torch.Generator`` (prototype initialization, sample order). None
            draws a fresh seed.
        domain_factor: ``in_domain`` accepts a query whose distance to the nearest anchor is at most
            ``domain_factor`` times the largest such distance over the training inputs.

    Attributes:
        in_features: Input width ``m`` (task-space dimension), set by ``fit``.
        out_features: Output width ``n`` (number of joints), set by ``fit``.
        domain_radius: The learned ``in_domain`` threshold (a scalar buffer).
    """

    #: True when the model's anchors are the training inputs themselves (LWR), so a training sample's own
    #: distance (zero) is excluded when the domain radius is learned.
    _anchors_are_samples: bool = False

    def __init__(self, *, seed: int | None = None, domain_factor: float = 1.5) -> None:
        super().__init__()
        if seed is not None and (isinstance(seed, bool) or not isinstance(seed, int)):
            raise TypeError(f"{type(self).__name__}: seed must be an int or None, got {type(seed).__name__}")
        if not (isinstance(domain_factor, (int, float)) and math.isfinite(domain_factor) and domain_factor > 0):
            raise ValueError(f"{type(self).__name__}: domain_factor must be a positive number, got {domain_factor!r}")
        self.seed = seed
        self.domain_factor = float(domain_factor)
        self._generator: torch.Generator | None = None
        self.register_buffer("_features", torch.zeros(2, dtype=torch.long))
        self.register_buffer("domain_radius", torch.zeros(()))

    # ------------------------------------------------------------------ public API
    @property
    def is_fitted(self) -> bool:
        """True once ``fit`` (or ``start`` and one ``step``) has run or a fitted state was loaded."""
        return bool(self._features[0] > 0)

    @property
    def in_features(self) -> int:
        return int(self._features[0])

    @property
    def out_features(self) -> int:
        return int(self._features[1])

    @property
    def max_steps(self) -> int:
        """Number of steps ``fit`` runs at most (epochs or iterations)."""
        return 1

    def fit(self, x: Tensor, theta: Tensor) -> "LocalModel":
        """Fit the model to samples of the inverse kinematic map.

        Args:
            x: End-effector positions. Shape ``[N, m]``.
            theta: Joint angles. Shape ``[N, n]``.

        Returns:
            self, fitted.

        Raises:
            ValueError: On mismatched shapes, NaN or inf, or too few samples for the hyper-parameters.
        """
        self.start(x, theta)
        for _ in range(self.max_steps):
            if self.step(x, theta):
                break
        return self

    def start(self, x: Tensor, theta: Tensor) -> "LocalModel":
        """Initialize training on ``(x, theta)`` (prototypes from random samples, the model's generator).

        Args:
            x: End-effector positions. Shape ``[N, m]``.
            theta: Joint angles. Shape ``[N, n]``.

        Returns:
            self, ready for ``step``.
        """
        x, theta = self._check_training_data(x, theta)
        self._generator = torch.Generator(device=x.device)
        if self.seed is None:
            self._generator.seed()
        else:
            self._generator.manual_seed(self.seed)
        self._features = torch.tensor([0, 0], dtype=torch.long, device=x.device)
        self.domain_radius = torch.zeros((), dtype=x.dtype, device=x.device)
        self._start(x, theta)
        self._training_shape = (x.shape[-1], theta.shape[-1])
        return self

    def step(self, x: Tensor, theta: Tensor) -> bool:
        """Run one training step (one K-means iteration or SOM epoch, then the closed-form refit).

        Args:
            x: The training positions given to ``start``. Shape ``[N, m]``.
            theta: The training joint angles given to ``start``. Shape ``[N, n]``.

        Returns:
            True when training has converged (further steps would change nothing).

        Raises:
            NotFittedError: If ``start`` was not called first.
        """
        if self._generator is None:
            raise NotFittedError(f"{type(self).__name__}: call start(x, theta) (or fit) before step()")
        x, theta = self._check_training_data(x, theta)
        if (x.shape[-1], theta.shape[-1]) != self._training_shape:
            raise ValueError(
                f"{type(self).__name__}: step() got x [N, {x.shape[-1]}] and theta [N, {theta.shape[-1]}], "
                f"but start() was called with widths {self._training_shape}"
            )
        done = bool(self._step(x, theta))
        self._features = torch.tensor([x.shape[-1], theta.shape[-1]], dtype=torch.long, device=x.device)
        self.domain_radius = self.domain_factor * self._nearest_anchor_distance(x, training=True).amax()
        return done

    def forward(self, x: Tensor) -> Tensor:
        """Predict joint angles for end-effector positions.

        Args:
            x: Positions. Shape ``[..., m]``.

        Returns:
            Joint angles in the dtype of ``x``. Shape ``[..., n]``.

        Raises:
            NotFittedError: If the model was not fitted.
            ValueError: On a wrong input width, NaN or inf.
        """
        flat = self._check_query(x)
        out = self._predict(flat)
        return out.to(x.dtype).reshape(*x.shape[:-1], self.out_features)

    def in_domain(self, x: Tensor) -> Tensor:
        """Whether queries lie inside the region covered by the training data.

        A query is in the domain when its distance to the nearest anchor (prototype, centre or stored
        sample) is at most ``domain_radius``, learned at fit as ``domain_factor`` times the largest such
        distance over the training inputs.

        Args:
            x: Positions. Shape ``[..., m]``.

        Returns:
            Boolean mask. Shape ``[...]``.
        """
        flat = self._check_query(x)
        return (self._nearest_anchor_distance(flat) <= self.domain_radius).reshape(x.shape[:-1])

    @classmethod
    def fit_ensemble(
        cls, models: Sequence["LocalModel"], xs: Sequence[Tensor], thetas: Sequence[Tensor]
    ) -> list["LocalModel"]:
        """Fit several independently configured models of this class, one data set each.

        The default fits them one after another; models whose training is sequential (the online SOM)
        override it to train all of them as one batched tensor, which is how the study runs its repeated
        runs quickly. The result equals fitting each model on its own.

        Args:
            models: Unfitted models of this class with equal hyper-parameters.
            xs: One position tensor per model. Shape ``[N, m]`` each.
            thetas: One joint-angle tensor per model. Shape ``[N, n]`` each.

        Returns:
            The fitted models, in order.
        """
        if not (len(models) == len(xs) == len(thetas)):
            raise ValueError(
                f"{cls.__name__}.fit_ensemble: got {len(models)} models, {len(xs)} x and {len(thetas)} theta tensors"
            )
        return [m.fit(x, t) for m, x, t in zip(models, xs, thetas)]

    # ------------------------------------------------------------------ hooks for subclasses
    def _start(self, x: Tensor, theta: Tensor) -> None:
        raise NotImplementedError

    def _step(self, x: Tensor, theta: Tensor) -> bool:
        raise NotImplementedError

    def _predict(self, x: Tensor) -> Tensor:
        raise NotImplementedError

    def _anchors(self) -> Tensor:
        raise NotImplementedError

    def _min_samples(self) -> int:
        """Fewest training samples the hyper-parameters allow (e.g. the number of centres)."""
        return 1

    # ------------------------------------------------------------------ helpers
    def _nearest_anchor_distance(self, x: Tensor, *, training: bool = False, chunk: int = 8192) -> Tensor:
        anchors = self._anchors().to(x.dtype)
        out = []
        for start in range(0, x.shape[0], chunk):
            d = torch.cdist(x[start : start + chunk], anchors)
            if training and self._anchors_are_samples and d.shape[-1] > 1:
                # A stored sample's distance to itself is zero; its spacing is the distance to the next.
                d = d.topk(2, dim=-1, largest=False).values[..., 1]
            else:
                d = d.amin(dim=-1)
            out.append(d)
        return torch.cat(out) if out else x.new_zeros(0)

    def _check_training_data(self, x: Tensor, theta: Tensor) -> tuple[Tensor, Tensor]:
        name = type(self).__name__
        for arg, t in (("x", x), ("theta", theta)):
            if not isinstance(t, Tensor):
                raise TypeError(f"{name}.fit: {arg} must be a torch.Tensor, got {type(t).__name__}")
            if t.ndim != 2:
                raise ValueError(f"{name}.fit: expected {arg} of shape [N, width], got {tuple(t.shape)}")
            if not t.is_floating_point():
                raise TypeError(f"{name}.fit: {arg} must be a floating-point tensor, got {t.dtype}")
            check_finite(arg, f"{name}.fit", t)
        if x.shape[0] != theta.shape[0]:
            raise ValueError(
                f"{name}.fit: x and theta must have the same number of samples, got {x.shape[0]} and {theta.shape[0]}"
            )
        if x.shape[0] < self._min_samples():
            raise ValueError(
                f"{name}.fit: needs at least {self._min_samples()} samples for its hyper-parameters, got {x.shape[0]}"
            )
        return x, theta.to(x.dtype)

    def _buffer_dtype(self) -> torch.dtype:
        return self.domain_radius.dtype

    def _check_query(self, x: Tensor) -> Tensor:
        name = type(self).__name__
        if not self.is_fitted:
            raise NotFittedError(f"{name} is not fitted yet: call fit(x, theta) before predicting")
        if not isinstance(x, Tensor):
            raise TypeError(f"{name}: x must be a torch.Tensor, got {type(x).__name__}")
        if x.ndim < 1 or x.shape[-1] != self.in_features:
            raise ValueError(
                f"{name}: expected x of shape [..., {self.in_features}], got {tuple(x.shape)}"
            )
        if not x.is_floating_point():
            raise TypeError(f"{name}: x must be a floating-point tensor, got {x.dtype}")
        check_finite("x", name, x)
        return x.reshape(-1, self.in_features).to(self._buffer_dtype())

    def _load_from_state_dict(self, state_dict, prefix, local_metadata, strict, missing_keys, unexpected_keys, error_msgs):
        adopt_saved_buffers(self, state_dict, prefix)
        super()._load_from_state_dict(
            state_dict, prefix, local_metadata, strict, missing_keys, unexpected_keys, error_msgs
        )
