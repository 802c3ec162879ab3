"""RBFN beyond the study: plain Gaussian units and a global polynomial tail (``normalized``, ``trend``).

References are written from the equations with NumPy: the design matrix of the units and the monomials of
the standardized inputs, solved by least squares (with the ridge on the unit weights alone).
"""

import itertools

import numpy as np
import pytest
import torch

from torchik.models import RBFN


def _data(n=240, seed=0):
    g = torch.Generator().manual_seed(seed)
    x = torch.rand(n, 2, generator=g, dtype=torch.float64) * torch.tensor([2.0, 0.5], dtype=torch.float64)
    theta = torch.stack([torch.sin(2 * x[:, 0]) + x[:, 1] ** 2, x[:, 0] * x[:, 1] - 0.3 * x[:, 1]], dim=-1)
    return x, theta


def _monomials(u, degree, constant):
    cols = [np.ones(len(u))] if constant else []
    for d in range(1, degree + 1):
        for combo in itertools.combinations_with_replacement(range(u.shape[1]), d):
            cols.append(np.prod(u[:, list(combo)], axis=1))
    return np.stack(cols, axis=1) if cols else np.zeros((len(u), 0))


def _reference(model, x, theta, xq, ridge):
    c = model.centers_.numpy()
    w = float(model.width_)
    mu, s = x.numpy().mean(0), x.numpy().std(0, ddof=1)

    def design(z):
        d2 = ((z[:, None, :] - c[None]) ** 2).sum(-1)
        g = np.exp(-d2 / (2 * w * w))
        if model.normalized:
            g = g / g.sum(1, keepdims=True)
        tail = _monomials((z - mu) / s, model.trend, constant=not model.normalized) if model.trend is not None else np.zeros((len(z), 0))
        return np.concatenate([g, tail], axis=1), g.shape[1]

    a, q = design(x.numpy())
    gram = a.T @ a
    if ridge and not model.normalized:
        gram[:q, :q] += ridge * np.mean(np.diag(gram)[:q]) * np.eye(q)
    coef = np.linalg.lstsq(gram, a.T @ theta.numpy(), rcond=None)[0]
    return design(xq.numpy())[0] @ coef


@pytest.mark.parametrize("normalized", [True, False])
@pytest.mark.parametrize("trend", [None, 0, 1, 2, 3])
def test_matches_least_squares_on_the_written_design(normalized, trend):
    x, theta = _data()
    model = RBFN(12, width_factor=2.0, normalized=normalized, trend=trend, seed=0).fit(x, theta)
    xq = _data(50, seed=1)[0]
    reference = _reference(model, x, theta, xq, 0.0)
    if normalized and trend is not None and trend >= 3:
        # Normalized units plus a cubic tail are nearly collinear: least-squares solutions differ by flat
        # directions, so the check is optimality, the training residual of the reference's minimum.
        fitted = ((model(x) - theta) ** 2).sum().item()
        best = ((_reference(model, x, theta, x, 0.0) - theta.numpy()) ** 2).sum()
        assert fitted <= best * (1 + 1e-6) + 1e-12
    else:
        np.testing.assert_allclose(model(xq).detach().numpy(), reference, rtol=1e-6, atol=1e-8)


def test_plain_units_ridge_penalizes_unit_weights_only():
    x, theta = _data()
    model = RBFN(30, width_factor=4.0, normalized=False, trend=2, ridge=1e-6, seed=0).fit(x, theta)
    xq = _data(50, seed=2)[0]
    np.testing.assert_allclose(model(xq).detach().numpy(), _reference(model, x, theta, xq, 1e-6), rtol=1e-6, atol=1e-8)


def test_tail_reproduces_a_polynomial_map_exactly():
    # θ is a quadratic of x: a degree-2 tail represents it, so the fit is exact whatever the units do.
    x, _ = _data()
    theta = torch.stack([1 + 2 * x[:, 0] - x[:, 1] + 0.5 * x[:, 0] * x[:, 1], x[:, 0] ** 2 - 3 * x[:, 1] ** 2], dim=-1)
    model = RBFN(5, normalized=False, trend=2, seed=0).fit(x, theta)
    xq = _data(40, seed=3)[0]
    expected = torch.stack([1 + 2 * xq[:, 0] - xq[:, 1] + 0.5 * xq[:, 0] * xq[:, 1], xq[:, 0] ** 2 - 3 * xq[:, 1] ** 2], -1)
    torch.testing.assert_close(model(xq), expected, rtol=0, atol=1e-8)


def test_settings_travel_with_the_state_dict_and_refit_switches_them():
    x, theta = _data()
    model = RBFN(10, normalized=False, trend=3, seed=0).fit(x, theta)
    fresh = RBFN(10)
    fresh.load_state_dict(model.state_dict())
    assert (fresh.normalized, fresh.trend) == (False, 3)
    xq = _data(20, seed=4)[0]
    torch.testing.assert_close(fresh(xq), model(xq))
    # refit with other settings equals a fresh fit with them (same seed, same centres).
    model.normalized, model.trend = True, 1
    model.refit(x, theta)
    torch.testing.assert_close(model(xq), RBFN(10, normalized=True, trend=1, seed=0).fit(x, theta)(xq))


def test_gradient_flows_through_plain_units_and_tail():
    x, theta = _data()
    model = RBFN(10, normalized=False, trend=2, seed=0).fit(x, theta)
    xq = _data(5, seed=5)[0].requires_grad_(True)
    assert torch.autograd.gradcheck(lambda z: model(z), (xq,))


@pytest.mark.parametrize("bad, err", [(-1, ValueError), (5, ValueError), (1.5, TypeError), (True, TypeError)])
def test_bad_trend_is_refused(bad, err):
    with pytest.raises(err, match="trend"):
        RBFN(4, trend=bad)


def test_bad_normalized_is_refused():
    with pytest.raises(TypeError, match="normalized"):
        RBFN(4, normalized="yes")
