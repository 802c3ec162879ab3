"""LMN(fitting="global"): all local maps fitted jointly through the normalized-Gaussian blend."""

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from torchik.models import LMN


def _planar_data(n=300, seed=0):
    rng = np.random.default_rng(seed)
    t = np.stack([rng.uniform(0, np.pi / 2, n), rng.uniform(0.3, 2.8, n)], axis=1)
    x = np.stack([0.1 * np.cos(t[:, 0]) + 0.07 * np.cos(t.sum(1)), 0.1 * np.sin(t[:, 0]) + 0.07 * np.sin(t.sum(1))], 1)
    return torch.from_numpy(x), torch.from_numpy(t)


def test_global_fit_equals_hand_written_least_squares():
    x, theta = _planar_data()
    model = LMN(8, fitting="global", width=0.03, seed=0).fit(x, theta)
    c = model.centers_.numpy()
    xn = x.numpy()
    # Reference from the model equation θ(x) = Σ_i z_i(x) M_i [1; x − c_i], written out here.
    d2 = ((xn[:, None, :] - c[None]) ** 2).sum(-1)
    e = np.exp(-(d2 - d2.min(1, keepdims=True)) / (2 * 0.03**2))
    z = e / e.sum(1, keepdims=True)
    local = np.concatenate([np.ones((len(xn), len(c), 1)), xn[:, None, :] - c[None]], axis=2)
    features = (z[:, :, None] * local).reshape(len(xn), -1)
    coef, *_ = np.linalg.lstsq(features, theta.numpy(), rcond=None)
    queries = xn[:7] + 0.001
    d2q = ((queries[:, None, :] - c[None]) ** 2).sum(-1)
    eq = np.exp(-(d2q - d2q.min(1, keepdims=True)) / (2 * 0.03**2))
    zq = eq / eq.sum(1, keepdims=True)
    lq = np.concatenate([np.ones((7, len(c), 1)), queries[:, None, :] - c[None]], axis=2)
    expected = (zq[:, :, None] * lq).reshape(7, -1) @ coef
    np.testing.assert_allclose(model(torch.from_numpy(queries)).numpy(), expected, rtol=1e-8, atol=1e-10)


@settings(max_examples=15, deadline=None)
@given(st.integers(0, 10_000))
def test_global_fit_reproduces_affine_maps(seed):
    rng = np.random.default_rng(seed)
    x = torch.from_numpy(rng.uniform(-1, 1, size=(200, 3)))
    a, b = rng.normal(size=(3, 4)), rng.normal(size=4)
    theta = x @ torch.from_numpy(a) + torch.from_numpy(b)
    model = LMN(4, fitting="global", seed=seed).fit(x, theta)
    queries = torch.from_numpy(rng.uniform(-1, 1, size=(50, 3)))
    expected = queries @ torch.from_numpy(a) + torch.from_numpy(b)
    torch.testing.assert_close(model(queries), expected, rtol=1e-8, atol=1e-8)


def test_global_fit_beats_local_fit_on_the_planar_arm():
    x, theta = _planar_data(800)
    xt, tt = _planar_data(200, seed=1)
    local = LMN(30, seed=0, fitting="local").fit(x, theta)
    joint = LMN(30, seed=0, fitting="global").fit(x, theta)
    assert ((joint(xt) - tt) ** 2).mean() < ((local(xt) - tt) ** 2).mean()


def test_bad_fitting_value():
    with pytest.raises(ValueError, match="fitting"):
        LMN(4, fitting="joint")
