"""GP: exact Gaussian-process regression, one independent GP per joint (a baseline for the local models).

Inputs are standardized per coordinate and joint angles per joint. Each joint ``k`` gets a zero-mean GP
on the standardized target ``y_k`` plus a constant ``c_k``, with an ARD kernel

* ``"rbf"``: ``k(a, b) = s_k exp(−½ r²)``,
* ``"matern52"``: ``k(a, b) = s_k (1 + √5 r + 5r²/3) exp(−√5 r)``,

``r² = Σ_j (a_j − b_j)² / ℓ_kj²``, and Gaussian noise variance ``σ_k²``. The posterior mean is the closed
form ``θ_k(x) = c_k + k(x, X) α_k`` with ``α_k = (K + σ_k² I)⁻¹ (y_k − c_k)``, solved once by Cholesky.

The hyper-parameters ``(c, s, ℓ, σ²)`` maximize the exact marginal likelihood, through GPyTorch, on up to
``hyper_samples`` random training samples (the likelihood's Cholesky is cubic in N; the posterior itself
uses every sample). The study's maps are noiseless, so the likelihood's σ² measures how far the map is
from the kernel's smoothness, not noise: a smaller σ² with somewhat shorter length scales predicts better.
When validation data are given to ``fit``, a factor on all of a joint's length scales and one on its σ²
are therefore chosen on the validation MSE from a small grid (``val_scales`` × ``val_noise``).

After ``fit`` the prediction is plain torch from registered buffers, so a state dict is a complete model
and loading it needs neither GPyTorch nor any training. GPyTorch is imported inside ``fit`` only (install
the ``gp`` extra: ``pip install -e ".[gp]"``).
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Sequence

import torch
from torch import Tensor

from torchik._checks import check_choice, check_data, check_int, check_number
from torchik.models.base import LocalModel

__all__ = ["GP", "check_validation_pair"]

KERNELS = ("rbf", "matern52")
"""The kernels ``GP`` offers."""

# Elements of one [n, B, N, m] difference tensor in the prediction: bounds its memory (32 MB in float64).
_CHUNK_ELEMENTS = 1 << 22


def _check_factors(name: str, values: Sequence[float]) -> tuple[float, ...]:
    if isinstance(values, (str, bytes)) or not isinstance(values, Sequence) or not values:
        raise TypeError(f"GP: {name} must be a non-empty sequence of numbers, got {values!r}")
    return tuple(check_number("GP", name, v) for v in values)


def _kernel(kind: str, sq_dist: Tensor, outputscale: Tensor) -> Tensor:
    """Kernel values from scaled squared distances ``[n, ..., N]`` and outputscales ``[n]``."""
    scale = outputscale.reshape(-1, *([1] * (sq_dist.ndim - 1)))
    if kind == "rbf":
        return scale * torch.exp(-0.5 * sq_dist)
    # clamp_min has zero gradient at r = 0, where the Matérn kernel's own derivative is zero too.
    r = math.sqrt(5.0) * sq_dist.clamp_min(torch.finfo(sq_dist.dtype).tiny).sqrt()
    return scale * (1.0 + r + r * r / 3.0) * torch.exp(-r)


def _scaled_sq_dist(a: Tensor, b: Tensor, lengthscale: Tensor) -> Tensor:
    """``Σ_j (a_j − b_j)² / ℓ_kj²`` for every joint k: ``[A, m] x [N, m] x [n, m] -> [n, A, N]``.

    Formed from the differences rather than ``‖a‖² + ‖b‖² − 2ab``: exact for near-coincident points (no
    cancellation) and independent of how the queries are batched.
    """
    diff = (a[None, :, None, :] - b[None, None, :, :]) / lengthscale[:, None, None, :]
    return diff.pow(2).sum(-1)


class GP(LocalModel):
    """Exact GP regression with ARD kernels, one GP per joint (see the module docstring).

    Args:
        kernel: ``"rbf"`` (squared exponential) or ``"matern52"``.
        hyper_samples: Most training samples used to maximize the marginal likelihood.
        hyper_iter: Most L-BFGS iterations on the marginal likelihood.
        val_scales: Length-scale factors tried on validation data, when ``fit`` is given some.
        val_noise: Noise-variance factors tried on validation data.
        seed: Seed of the subset drawn for the marginal likelihood.
        domain_factor: See ``LocalModel``; the anchors are the training inputs.

    Attributes:
        x_train_: Training inputs. Shape ``[N, m]``.
        x_mean_, x_scale_: Input standardization. Shape ``[m]``.
        theta_mean_, theta_scale_: Output standardization (scale 1 for a constant joint). Shape ``[n]``.
        constant_: GP mean per joint, standardized. Shape ``[n]``.
        outputscale_: Kernel variance ``s_k``. Shape ``[n]``.
        lengthscale_: ARD length scales ``ℓ_kj`` in standardized units. Shape ``[n, m]``.
        noise_: Noise variance ``σ_k²`` in use. Shape ``[n]``.
        alpha_: Posterior weights ``α_k``. Shape ``[n, N]``.

    Shape:
        ``forward``: ``[..., m] -> [..., n]``.

    Example:
        >>> x = torch.rand(100, 2, dtype=torch.float64)
        >>> theta = torch.stack([x.sum(-1), (3 * x[:, 0]).sin()], dim=-1)
        >>> model = GP(seed=0).fit(x, theta)  # doctest: +SKIP
        >>> model(x[:5]).shape  # doctest: +SKIP
        torch.Size([5, 2])
    """

    _anchors_are_samples = True

    def __init__(
        self,
        *,
        kernel: str = "rbf",
        hyper_samples: int = 300,
        hyper_iter: int = 30,
        val_scales: Sequence[float] = (1.0, 0.7, 0.5, 0.35),
        val_noise: Sequence[float] = (1.0, 1e-2, 1e-4, 1e-6),
        seed: int | None = 0,
        domain_factor: float = 1.5,
    ) -> None:
        super().__init__(seed=seed, domain_factor=domain_factor)
        self.kernel = check_choice("GP", "kernel", kernel, KERNELS)
        self.hyper_samples = check_int("GP", "hyper_samples", hyper_samples, minimum=2)
        self.hyper_iter = check_int("GP", "hyper_iter", hyper_iter)
        self.val_scales = _check_factors("val_scales", val_scales)
        self.val_noise = _check_factors("val_noise", val_noise)
        self._val: tuple[Tensor, Tensor] | None = None
        for name in ("x_train_", "x_mean_", "x_scale_", "theta_mean_", "theta_scale_", "constant_",
                     "outputscale_", "lengthscale_", "noise_", "alpha_"):
            self.register_buffer(name, torch.empty(0, dtype=torch.float64))

    def fit(self, x: Tensor, theta: Tensor, val: tuple[Tensor, Tensor] | None = None) -> "GP":
        """Fit the hyper-parameters and the posterior.

        Args:
            x: Training positions. Shape ``[N, m]``.
            theta: Training joint angles. Shape ``[N, n]``.
            val: Optional validation pair ``(x_val [V, m], theta_val [V, n])`` on which the length-scale and
                noise factors are chosen per joint; without it the marginal-likelihood values are used.

        Returns:
            self, fitted.

        Raises:
            ValueError: On bad shapes, NaN or inf, fewer than 2 samples, or a validation pair that does not
                match the training widths.
            TypeError: If ``val`` is not a pair of floating-point tensors.
            ImportError: If GPyTorch is not installed.
        """
        x, theta = self._check_training_data(x, theta)
        self._val = check_validation_pair("GP", val, x, theta)
        try:
            return super().fit(x, theta)
        finally:
            self._val = None

    def _predict_options(self) -> dict:
        # The kernel decides the predictions, so a saved model carries it.
        return {"kernel": self.kernel}

    # ------------------------------------------------------------------ LocalModel hooks
    def _min_samples(self) -> int:
        return 2

    def _buffer_dtype(self) -> torch.dtype:
        return self.alpha_.dtype

    def _anchors(self) -> Tensor:
        return self.x_train_

    def _start(self, x: Tensor, theta: Tensor) -> None:
        # Kernel matrices of smooth kernels are ill conditioned; every GP computation runs in float64.
        x64, t64 = x.double(), theta.double()
        self.x_train_ = x64.clone()
        self.x_mean_ = x64.mean(0)
        scale = x64.std(0)
        self.x_scale_ = torch.where(scale > 0, scale, torch.ones_like(scale))
        self.theta_mean_ = t64.mean(0)
        scale = t64.std(0)
        self.theta_scale_ = torch.where(scale > 0, scale, torch.ones_like(scale))

    def _step(self, x: Tensor, theta: Tensor) -> bool:
        xs = (x.double() - self.x_mean_) / self.x_scale_
        ys = ((theta.double() - self.theta_mean_) / self.theta_scale_).t().contiguous()
        constant, outputscale, lengthscale, noise = self._marginal_likelihood_fit(xs, ys)
        if self._val is not None:
            lengthscale, noise = self._validation_factors(xs, ys, constant, outputscale, lengthscale, noise)
        self.constant_, self.outputscale_, self.lengthscale_ = constant, outputscale, lengthscale
        self.alpha_, self.noise_ = self._posterior(xs, ys, constant, outputscale, lengthscale, noise)
        return True

    def _predict(self, x: Tensor) -> Tensor:
        xs = (x - self.x_mean_) / self.x_scale_
        train = (self.x_train_ - self.x_mean_) / self.x_scale_
        n, big_n, m = self.alpha_.shape[0], train.shape[0], train.shape[1]
        rows = max(1, _CHUNK_ELEMENTS // max(1, n * big_n * m))
        out = []
        for start in range(0, xs.shape[0], rows):
            k = _kernel(self.kernel, _scaled_sq_dist(xs[start : start + rows], train, self.lengthscale_),
                        self.outputscale_)
            out.append((k @ self.alpha_.unsqueeze(-1)).squeeze(-1) + self.constant_[:, None])
        mean = torch.cat(out, dim=1) if out else xs.new_zeros(n, 0)
        return mean.t() * self.theta_scale_ + self.theta_mean_

    # ------------------------------------------------------------------ training
    def _marginal_likelihood_fit(self, xs: Tensor, ys: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        """Maximize the marginal likelihood on a random subset; returns ``(c, s, ℓ, σ²)`` as plain tensors."""
        try:
            import gpytorch
        except ImportError as exc:  # an optional dependency: say how to get it
            raise ImportError('GP needs GPyTorch: pip install -e ".[gp]" (or pip install gpytorch)') from exc

        n, m = ys.shape[0], xs.shape[1]
        idx = torch.randperm(xs.shape[0], generator=self._generator, device=xs.device)[: self.hyper_samples]
        sub_x = xs[idx].expand(n, -1, -1)
        sub_y = ys[:, idx]
        batch = torch.Size([n])
        kernel_cls = gpytorch.kernels.RBFKernel if self.kernel == "rbf" else gpytorch.kernels.MaternKernel
        kernel_kwargs = {} if self.kernel == "rbf" else {"nu": 2.5}
        likelihood = gpytorch.likelihoods.GaussianLikelihood(
            batch_shape=batch, noise_constraint=gpytorch.constraints.GreaterThan(1e-9)
        )
        model = _exact_gp(gpytorch, sub_x, sub_y, likelihood, batch,
                         kernel_cls(ard_num_dims=m, batch_shape=batch, **kernel_kwargs))
        model.to(device=xs.device, dtype=torch.float64)
        # A start near the noiseless regime; standardized inputs make unit length scales a neutral guess.
        likelihood.noise = 1e-4
        model.covar_module.base_kernel.lengthscale = 1.0
        model.covar_module.outputscale = 1.0
        model.train()
        likelihood.train()
        mll = gpytorch.mlls.ExactMarginalLogLikelihood(likelihood, model)
        optimizer = torch.optim.LBFGS(model.parameters(), lr=1.0, max_iter=self.hyper_iter,
                                      line_search_fn="strong_wolfe")

        def closure() -> Tensor:
            optimizer.zero_grad()
            loss = -mll(model(sub_x), sub_y).sum()
            loss.backward()
            return loss

        with warnings.catch_warnings(), gpytorch.settings.max_cholesky_size(1 << 30):
            # GPyTorch reports every jitter it adds to a near-singular kernel matrix; that is routine here.
            warnings.simplefilter("ignore", gpytorch.utils.warnings.NumericalWarning)
            optimizer.step(closure)
        with torch.no_grad():
            constant = model.mean_module.constant.detach().reshape(n).clone()
            outputscale = model.covar_module.outputscale.detach().reshape(n).clone()
            lengthscale = model.covar_module.base_kernel.lengthscale.detach().reshape(n, m).clone()
            noise = likelihood.noise.detach().reshape(n).clone()
        values = (constant, outputscale, lengthscale, noise)
        if not all(bool(torch.isfinite(v).all()) for v in values):
            raise ValueError("GP.fit: the marginal-likelihood optimization diverged (non-finite hyper-parameters)")
        return values

    def _posterior(self, xs: Tensor, ys: Tensor, constant: Tensor, outputscale: Tensor, lengthscale: Tensor,
                   noise: Tensor) -> tuple[Tensor, Tensor]:
        """``α = (K + σ² I)⁻¹ (y − c)`` by Cholesky; returns ``(α [n, N], σ² in use [n])``."""
        gram = _kernel(self.kernel, _scaled_sq_dist(xs, xs, lengthscale), outputscale)
        factor, noise = _cholesky(gram, noise)
        alpha = torch.cholesky_solve((ys - constant[:, None]).unsqueeze(-1), factor).squeeze(-1)
        return alpha, noise

    def _validation_factors(self, xs: Tensor, ys: Tensor, constant: Tensor, outputscale: Tensor,
                            lengthscale: Tensor, noise: Tensor) -> tuple[Tensor, Tensor]:
        """Per joint, the (length-scale factor, noise factor) pair of the grid with the least validation MSE."""
        x_val, theta_val = self._val
        xv = (x_val.double() - self.x_mean_) / self.x_scale_
        yv = ((theta_val.double() - self.theta_mean_) / self.theta_scale_).t()
        best = torch.full_like(constant, math.inf)
        best_ls, best_noise = lengthscale.clone(), noise.clone()
        for scale in self.val_scales:
            ls = lengthscale * scale
            gram = _kernel(self.kernel, _scaled_sq_dist(xs, xs, ls), outputscale)
            cross = _kernel(self.kernel, _scaled_sq_dist(xv, xs, ls), outputscale)
            for factor in self.val_noise:
                chol, used = _cholesky(gram, noise * factor)
                alpha = torch.cholesky_solve((ys - constant[:, None]).unsqueeze(-1), chol)
                pred = (cross @ alpha).squeeze(-1) + constant[:, None]
                err = (pred - yv).pow(2).mean(-1)
                better = err < best
                best = torch.where(better, err, best)
                best_ls = torch.where(better[:, None], ls, best_ls)
                best_noise = torch.where(better, used, best_noise)
        return best_ls, best_noise


def _cholesky(gram: Tensor, noise: Tensor) -> tuple[Tensor, Tensor]:
    """Cholesky factors of ``gram + σ² I`` ``[n, N, N]``, raising σ² tenfold where a factorization fails.

    Returns the factors and the σ² actually used ``[n]``.
    """
    eye = torch.eye(gram.shape[-1], dtype=gram.dtype, device=gram.device)
    # Below ~1e-12 of the kernel variance the factorization is pure round-off.
    noise = torch.maximum(noise, 1e-12 * gram.diagonal(dim1=-2, dim2=-1).amax(-1))
    for _ in range(12):
        factor, info = torch.linalg.cholesky_ex(gram + noise[:, None, None] * eye)
        failed = info > 0
        if not bool(failed.any()):
            return factor, noise
        noise = torch.where(failed, noise * 10, noise)
    raise ValueError("GP.fit: the kernel matrix is not positive definite even with a large noise variance")


def check_validation_pair(owner: str, val, x: Tensor, theta: Tensor) -> tuple[Tensor, Tensor] | None:
    """Validate an optional ``(x_val [V, m], theta_val [V, n])`` pair against checked training data."""
    if val is None:
        return None
    if not isinstance(val, (tuple, list)) or len(val) != 2:
        raise TypeError(f"{owner}.fit: val must be a pair (x_val, theta_val) or None, got {type(val).__name__}")
    x_val, theta_val = val
    for arg, t, ref in (("x_val", x_val, x), ("theta_val", theta_val, theta)):
        check_data(f"{owner}.fit", arg, t, width=ref.shape[-1])
        if t.shape[0] == 0:
            raise ValueError(f"{owner}.fit: {arg} is empty; expected at least one validation sample")
    if x_val.shape[0] != theta_val.shape[0]:
        raise ValueError(
            f"{owner}.fit: x_val and theta_val must have the same number of samples, "
            f"got {x_val.shape[0]} and {theta_val.shape[0]}"
        )
    return x_val, theta_val


def _exact_gp(gpytorch, x: Tensor, y: Tensor, likelihood, batch: torch.Size, base_kernel):
    """A batch of independent exact GPs (constant mean, scaled ARD kernel) on GPyTorch's ``ExactGP``."""

    class _Model(gpytorch.models.ExactGP):
        def __init__(self) -> None:
            super().__init__(x, y, likelihood)
            self.mean_module = gpytorch.means.ConstantMean(batch_shape=batch)
            self.covar_module = gpytorch.kernels.ScaleKernel(base_kernel, batch_shape=batch)

        def forward(self, inputs: Tensor):
            return gpytorch.distributions.MultivariateNormal(self.mean_module(inputs), self.covar_module(inputs))

    return _Model()
