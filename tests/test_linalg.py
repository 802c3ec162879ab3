"""The least-squares core against numpy references written from the normal equations."""

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from torchik.linalg import damped_least_squares, lstsq, solve_normal_equations


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 10_000), st.integers(1, 4), st.integers(1, 5))
def test_well_posed_problems_equal_plain_least_squares(seed, batch, p):
    rng = np.random.default_rng(seed)
    a = rng.normal(size=(batch, 4 * p + 3, p))
    b = rng.normal(size=(batch, 4 * p + 3, 2))
    w = rng.uniform(0.1, 2.0, size=(batch, 4 * p + 3))
    ref = np.stack([np.linalg.lstsq(a[i] * np.sqrt(w[i])[:, None], b[i] * np.sqrt(w[i])[:, None], rcond=None)[0]
                    for i in range(batch)])
    out = lstsq(torch.from_numpy(a), torch.from_numpy(b), torch.from_numpy(w))
    assert not out.deficient.any()
    np.testing.assert_allclose(out.solution.numpy(), ref, rtol=1e-8, atol=1e-10)


def test_rank_deficient_gives_minimum_norm_and_warns():
    rng = np.random.default_rng(0)
    a = rng.normal(size=(10, 2))
    a = np.concatenate([a, a[:, :1]], axis=1)  # third column repeats the first
    b = rng.normal(size=(10, 1))
    ref = np.linalg.pinv(a) @ b  # the minimum-norm least-squares solution
    with pytest.warns(RuntimeWarning, match="rank deficient"):
        out = lstsq(torch.from_numpy(a), torch.from_numpy(b))
    assert bool(out.deficient)
    np.testing.assert_allclose(out.solution.numpy(), ref, rtol=1e-6, atol=1e-9)


def test_empty_problems_in_a_batch_are_zero_not_nan():
    a = torch.randn(3, 8, 2, dtype=torch.float64)
    b = torch.randn(3, 8, 1, dtype=torch.float64)
    w = torch.ones(3, 8, dtype=torch.float64)
    w[1] = 0.0
    with pytest.warns(RuntimeWarning):
        out = lstsq(a, b, w)
    assert out.deficient.tolist() == [False, True, False]
    assert torch.isfinite(out.solution).all() and (out.solution[1] == 0).all()


def test_unbatched_singular_gram():
    g = torch.zeros(3, 3, dtype=torch.float64)
    g[0, 0] = 2.0
    with pytest.warns(RuntimeWarning):
        out = solve_normal_equations(g, torch.ones(3, 1, dtype=torch.float64))
    assert out.solution.shape == (3, 1)
    assert out.solution[:, 0].tolist() == [0.5, 0.0, 0.0]


def test_float32_is_solved_accurately_and_kept():
    rng = np.random.default_rng(1)
    a = rng.normal(loc=0.5, scale=0.05, size=(200, 3))
    a[:, 0] = 1.0
    x = rng.normal(size=(3, 2))
    out = lstsq(torch.from_numpy(a).float(), torch.from_numpy(a @ x).float())
    assert out.solution.dtype == torch.float32
    np.testing.assert_allclose(out.solution.numpy(), x, rtol=1e-3, atol=1e-3)


def test_damped_least_squares_matches_its_formula():
    rng = np.random.default_rng(2)
    j = rng.normal(size=(4, 3, 5))
    e = rng.normal(size=(4, 3))
    lam = 0.1
    ref = np.stack([j[i].T @ np.linalg.solve(j[i] @ j[i].T + lam * np.eye(3), e[i]) for i in range(4)])
    out = damped_least_squares(torch.from_numpy(j), torch.from_numpy(e), lam)
    np.testing.assert_allclose(out.numpy(), ref, rtol=1e-10)


def test_shape_errors():
    with pytest.raises(ValueError, match="same N"):
        lstsq(torch.zeros(5, 2), torch.zeros(4, 1))
    with pytest.raises(ValueError, match=r"\[\.\.\., p, p\]"):
        solve_normal_equations(torch.zeros(3, 2), torch.zeros(3, 1))
