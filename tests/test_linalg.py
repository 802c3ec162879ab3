"""The least-squares core against numpy references written from the normal equations."""

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from torchik.linalg import damped_least_squares, lstsq, lstsq_blocks, solve_normal_equations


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
    # A quadratic design on t in [0.9, 1.1] has condition ~1.4e3, so its Gram matrix ~2e6: float32 normal
    # equations lose ~3 of float32's 7 digits, the float64 upcast keeps the least-squares answer of the
    # float32 inputs to ~1e-7.
    rng = np.random.default_rng(1)
    t = rng.uniform(0.9, 1.1, size=400)
    a = torch.from_numpy(np.stack([np.ones_like(t), t, t**2], 1)).float()
    b = a @ torch.from_numpy(rng.normal(size=(3, 2))).float()
    reference = np.linalg.lstsq(a.double().numpy(), b.double().numpy(), rcond=None)[0]
    out = lstsq(a, b)
    assert out.solution.dtype == torch.float32
    scale = np.abs(reference).max()
    assert np.abs(out.solution.double().numpy() - reference).max() / scale < 1e-5
    # The same normal equations solved in float32 miss by far more: the check above can tell the two apart.
    naive = torch.linalg.solve(a.T @ a, a.T @ b).double().numpy()
    assert np.abs(naive - reference).max() / scale > 1e-4


def test_lstsq_blocks_equals_lstsq():
    g = torch.Generator().manual_seed(3)
    a = torch.randn(300, 4, generator=g, dtype=torch.float64)
    b = torch.randn(300, 2, generator=g, dtype=torch.float64)
    whole = lstsq(a, b).solution
    blocks = lstsq_blocks((a[s : s + 70], b[s : s + 70], None) for s in range(0, 300, 70)).solution
    reference = np.linalg.lstsq(a.numpy(), b.numpy(), rcond=None)[0]
    np.testing.assert_allclose(blocks.numpy(), reference, rtol=1e-10, atol=1e-12)
    assert torch.equal(lstsq_blocks([(a, b, None)]).solution, whole)
    w = torch.rand(300, generator=g, dtype=torch.float64)
    weighted = lstsq_blocks((a[s : s + 70], b[s : s + 70], w[s : s + 70]) for s in range(0, 300, 70)).solution
    sw = w.sqrt().numpy()[:, None]
    reference = np.linalg.lstsq(a.numpy() * sw, b.numpy() * sw, rcond=None)[0]
    np.testing.assert_allclose(weighted.numpy(), reference, rtol=1e-10, atol=1e-12)
    with pytest.raises(ValueError, match="no block"):
        lstsq_blocks([])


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
