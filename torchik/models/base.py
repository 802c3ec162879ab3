"""The common interface of torchik's local models.

A local model learns the inverse kinematic map ``theta = f⁻¹(x)`` from samples ``(x, theta)``. Training is
a sequence of *steps*: one K-means iteration or one SOM epoch followed by the closed-form least-squares
refit of the local maps (lazy models such as LWR finish in one step). ``fit`` runs ``start`` and then
``step`` until the model reports convergence or ``max_steps`` is reached; a training loop that wants to log
after every epoch calls ``start`` and ``step`` itself. Models whose intermediate refits only serve such loops
(RBFN, LMN, the SOM models) override ``fit`` to refit once, after the last step, with the same result.

Everything a model learns is a registered buffer, so ``state_dict`` / ``load_state_dict`` round-trips a
fitted model into a fresh, unfitted instance (buffers whose shape depends on the data are resized on
load), ``.to(device, dtype)`` moves it, and ``torch.load(..., weights_only=True)`` reads a saved state.
"""

from __future__ import annotations

from typing import Sequence

import torch
from torch import Tensor, nn

from torchik._checks import check_data, check_device, check_number, check_seed
from torchik._state import adopt_saved_buffers, allow_legacy_state, check_saved_class
from torchik.exceptions import NotFittedError

__all__ = ["LocalModel"]

# Elements of one block of point-to-anchor distances (64 MB in float64), and the most points per block.
_DISTANCE_BLOCK = 1 << 23
_DISTANCE_ROWS = 8192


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
        name = type(self).__name__
        self.seed = check_seed(name, "seed", seed)
        self.domain_factor = check_number(name, "domain_factor", domain_factor)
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
        self._mark_fitted(x, theta.shape[-1])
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
        if flat.shape[0] == 0:
            return x.new_zeros(*x.shape[:-1], self.out_features)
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
    def _mark_fitted(self, x: Tensor, n_out: int) -> None:
        """Record the fitted widths and learn the domain radius (the end of every step, or of a ``fit``)."""
        self._features = torch.tensor([x.shape[-1], n_out], dtype=torch.long, device=x.device)
        self.domain_radius = self.domain_factor * self._nearest_anchor_distance(x, training=True).amax()

    def _nearest_anchor_distance(self, x: Tensor, *, training: bool = False) -> Tensor:
        """Distance of each point to its nearest anchor ``[B, m] -> [B]``, over blocks of points and anchors."""
        anchors = self._anchors().to(x.dtype)
        # A stored sample's distance to itself is zero; its spacing is the distance to the next.
        k = 2 if training and self._anchors_are_samples and anchors.shape[0] > 1 else 1
        cols = min(anchors.shape[0], max(k, _DISTANCE_BLOCK >> 10))
        rows = max(1, min(_DISTANCE_ROWS, _DISTANCE_BLOCK // cols))
        out = []
        for start in range(0, x.shape[0], rows):
            xb = x[start : start + rows]
            best = None
            for a in range(0, anchors.shape[0], cols):
                d = torch.cdist(xb, anchors[a : a + cols])
                if best is not None:
                    d = torch.cat([best, d], dim=1)
                best = d.topk(k, dim=-1, largest=False).values if k == 2 else d.amin(dim=-1, keepdim=True)
            out.append(best[:, k - 1])
        return torch.cat(out) if out else x.new_zeros(0)

    def _check_training_data(self, x: Tensor, theta: Tensor) -> tuple[Tensor, Tensor]:
        owner = f"{type(self).__name__}.fit"
        check_data(owner, "x", x)
        check_data(owner, "theta", theta)
        if x.device != theta.device:
            raise ValueError(f"{owner}: x is on {x.device} and theta on {theta.device}; expected one device")
        if x.shape[0] != theta.shape[0]:
            raise ValueError(
                f"{owner}: x and theta must have the same number of samples, got {x.shape[0]} and {theta.shape[0]}"
            )
        if x.shape[0] < self._min_samples():
            raise ValueError(
                f"{owner}: needs at least {self._min_samples()} samples for its hyper-parameters, got {x.shape[0]}"
            )
        # The fit is closed form: no gradient flows through it, and the in-place kernels refuse tensors
        # that require one.
        return x.detach(), theta.detach().to(x.dtype)

    def _buffer_dtype(self) -> torch.dtype:
        return self.domain_radius.dtype

    def _check_query(self, x: Tensor) -> Tensor:
        name = type(self).__name__
        if not self.is_fitted:
            raise NotFittedError(f"{name} is not fitted yet: call fit(x, theta) before predicting")
        check_data(name, "x", x, ndim=None, width=self.in_features)
        check_device(name, "x", x, self.domain_radius)
        return x.reshape(-1, self.in_features).to(self._buffer_dtype())

    def get_extra_state(self) -> dict:
        """The class name and the hyper-parameters a saved model carries (``_predict_options``): a state is a
        whole model."""
        return {"class": type(self).__name__, **self._predict_options()}

    def set_extra_state(self, state: dict) -> None:
        for key, value in state.items():
            if key != "class":
                setattr(self, key, value)

    def _predict_options(self) -> dict:
        """Hyper-parameters saved with the state and adopted on load: those the forward pass reads, and the
        fit-time settings that made the learned buffers (a state saved before a setting existed keeps the
        instance's own value)."""
        return {}

    def _load_from_state_dict(self, state_dict, prefix, local_metadata, strict, missing_keys, unexpected_keys, error_msgs):
        check_saved_class(self, state_dict, prefix)
        adopt_saved_buffers(self, state_dict, prefix)
        super()._load_from_state_dict(
            state_dict, prefix, local_metadata, strict, missing_keys, unexpected_keys, error_msgs
        )
        allow_legacy_state(state_dict, prefix, missing_keys)
