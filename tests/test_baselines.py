"""The GP and MLP baselines: the local models' contract, and accuracy against references written here."""

from __future__ import annotations

import io
import math
import subprocess
import sys

import numpy as np
import pytest
import torch

from torchik.exceptions import NotFittedError
from torchik.models import GP, MLP

# Small settings so that the battery runs in seconds.
SPECS = {
    "GP": lambda seed=0: GP(hyper_samples=120, hyper_iter=15, seed=seed),
    "MLP": lambda seed=0: MLP(hidden=(16, 16), epochs=150, seed=seed),
}


def planar_2r(n1: int = 10, n2: int = 12, dtype=torch.float64) -> tuple[torch.Tensor, torch.Tensor]:
    """A joint grid of the study's planar arm (L1 = 0.10 m, L2 = 0.07 m) and its end-effector positions."""
    t1, t2 = torch.meshgrid(
        torch.linspace(0.0, math.pi / 2, n1, dtype=dtype), torch.linspace(0.3, math.pi - 0.3, n2, dtype=dtype),
        indexing="ij",
    )
    theta = torch.stack([t1.reshape(-1), t2.reshape(-1)], dim=-1)
    x = torch.stack([0.10 * theta[:, 0].cos() + 0.07 * theta.sum(-1).cos(),
                     0.10 * theta[:, 0].sin() + 0.07 * theta.sum(-1).sin()], dim=-1)
    return x, theta


@pytest.fixture(params=sorted(SPECS))
def make(request):
    if request.param == "GP":
        pytest.importorskip("gpytorch")
    return SPECS[request.param]


@pytest.fixture(scope="module")
def data():
    return planar_2r()


@pytest.fixture
def fitted(make, data):
    return make().fit(*data)


# ---------------------------------------------------------------------- contract
def test_fit_returns_self_and_unfitted_raises(make, data):
    model = make()
    with pytest.raises(NotFittedError, match="fit"):
        model(data[0][:2])
    assert model.fit(*data) is model and model.is_fitted


@pytest.mark.parametrize("lead", [(), (5,), (2, 3)])
def test_shapes_for_leading_dims(fitted, data, lead):
    x = data[0][: math.prod(lead) if lead else 1].reshape(*lead, 2)
    assert fitted(x).shape == (*lead, 2)
    assert fitted.in_domain(x).shape == lead


def test_empty_batch(fitted, data):
    assert fitted(data[0][:0]).shape == (0, 2)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_dtype_is_kept(make, dtype):
    x, theta = planar_2r(dtype=dtype)
    out = make().fit(x, theta)(x[:4])
    assert out.dtype == dtype and torch.isfinite(out).all()


def test_batched_equals_per_sample(fitted, data):
    x = data[0][::9]
    single = torch.stack([fitted(row[None])[0] for row in x])
    torch.testing.assert_close(fitted(x), single, rtol=1e-9, atol=1e-11)


def test_state_dict_round_trip_weights_only(make, fitted, data):
    buffer = io.BytesIO()
    torch.save(fitted.state_dict(), buffer)
    buffer.seek(0)
    fresh = make(seed=123)
    fresh.load_state_dict(torch.load(buffer, weights_only=True))
    torch.testing.assert_close(fresh(data[0]), fitted(data[0]), rtol=0, atol=0)
    torch.testing.assert_close(fresh.in_domain(data[0]), fitted.in_domain(data[0]))


def test_same_seed_same_result_other_seed_differs(make, data):
    a, b, c = make(0).fit(*data), make(0).fit(*data), make(1).fit(*data)
    x = data[0][::5]
    torch.testing.assert_close(a(x), b(x), rtol=0, atol=0)
    assert not torch.equal(a(x), c(x))


def test_forward_is_differentiable_in_x(fitted, data):
    x = data[0][::17].clone().requires_grad_()
    fitted(x)[:, 1].sum().backward()
    eps = 1e-6
    with torch.no_grad():
        shift = torch.zeros_like(x)
        shift[:, 0] = eps
        numeric = (fitted(x + shift)[:, 1] - fitted(x - shift)[:, 1]) / (2 * eps)
    torch.testing.assert_close(x.grad[:, 0], numeric, rtol=1e-4, atol=1e-6)


def test_in_domain_accepts_training_inputs_and_rejects_far_queries(fitted, data):
    assert fitted.in_domain(data[0]).all()
    assert not fitted.in_domain(torch.tensor([[5.0, 5.0]], dtype=torch.float64)).any()


def test_bad_inputs_raise_clear_errors(make, data):
    x, theta = data
    model = make()
    with pytest.raises(ValueError, match="NaN"):
        model.fit(torch.where(torch.arange(len(x))[:, None] == 3, math.nan, x), theta)
    with pytest.raises(ValueError, match="same number of samples"):
        model.fit(x, theta[:-1])
    with pytest.raises(TypeError, match="float32 or float64"):
        model.fit(x.long(), theta)
    with pytest.raises(TypeError, match="pair"):
        model.fit(x, theta, val=x)
    with pytest.raises(ValueError, match=r"x_val of shape \[\.\.\., 2\]"):
        model.fit(x, theta, val=(x[:, :1], theta))
    with pytest.raises(ValueError, match="theta_val contains NaN"):
        model.fit(x, theta, val=(x[:3], torch.full((3, 2), math.nan, dtype=x.dtype)))
    model.fit(x, theta)
    with pytest.raises(ValueError, match=r"\[\.\.\., 2\]"):
        model(x[:, :1])
    with pytest.raises(TypeError, match="float32 or float64"):
        model(x.long())


def test_hyper_parameter_validation():
    with pytest.raises(ValueError, match="kernel"):
        GP(kernel="linear")
    with pytest.raises(TypeError, match="hyper_samples"):
        GP(hyper_samples=2.5)
    with pytest.raises(ValueError, match="val_noise"):
        GP(val_noise=(1.0, -1.0))
    with pytest.raises(ValueError, match="epochs"):
        MLP(epochs=0)
    with pytest.raises(ValueError, match="lr"):
        MLP(lr=math.inf)
    with pytest.raises(TypeError, match="hidden"):
        MLP(hidden=128)


def test_importing_models_does_not_import_gpytorch():
    code = "import sys, torchik.models; print('gpytorch' in sys.modules, 'lightning' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.split() == ["False", "False"]


# ---------------------------------------------------------------------- GP against the closed form
def _rbf_numpy(a, b, lengthscale, outputscale):
    d2 = (((a[:, None, :] - b[None, :, :]) / lengthscale) ** 2).sum(-1)
    return outputscale * np.exp(-0.5 * d2)


def _matern52_numpy(a, b, lengthscale, outputscale):
    r = np.sqrt((((a[:, None, :] - b[None, :, :]) / lengthscale) ** 2).sum(-1)) * np.sqrt(5.0)
    return outputscale * (1 + r + r**2 / 3) * np.exp(-r)


def _standardized(model, x, theta):
    xs = (x.numpy() - model.x_mean_.numpy()) / model.x_scale_.numpy()
    ys = (theta.numpy() - model.theta_mean_.numpy()) / model.theta_scale_.numpy()
    return xs, ys


@pytest.mark.parametrize("kernel", ["rbf", "matern52"])
def test_gp_posterior_mean_is_the_closed_form(data, kernel):
    pytest.importorskip("gpytorch")
    x, theta = data
    model = GP(kernel=kernel, hyper_samples=120, hyper_iter=15, seed=0).fit(x, theta)
    query = torch.rand(25, 2, dtype=torch.float64, generator=torch.Generator().manual_seed(1)) * 0.1 + 0.02
    xs, ys = _standardized(model, x, theta)
    qs = (query.numpy() - model.x_mean_.numpy()) / model.x_scale_.numpy()
    kfun = _rbf_numpy if kernel == "rbf" else _matern52_numpy
    expected = []
    for k in range(theta.shape[1]):
        ls, s = model.lengthscale_[k].numpy(), float(model.outputscale_[k])
        c, noise = float(model.constant_[k]), float(model.noise_[k])
        gram = kfun(xs, xs, ls, s) + noise * np.eye(len(xs))
        mean = c + kfun(qs, xs, ls, s) @ np.linalg.solve(gram, ys[:, k] - c)
        expected.append(mean * float(model.theta_scale_[k]) + float(model.theta_mean_[k]))
    np.testing.assert_allclose(model(query).numpy(), np.stack(expected, -1), rtol=1e-6, atol=1e-9)


def _log_marginal_likelihood(xs, y, c, ls, s, noise):
    gram = _rbf_numpy(xs, xs, ls, s) + noise * np.eye(len(xs))
    _, logdet = np.linalg.slogdet(gram)
    r = y - c
    return -0.5 * r @ np.linalg.solve(gram, r) - 0.5 * logdet - 0.5 * len(xs) * math.log(2 * math.pi)


def test_gp_hyper_parameters_maximize_the_marginal_likelihood():
    pytest.importorskip("gpytorch")
    # A noisy smooth function, so that the likelihood's optimum is interior in every hyper-parameter.
    g = torch.Generator().manual_seed(0)
    x = torch.rand(80, 2, dtype=torch.float64, generator=g)
    theta = torch.stack([torch.sin(3 * x[:, 0]) + x[:, 1] ** 2, torch.cos(2 * x.sum(-1))], -1)
    theta = theta + 0.05 * torch.randn(theta.shape, dtype=torch.float64, generator=g)
    model = GP(hyper_samples=80, hyper_iter=100, seed=0).fit(x, theta)  # every sample enters the likelihood
    xs, ys = _standardized(model, x, theta)
    for k in range(2):
        ls, s = model.lengthscale_[k].numpy(), float(model.outputscale_[k])
        c, noise = float(model.constant_[k]), float(model.noise_[k])
        best = _log_marginal_likelihood(xs, ys[:, k], c, ls, s, noise)
        for factor in (0.7, 1.4):
            assert best > _log_marginal_likelihood(xs, ys[:, k], c, ls * factor, s, noise)
            assert best > _log_marginal_likelihood(xs, ys[:, k], c, ls, s * factor, noise)
            assert best > _log_marginal_likelihood(xs, ys[:, k], c, ls, s, noise * factor)


def test_gp_validation_selection_never_worsens_validation_error(data):
    pytest.importorskip("gpytorch")
    x, theta = data
    val_x, val_theta = planar_2r(7, 9)
    plain = GP(hyper_samples=120, hyper_iter=15, seed=0).fit(x, theta)
    tuned = GP(hyper_samples=120, hyper_iter=15, seed=0).fit(x, theta, val=(val_x, val_theta))
    err = lambda m: ((m(val_x) - val_theta) ** 2).mean(0)  # noqa: E731
    assert (err(tuned) <= err(plain) * (1 + 1e-9)).all()
    assert err(tuned).sum() < 0.9 * err(plain).sum()


# ---------------------------------------------------------------------- MLP against references
def _silu(v):
    return v / (1 + np.exp(-v))


def test_mlp_forward_is_the_standardized_silu_network(data):
    fitted = SPECS["MLP"]().fit(*data)
    x = data[0][::7]
    h = (x.numpy() - fitted.x_mean_.numpy()) / fitted.x_scale_.numpy()
    layers = fitted.layers
    for i, (w, b) in enumerate(layers):
        h = h @ w.numpy().T + b.numpy()
        if i < len(layers) - 1:
            h = _silu(h)
    expected = h * fitted.theta_scale_.numpy() + fitted.theta_mean_.numpy()
    np.testing.assert_allclose(fitted(x).numpy(), expected, rtol=1e-10, atol=1e-12)


def test_mlp_fits_a_smooth_function_far_better_than_the_mean():
    g = torch.Generator().manual_seed(0)
    x = torch.rand(300, 2, dtype=torch.float64, generator=g) * 2 - 1
    f = lambda v: torch.stack([torch.sin(2 * v[:, 0]) * torch.cos(v[:, 1]), v[:, 0] * v[:, 1]], -1)  # noqa: E731
    test_x = torch.rand(200, 2, dtype=torch.float64, generator=g) * 2 - 1
    model = MLP(hidden=(32, 32), epochs=600, seed=0).fit(x, f(x))
    err = ((model(test_x) - f(test_x)) ** 2).mean(0)
    spread = f(test_x).var(0)
    assert (err < 1e-2 * spread).all()


def test_mlp_lbfgs_fits_a_smooth_function_better_than_adam_in_fewer_steps():
    g = torch.Generator().manual_seed(0)
    x = torch.rand(300, 2, dtype=torch.float64, generator=g) * 2 - 1
    f = lambda v: torch.stack([torch.sin(2 * v[:, 0]) * torch.cos(v[:, 1]), v[:, 0] * v[:, 1]], -1)  # noqa: E731
    test_x = torch.rand(200, 2, dtype=torch.float64, generator=g) * 2 - 1
    val_x = torch.rand(100, 2, dtype=torch.float64, generator=g) * 2 - 1
    adam = MLP(hidden=(32, 32), epochs=600, seed=0).fit(x, f(x))
    lbfgs = MLP(hidden=(32, 32), epochs=150, optimizer="lbfgs", seed=0).fit(x, f(x), val=(val_x, f(val_x)))
    err = lambda m: float(((m(test_x) - f(test_x)) ** 2).mean())  # noqa: E731
    assert err(lbfgs) < err(adam)
    # Validation is checked every 10 iterations: the kept iteration is a multiple of 10.
    assert lbfgs.lr == 1.0 and 10 <= int(lbfgs.best_epoch_) <= 150 and int(lbfgs.best_epoch_) % 10 == 0
    with pytest.raises(ValueError, match="optimizer"):
        MLP(optimizer="sgd")


def test_mlp_keeps_the_best_validation_state():
    g = torch.Generator().manual_seed(0)
    x = torch.rand(200, 2, dtype=torch.float64, generator=g)
    theta = torch.stack([torch.sin(3 * x[:, 0]), x.prod(-1)], -1)
    val_x = torch.rand(100, 2, dtype=torch.float64, generator=g)
    val_theta = torch.stack([torch.sin(3 * val_x[:, 0]), val_x.prod(-1)], -1)
    # A large step size makes the last epoch unlikely to be the best one.
    last = MLP(hidden=(16,), epochs=300, lr=0.05, seed=0).fit(x, theta)
    best = MLP(hidden=(16,), epochs=300, lr=0.05, patience=300, seed=0).fit(x, theta, val=(val_x, val_theta))
    err = lambda m: float(((m(val_x) - val_theta) ** 2).mean())  # noqa: E731
    assert err(best) <= err(last)
    assert 1 <= int(best.best_epoch_) <= 300
    # Early stopping: with patience 5 training ends within 5 epochs after the kept one.
    short = MLP(hidden=(16,), epochs=300, lr=0.05, patience=5, seed=0).fit(x, theta, val=(val_x, val_theta))
    assert int(short.best_epoch_) <= int(best.best_epoch_)
