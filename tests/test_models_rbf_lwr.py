"""RBFN, LMN and LWR against reference fits written here from the study's equations (§5)."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from torchik.models.lmn import LMN
from torchik.models.lwr import LWR
from torchik.models.rbfn import RBFN


def _data(n=80, m=2, k=3, seed=0):
    g = torch.Generator().manual_seed(seed)
    x = torch.rand(n, m, generator=g, dtype=torch.float64)
    theta = torch.stack([torch.sin(3 * x[:, 0]) + x[:, -1] ** 2, x.prod(-1), torch.cos(x.sum(-1))][:k], dim=-1)
    return x, theta


def _normalized_rbf(x: np.ndarray, c: np.ndarray, width: float) -> np.ndarray:
    d2 = ((x[:, None, :] - c[None, :, :]) ** 2).sum(-1)
    z = np.exp(-d2 / (2 * width**2))
    return z / z.sum(1, keepdims=True)


def test_rbfn_one_centre_per_sample_equals_reference():
    x, theta = _data(n=25)
    model = RBFN(25, width=0.2, seed=0).fit(x, theta)
    X, T = x.numpy(), theta.numpy()
    # Every sample is a centre (K-means with Q = N keeps them); the study's output layer θ = M [1; z].
    torch.testing.assert_close(model.centers_.sort(0).values, x.sort(0).values)
    a = np.hstack([np.ones((25, 1)), _normalized_rbf(X, X, 0.2)])
    m = np.linalg.lstsq(a, T, rcond=None)[0]
    queries = np.random.default_rng(0).random((10, 2))
    expected = np.hstack([np.ones((10, 1)), _normalized_rbf(queries, X, 0.2)]) @ m
    np.testing.assert_allclose(model(torch.from_numpy(queries)).numpy(), expected, rtol=1e-7, atol=1e-8)


def test_rbfn_study_width_follows_study_rule():
    x, theta = _data()
    model = RBFN(9, width_factor=1.0, seed=1).fit(x, theta)
    c = model.centers_
    dmax = max(float((c[i] - c[j]).norm()) for i in range(9) for j in range(9))
    assert float(model.width_) == pytest.approx(dmax / math.sqrt(2 * 9), rel=1e-12)
    lmn = LMN(9, seed=1).fit(x, theta)
    assert float(lmn.width_) == pytest.approx(dmax / math.sqrt(2 * 9), rel=1e-12)


def test_single_centre_width_fallback_is_finite_and_harmless():
    x, theta = _data()
    model = RBFN(1, seed=0).fit(x, theta)
    assert math.isfinite(float(model.width_)) and float(model.width_) > 0
    torch.testing.assert_close(model(x), theta.mean(0).expand_as(theta))


def test_rbfn_far_query_is_finite():
    x, theta = _data()
    model = RBFN(10, seed=0).fit(x, theta)
    assert torch.isfinite(model(torch.full((2, 2), 1e3, dtype=torch.float64))).all()


def test_lmn_one_centre_equals_global_affine_least_squares():
    x, theta = _data()
    model = LMN(1, seed=0).fit(x, theta)
    X, T = x.numpy(), theta.numpy()
    coef = np.linalg.lstsq(np.hstack([np.ones((len(X), 1)), X]), T, rcond=None)[0]
    queries = np.random.default_rng(1).random((7, 2)) * 2 - 0.5
    expected = np.hstack([np.ones((7, 1)), queries]) @ coef
    np.testing.assert_allclose(model(torch.from_numpy(queries)).numpy(), expected, rtol=1e-10, atol=1e-12)


def test_lmn_without_bias_is_the_study_linear_form():
    x, theta = _data()
    model = LMN(1, bias=False, seed=0).fit(x, theta)
    coef = np.linalg.lstsq(x.numpy(), theta.numpy(), rcond=None)[0]
    np.testing.assert_allclose(model(x).numpy(), x.numpy() @ coef, rtol=1e-10, atol=1e-12)


@settings(max_examples=20, deadline=None)
@given(
    a=st.lists(st.floats(-3, 3), min_size=6, max_size=6),
    b=st.lists(st.floats(-3, 3), min_size=3, max_size=3),
    seed=st.integers(0, 1000),
)
def test_affine_maps_are_reproduced(a, b, seed):
    x = torch.rand(60, 2, generator=torch.Generator().manual_seed(seed), dtype=torch.float64)
    amat = torch.tensor(a, dtype=torch.float64).reshape(2, 3)
    theta = x @ amat + torch.tensor(b, dtype=torch.float64)
    # Interior queries: with a cutoff, a query near a corner of the unit square may keep fewer than m + 1
    # samples, where the local map is underdetermined and the law does not hold (the documented fallback).
    queries = 0.25 + 0.5 * torch.rand(9, 2, generator=torch.Generator().manual_seed(seed + 1), dtype=torch.float64)
    expected = queries @ amat + torch.tensor(b, dtype=torch.float64)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # tiny cells are expected at Q = 6
        models = [LMN(6, fitting="local", seed=seed), LMN(6, seed=seed), LWR(bandwidth_factor=1.0),
                  LWR(bandwidth=0.2, cutoff=0.3), LWR(bandwidth_factor=1.0, weighted=False, cutoff=0.5)]
        for model in models:
            torch.testing.assert_close(model.fit(x, theta)(queries), expected, rtol=0, atol=1e-8)


def _lwr_reference(x, t, q, sigma, cutoff, weighted, degree=1):
    out = []
    for xq in q:
        d = x - xq
        w = np.exp(-0.5 * ((d / sigma) ** 2).sum(1))
        keep = w > cutoff
        dk = d[keep]
        cols = [np.ones((keep.sum(), 1)), dk]
        if degree == 2:
            m = x.shape[1]
            cols += [dk[:, i : i + 1] * dk[:, j : j + 1] for i in range(m) for j in range(i, m)]
        a = np.hstack(cols)
        sw = np.sqrt(w[keep])[:, None] if weighted else np.ones((keep.sum(), 1))
        out.append(np.linalg.lstsq(a * sw, t[keep] * sw, rcond=None)[0][0])
    return np.array(out)


@pytest.mark.parametrize("weighted", [True, False])
@pytest.mark.parametrize("cutoff", [0.0, 0.4])
def test_lwr_equals_reference(weighted, cutoff):
    x, theta = _data(n=120, m=3)
    queries = torch.rand(6, 3, generator=torch.Generator().manual_seed(9), dtype=torch.float64) * 0.8 + 0.1
    model = LWR(bandwidth=[0.2, 0.3, 0.25], cutoff=cutoff, weighted=weighted).fit(x, theta)
    expected = _lwr_reference(x.numpy(), theta.numpy(), queries.numpy(), np.array([0.2, 0.3, 0.25]), cutoff, weighted)
    np.testing.assert_allclose(model(queries).numpy(), expected, rtol=1e-9, atol=1e-10)


@pytest.mark.parametrize("weighted", [True, False])
@pytest.mark.parametrize("cutoff", [0.0, 0.3])
@pytest.mark.parametrize("m", [2, 3])
def test_lwr_degree_two_equals_explicit_quadratic_fit(weighted, cutoff, m):
    # Reference: for each query, lstsq on [1, d, d_i d_j (i <= j)] of the kept samples, weighted by sqrt(w).
    x, theta = _data(n=150, m=m)
    queries = torch.rand(7, m, generator=torch.Generator().manual_seed(3), dtype=torch.float64) * 0.6 + 0.2
    sigma = np.array([0.3, 0.25, 0.35][:m])
    model = LWR(bandwidth=list(sigma), degree=2, cutoff=cutoff, weighted=weighted).fit(x, theta)
    expected = _lwr_reference(x.numpy(), theta.numpy(), queries.numpy(), sigma, cutoff, weighted, degree=2)
    np.testing.assert_allclose(model(queries).numpy(), expected, rtol=1e-9, atol=1e-10)
    # The quadratic fit is a different answer from the affine one on curved data.
    affine = _lwr_reference(x.numpy(), theta.numpy(), queries.numpy(), sigma, cutoff, weighted)
    assert np.abs(expected - affine).max() > 1e-4


def test_lwr_degree_two_reproduces_a_quadratic_exactly():
    g = torch.Generator().manual_seed(5)
    x = torch.rand(200, 2, generator=g, dtype=torch.float64)
    theta = torch.stack([1 + x[:, 0] - 2 * x[:, 1] + 3 * x[:, 0] * x[:, 1], x[:, 0] ** 2 - x[:, 1] ** 2], dim=-1)
    queries = torch.rand(10, 2, generator=g, dtype=torch.float64)
    expected = torch.stack([1 + queries[:, 0] - 2 * queries[:, 1] + 3 * queries.prod(-1),
                            queries[:, 0] ** 2 - queries[:, 1] ** 2], dim=-1)
    out = LWR(bandwidth=0.2, degree=2).fit(x, theta)(queries)
    torch.testing.assert_close(out, expected, rtol=0, atol=1e-9)
    # The affine local fit cannot: its error is of the order of the curvature times σ².
    assert (LWR(bandwidth=0.2).fit(x, theta)(queries) - expected).abs().max() > 1e-3


@pytest.mark.parametrize("given", [None, [0.2, 0.3]])
def test_lwr_bandwidth_factor_multiplies_sigma(given):
    x, theta = _data(n=120, m=2)
    base = x.numpy().std(0, ddof=1) if given is None else np.array(given)
    model = LWR(bandwidth=given, bandwidth_factor=0.5, cutoff=0.1).fit(x, theta)
    np.testing.assert_allclose(model.bandwidth_.numpy(), 0.5 * base, rtol=1e-12)
    queries = x[:5] + 0.01
    expected = _lwr_reference(x.numpy(), theta.numpy(), queries.numpy(), 0.5 * base, 0.1, True)
    np.testing.assert_allclose(model(queries).numpy(), expected, rtol=1e-9, atol=1e-10)


def test_lwr_degree_and_factor_survive_a_state_round_trip():
    x, theta = _data(n=80, m=2)
    model = LWR(bandwidth_factor=0.7, degree=2, cutoff=0.05).fit(x, theta)
    fresh = LWR()
    fresh.load_state_dict(model.state_dict())
    assert fresh.degree == 2 and fresh.bandwidth_factor == 0.7 and fresh.cutoff == 0.05
    torch.testing.assert_close(fresh.bandwidth_, model.bandwidth_, rtol=0, atol=0)
    torch.testing.assert_close(fresh(x[:20]), model(x[:20]), rtol=0, atol=0)
    # The degree is a predict-time option, like the cutoff.
    model.degree = 1
    torch.testing.assert_close(model(x[:20]), LWR(bandwidth_factor=0.7, cutoff=0.05).fit(x, theta)(x[:20]))


def test_lwr_study_bandwidth_is_input_std():
    x, theta = _data(n=120, m=3)
    model = LWR(bandwidth_factor=1.0).fit(x, theta)
    np.testing.assert_allclose(model.bandwidth_.numpy(), x.numpy().std(0, ddof=1), rtol=1e-12)
    queries = x[:4] + 0.01
    expected = _lwr_reference(x.numpy(), theta.numpy(), queries.numpy(), x.numpy().std(0, ddof=1), 0.0, True)
    np.testing.assert_allclose(model(queries).numpy(), expected, rtol=1e-9, atol=1e-10)


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 10_000), cutoff=st.sampled_from([0.0, 0.2]))
def test_lwr_sample_order_does_not_matter(seed, cutoff):
    x, theta = _data(n=50)
    perm = torch.randperm(50, generator=torch.Generator().manual_seed(seed))
    queries = torch.rand(5, 2, generator=torch.Generator().manual_seed(seed), dtype=torch.float64)
    a = LWR(bandwidth_factor=1.0, cutoff=cutoff).fit(x, theta)(queries)
    b = LWR(bandwidth_factor=1.0, cutoff=cutoff).fit(x[perm], theta[perm])(queries)
    torch.testing.assert_close(a, b, rtol=1e-10, atol=1e-12)


def test_lwr_cutoff_too_high_falls_back_without_nan():
    x, theta = _data(n=50)
    model = LWR(bandwidth=0.05).fit(x, theta)
    model.cutoff = 0.999999
    queries = torch.tensor([[0.5, 0.5], [5.0, -3.0]], dtype=torch.float64)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        out = model(queries)
    assert torch.isfinite(out).all()
    # With nothing above the cutoff the nearest sample alone is kept: the prediction is its θ.
    nearest = torch.cdist(queries, x).argmin(-1)
    torch.testing.assert_close(out, theta[nearest])


def test_lwr_mean_weight_and_cutoff_grid():
    x, theta = _data(n=60)
    model = LWR(bandwidth_factor=1.0).fit(x, theta)
    queries = x[:10] + 0.01
    sigma = x.numpy().std(0, ddof=1)
    w = np.exp(-0.5 * (((x.numpy()[None] - queries.numpy()[:, None]) / sigma) ** 2).sum(-1))
    assert float(model.mean_weight(queries)) == pytest.approx(w.mean(), rel=1e-10)
    grid = model.cutoff_grid(queries)
    assert all(0.0 <= c < 1.0 for c in grid) and grid == sorted(set(grid))
    for c in grid:
        model.cutoff = c
    assert model.cutoff == grid[-1]


def test_lwr_state_round_trip_restores_cutoff_and_weighting():
    x, theta = _data(n=60)
    model = LWR(bandwidth=0.3, cutoff=0.2, weighted=False).fit(x, theta)
    fresh = LWR()
    fresh.load_state_dict(model.state_dict())
    assert fresh.cutoff == 0.2 and fresh.weighted is False
    torch.testing.assert_close(fresh(x), model(x), rtol=0, atol=0)


def test_lmn_empty_cell_gives_no_nan_and_warns():
    # Three distinct inputs, four centres: one cell is empty, the others too small for an affine map in 2-D.
    x = torch.tensor([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]] * 4, dtype=torch.float64)
    theta = torch.cat([x.sum(-1, keepdim=True), x[:, :1] - x[:, 1:]], dim=-1)
    with pytest.warns(RuntimeWarning, match="LMN"):
        model = LMN(4, seed=0).fit(x, theta)
    out = model(torch.rand(5, 2, dtype=torch.float64))
    assert torch.isfinite(out).all()
    assert torch.isfinite(model.coef_).all()


@pytest.mark.parametrize(
    "build, name",
    [
        (lambda: RBFN(0), "n_centers"),
        (lambda: LMN(0), "n_centers"),
        (lambda: RBFN(3, width=0.0), "width"),
        (lambda: LMN(3, width=-1.0), "width"),
        (lambda: RBFN(3, width=math.inf), "width"),
        (lambda: RBFN(3, tol=-1.0), "tol"),
        (lambda: LWR(bandwidth=0.0), "bandwidth"),
        (lambda: LWR(bandwidth=[0.1, math.nan]), "bandwidth"),
        (lambda: LWR(cutoff=1.0), "cutoff"),
        (lambda: LWR(cutoff=-0.1), "cutoff"),
        (lambda: LWR(bandwidth_factor=0.0), "bandwidth_factor"),
        (lambda: LWR(bandwidth_factor=-2.0), "bandwidth_factor"),
        (lambda: LWR(bandwidth_factor=math.inf), "bandwidth_factor"),
        (lambda: LWR(degree=0), "degree"),
        (lambda: LWR(degree=3), "degree"),
        (lambda: LWR(search="kdtree"), "search"),
    ],
)
def test_bad_hyper_parameters(build, name):
    with pytest.raises(ValueError, match=name):
        build()


@pytest.mark.parametrize(
    "build, name",
    [(lambda: LWR(degree=2.0), "degree"), (lambda: LWR(degree=True), "degree"),
     (lambda: LWR(bandwidth_factor="2"), "bandwidth_factor"), (lambda: LWR(search=1), "search")],
)
def test_bad_hyper_parameter_types(build, name):
    with pytest.raises(TypeError, match=name):
        build()


def test_too_many_centres_or_bad_bandwidth_length_at_fit():
    x, theta = _data(n=10)
    for cls in (RBFN, LMN):
        with pytest.raises(ValueError, match="n_centers"):
            cls(11).fit(x, theta)
    with pytest.raises(ValueError, match="bandwidth"):
        LWR(bandwidth=[0.1, 0.2, 0.3]).fit(x, theta)
    model = LWR().fit(x, theta)
    with pytest.raises(ValueError, match="cutoff"):
        model.cutoff = 2.0
