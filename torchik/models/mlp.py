"""MLP: a multilayer perceptron trained by gradient descent (a baseline for the local models).

``θ(x) = σ_θ ⊙ f((x − μ_x) / σ_x) + μ_θ`` with ``f`` a stack of affine layers and SiLU activations. Inputs
and outputs are standardized per coordinate (a constant joint gets scale 1). Training is full batch on the
mean squared error of the standardized outputs, one optimizer step per epoch: either Adam at ``lr`` with a
cosine schedule to zero over ``epochs`` epochs (as the Lightning task does with automatic optimisation), or
L-BFGS (``optimizer="lbfgs"``: one quasi-Newton iteration with a strong-Wolfe line search per epoch, the
curvature history kept across epochs, the validation MSE checked every ``_LBFGS_ROUND`` epochs). On the
study's small, noise-free data sets L-BFGS reaches a lower test error in about a fifth of the loss
evaluations (``scripts/bench_mlp.py``; the study's MLP baseline uses it). With validation data, ``fit`` keeps
the weights of the epoch with the least validation MSE and stops once ``patience`` epochs passed without
improvement.

The weights are trained in float32 (the errors reached, ~1e-3 rad, are far above float32 rounding, and
float64 doubles the training time on a CPU) and stored as buffers in the dtype of the training data, so
the forward pass keeps the input dtype, a state dict is a complete model, and ``forward`` is
differentiable in ``x`` without the module holding any ``nn.Parameter``. Initialization and training
depend only on ``seed``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import Tensor

from torchik._checks import check_int, check_number
from torchik.models.base import LocalModel
from torchik.models.gp import check_validation_pair

__all__ = ["MLP"]

_TRAIN_DTYPE = torch.float32
#: Optimizer -> its learning rate when ``lr`` is not given.
_DEFAULT_LR = {"adam": 3e-3, "lbfgs": 1.0}
#: L-BFGS iterations between two validation checks (the epochs of ``best_epoch_`` are then multiples of it).
_LBFGS_ROUND = 10


class MLP(LocalModel):
    """Multilayer perceptron with SiLU activations, trained full batch with Adam (cosine schedule) or L-BFGS.

    Args:
        hidden: Widths of the hidden layers.
        epochs: Training epochs (optimizer steps: Adam steps, or L-BFGS iterations); Adam's cosine schedule
            spans them.
        lr: Adam's initial learning rate, or the step L-BFGS's line search starts from; ``None``: 3e-3 for
            Adam, 1 for L-BFGS.
        patience: With validation data, stop after this many epochs without a better validation MSE.
        optimizer: ``"adam"`` or ``"lbfgs"``.
        seed: Seed of the weight initialization.
        domain_factor: See ``LocalModel``; the anchors are the training inputs.

    Attributes:
        x_train_: Training inputs (the ``in_domain`` anchors). Shape ``[N, m]``.
        x_mean_, x_scale_: Input standardization. Shape ``[m]``.
        theta_mean_, theta_scale_: Output standardization. Shape ``[n]``.
        weight{i}_, bias{i}_: Layer i's weights ``[out, in]`` and biases ``[out]``.
        best_epoch_: Epoch (from 1) whose weights were kept (a scalar buffer).

    Shape:
        ``forward``: ``[..., m] -> [..., n]``.

    Example:
        >>> x = torch.rand(200, 2, dtype=torch.float64)
        >>> theta = torch.stack([x.sum(-1), x[:, 0] * x[:, 1]], dim=-1)
        >>> model = MLP(hidden=(32, 32), epochs=200, seed=0).fit(x, theta)
        >>> model(x[:5]).shape
        torch.Size([5, 2])
    """

    _anchors_are_samples = True

    def __init__(
        self,
        hidden: Sequence[int] = (128, 128, 128),
        *,
        epochs: int = 6000,
        lr: float | None = None,
        patience: int = 1000,
        optimizer: str = "adam",
        seed: int | None = 0,
        domain_factor: float = 1.5,
    ) -> None:
        super().__init__(seed=seed, domain_factor=domain_factor)
        if isinstance(hidden, (str, bytes)) or not isinstance(hidden, Sequence) or not hidden:
            raise TypeError(f"MLP: hidden must be a non-empty sequence of ints, got {hidden!r}")
        self.hidden = tuple(check_int("MLP", "hidden", h) for h in hidden)
        self.epochs = check_int("MLP", "epochs", epochs)
        if optimizer not in _DEFAULT_LR:
            raise ValueError(f"MLP: optimizer must be one of {list(_DEFAULT_LR)}, got {optimizer!r}")
        self.optimizer = optimizer
        self.lr = check_number("MLP", "lr", _DEFAULT_LR[optimizer] if lr is None else lr)
        self.patience = check_int("MLP", "patience", patience)
        self._val: tuple[Tensor, Tensor] | None = None
        for name in ("x_train_", "x_mean_", "x_scale_", "theta_mean_", "theta_scale_"):
            self.register_buffer(name, torch.empty(0))
        for i in range(len(self.hidden) + 1):
            self.register_buffer(f"weight{i}_", torch.empty(0))
            self.register_buffer(f"bias{i}_", torch.empty(0))
        self.register_buffer("best_epoch_", torch.zeros((), dtype=torch.long))

    def fit(self, x: Tensor, theta: Tensor, val: tuple[Tensor, Tensor] | None = None) -> "MLP":
        """Train the network.

        Args:
            x: Training positions. Shape ``[N, m]``.
            theta: Training joint angles. Shape ``[N, n]``.
            val: Optional validation pair ``(x_val [V, m], theta_val [V, n])``: the weights of the epoch with
                the least validation MSE are kept, and training stops after ``patience`` epochs without
                improvement. Without it, the weights after the last epoch are kept.

        Returns:
            self, fitted.

        Raises:
            ValueError: On bad shapes, NaN or inf, or a validation pair that does not match the training widths.
            TypeError: If an argument is not a floating-point tensor (or ``val`` not a pair of them).
        """
        x, theta = self._check_training_data(x, theta)
        self._val = check_validation_pair("MLP", val, x, theta)
        try:
            return super().fit(x, theta)
        finally:
            self._val = None

    @property
    def layers(self) -> list[tuple[Tensor, Tensor]]:
        """The fitted ``(weight [out, in], bias [out])`` pairs, input layer first."""
        return [(getattr(self, f"weight{i}_"), getattr(self, f"bias{i}_")) for i in range(len(self.hidden) + 1)]

    # ------------------------------------------------------------------ LocalModel hooks
    def _anchors(self) -> Tensor:
        return self.x_train_

    def _buffer_dtype(self) -> torch.dtype:
        return self.x_train_.dtype

    def _start(self, x: Tensor, theta: Tensor) -> None:
        self.x_train_ = x.clone()
        self.x_mean_ = x.mean(0)
        scale = x.std(0) if x.shape[0] > 1 else torch.ones_like(self.x_mean_)
        self.x_scale_ = torch.where(scale > 0, scale, torch.ones_like(scale))
        self.theta_mean_ = theta.mean(0)
        scale = theta.std(0) if theta.shape[0] > 1 else torch.ones_like(self.theta_mean_)
        self.theta_scale_ = torch.where(scale > 0, scale, torch.ones_like(scale))

    def _step(self, x: Tensor, theta: Tensor) -> bool:
        params = self._initial_weights(x.shape[1], theta.shape[1], x.device)
        xs = ((x - self.x_mean_) / self.x_scale_).to(_TRAIN_DTYPE)
        ys = ((theta - self.theta_mean_) / self.theta_scale_).to(_TRAIN_DTYPE)
        if self._val is not None:
            xv = ((self._val[0].to(x.dtype) - self.x_mean_) / self.x_scale_).to(_TRAIN_DTYPE)
            yv = ((self._val[1].to(x.dtype) - self.theta_mean_) / self.theta_scale_).to(_TRAIN_DTYPE)
            # Validation MSE in the joints' own units (rad²), not the standardized ones.
            weight = (self.theta_scale_.to(_TRAIN_DTYPE)) ** 2
        step, stride = self._optimizer_step(params, xs, ys)
        best, best_params, best_epoch = math.inf, None, self.epochs
        for epoch in range(stride, self.epochs + stride, stride):
            step()
            epoch = min(epoch, self.epochs)
            if self._val is None:
                continue
            with torch.no_grad():
                err = float(((_network(xv, params) - yv).pow(2) * weight).mean())
            if err < best:
                best, best_epoch = err, epoch
                best_params = [p.detach().clone() for p in params]
            elif epoch - best_epoch >= self.patience:
                break
        kept = best_params if best_params is not None else [p.detach() for p in params]
        if not all(bool(torch.isfinite(p).all()) for p in kept):
            raise ValueError(f"MLP.fit: training diverged (non-finite weights); lower lr={self.lr}")
        for i, (w, b) in enumerate(zip(kept[0::2], kept[1::2])):
            setattr(self, f"weight{i}_", w.to(x.dtype))
            setattr(self, f"bias{i}_", b.to(x.dtype))
        self.best_epoch_ = torch.tensor(best_epoch, device=x.device)
        return True

    def _optimizer_step(self, params: list[Tensor], xs: Tensor, ys: Tensor):
        """The update of ``params`` on the standardized training pair as a function of no argument, and the
        epochs it runs per call (1 for Adam; ``_LBFGS_ROUND`` for L-BFGS, whose every call re-evaluates the
        loss at its starting point, so one call per iteration would double the work)."""

        def closure() -> Tensor:
            optimizer.zero_grad(set_to_none=True)
            loss = F.mse_loss(_network(xs, params), ys)
            loss.backward()
            return loss

        if self.optimizer == "lbfgs":
            # Tolerances 0: the epochs and the validation patience decide when to stop, not a float32 test on
            # a change of loss.
            optimizer = torch.optim.LBFGS(params, lr=self.lr, max_iter=_LBFGS_ROUND, history_size=50,
                                          tolerance_grad=0.0, tolerance_change=0.0, line_search_fn="strong_wolfe")
            return (lambda: optimizer.step(closure)), _LBFGS_ROUND
        optimizer = torch.optim.Adam(params, lr=self.lr)
        schedule = torch.optim.lr_scheduler.CosineAnnealingLR(optimizer, self.epochs)

        def adam_step() -> None:
            closure()
            optimizer.step()
            schedule.step()

        return adam_step, 1

    def _predict(self, x: Tensor) -> Tensor:
        flat = [t for pair in self.layers for t in pair]
        return _network((x - self.x_mean_) / self.x_scale_, flat) * self.theta_scale_ + self.theta_mean_

    def _initial_weights(self, m: int, n: int, device: torch.device) -> list[Tensor]:
        """PyTorch's default ``nn.Linear`` initialization (uniform ±1/√fan_in), drawn from the model's generator."""
        sizes = (m, *self.hidden, n)
        params = []
        for fan_in, fan_out in zip(sizes[:-1], sizes[1:]):
            bound = 1.0 / math.sqrt(fan_in)
            for shape in ((fan_out, fan_in), (fan_out,)):
                u = torch.rand(shape, generator=self._generator, dtype=_TRAIN_DTYPE, device=device)
                params.append(((2 * u - 1) * bound).requires_grad_())
        return params


def _network(h: Tensor, params: Sequence[Tensor]) -> Tensor:
    """The SiLU network on standardized inputs ``[B, m] -> [B, n]``; ``params`` alternate weight, bias."""
    last = len(params) - 2
    for i in range(0, len(params), 2):
        h = F.linear(h, params[i], params[i + 1])
        if i < last:
            h = F.silu(h)
    return h
