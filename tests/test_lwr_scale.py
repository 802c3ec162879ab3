"""LWR at scale: the k-d tree neighbour path and the blocked pair path against fits written here (issue #12).

The reference is the definition: for each query, every stored sample's Gaussian weight, the samples with
w > cutoff, and a weighted least-squares fit of [1, d (, d_i d_j)] solved with numpy's lstsq.
"""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
import torch

import torchik.models.lwr as lwr_module
from torchik.models.lwr import LWR


def _data(n, m=3, seed=0):
    g = torch.Generator().manual_seed(seed)
    x = torch.rand(n, m, generator=g, dtype=torch.float64)
    theta = torch.stack([torch.sin(3 * x[:, 0]) + x[:, -1] ** 2, x.prod(-1), torch.cos(x.sum(-1))], dim=-1)
    return x, theta


def _reference(x, t, q, sigma, cutoff, degree=1, weighted=True):
    out = []
    m = x.shape[1]
    for xq in q:
        d = x - xq
        w = np.exp(-0.5 * ((d / sigma) ** 2).sum(1))
        keep = w > cutoff
        if not keep.any():
            keep = w == w.max()
        dk = d[keep]
        cols = [np.ones((keep.sum(), 1)), dk]
        if degree == 2:
            cols += [dk[:, i : i + 1] * dk[:, j : j + 1] for i in range(m) for j in range(i, m)]
        a = np.hstack(cols)
        sw = np.sqrt(w[keep])[:, None] if weighted else np.ones((keep.sum(), 1))
        out.append(np.linalg.lstsq(a * sw, t[keep] * sw, rcond=None)[0][0])
    return np.array(out)


def _spy_widths(model):
    """Record how many samples each block of local fits reads (the neighbour lists' longest, or all)."""
    widths = []
    pairs, lists = model._pair_moments, model._list_moments

    def spy_pairs(q, ut, theta, valid, top=None):
        widths.append(int(ut.shape[-1]) if valid is None else int(valid.sum(1).max()))
        return pairs(q, ut, theta, valid, top)

    def spy_lists(q, g, valid, *counts):
        widths.append(int(valid.sum(1).max()))
        return lists(q, g, valid, *counts)

    model._pair_moments, model._list_moments = spy_pairs, spy_lists
    return widths


@pytest.mark.parametrize("degree", [1, 2])
@pytest.mark.parametrize("weighted", [True, False])
def test_tree_path_with_cutoff_equals_the_definition(degree, weighted):
    x, theta = _data(4000)
    queries = torch.rand(12, 3, generator=torch.Generator().manual_seed(1), dtype=torch.float64) * 0.8 + 0.1
    sigma = np.array([0.06, 0.08, 0.07])
    model = LWR(bandwidth=list(sigma), degree=degree, cutoff=1e-3, weighted=weighted, search="tree").fit(x, theta)
    widths = _spy_widths(model)
    expected = _reference(x.numpy(), theta.numpy(), queries.numpy(), sigma, 1e-3, degree, weighted)
    np.testing.assert_allclose(model(queries).numpy(), expected, rtol=1e-10, atol=1e-12)
    # Only the samples inside the cutoff radius were read.
    assert widths and max(widths) < x.shape[0] // 4


@pytest.mark.parametrize("degree", [1, 2])
def test_tree_path_without_cutoff_is_within_the_documented_tail(degree):
    # cutoff = 0: the radius drops samples lighter than 1e-12 / N of the query's largest weight.
    x, theta = _data(4000)
    queries = torch.rand(10, 3, generator=torch.Generator().manual_seed(2), dtype=torch.float64) * 0.8 + 0.1
    sigma = np.array([0.02, 0.025, 0.03])
    model = LWR(bandwidth=list(sigma), degree=degree, search="tree").fit(x, theta)
    widths = _spy_widths(model)
    out = model(queries).numpy()
    expected = _reference(x.numpy(), theta.numpy(), queries.numpy(), sigma, 0.0, degree)
    np.testing.assert_allclose(out, expected, rtol=1e-9, atol=1e-11)
    assert widths and max(widths) < x.shape[0]
    # The same through the dense path, which reads every sample.
    dense = LWR(bandwidth=list(sigma), degree=degree, search="dense").fit(x, theta)(queries).numpy()
    np.testing.assert_allclose(out, dense, rtol=1e-9, atol=1e-11)


@pytest.mark.parametrize("degree", [1, 2])
def test_small_blocks_give_the_same_answer(monkeypatch, degree):
    # Tiny blocks: many padded neighbour blocks and, for degree 2, several sample blocks in the dense pair path
    # (whose largest weight per query must then be taken over all of them).
    monkeypatch.setattr(lwr_module, "_PAIR_ELEMENTS", 300)
    x, theta = _data(600)
    queries = torch.rand(9, 3, generator=torch.Generator().manual_seed(3), dtype=torch.float64) * 0.8 + 0.1
    sigma = np.array([0.1, 0.12, 0.11])
    expected = _reference(x.numpy(), theta.numpy(), queries.numpy(), sigma, 0.01, degree)
    for search in ("tree", "dense"):
        model = LWR(bandwidth=list(sigma), degree=degree, cutoff=0.01, search=search).fit(x, theta)
        np.testing.assert_allclose(model(queries).numpy(), expected, rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize("search", ["tree", "dense"])
@pytest.mark.parametrize("degree", [1, 2])
def test_nothing_above_the_cutoff_keeps_the_nearest_samples_with_ties(search, degree):
    x, theta = _data(300, m=2)[0], _data(300, m=2)[1]
    # Sample 0 is stored twice with different θ: both are the nearest sample of the first query.
    x = torch.cat([x, x[:1]])
    theta = torch.cat([theta, theta[:1] + 1.0])
    model = LWR(bandwidth=0.01, cutoff=0.9999, degree=degree, search=search).fit(x, theta)
    # Offsets of 0.1 σ: every weight is below the cutoff, so only the nearest samples remain.
    queries = torch.stack([x[0] + 0.001, x[5] - 0.001, torch.tensor([3.0, -2.0], dtype=torch.float64)])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        out = model(queries)
    nearest = torch.cdist(queries, x).argmin(-1)
    assert nearest[0] in (0, x.shape[0] - 1)
    expected = theta[nearest].clone()
    expected[0] = 0.5 * (theta[0] + theta[-1])
    torch.testing.assert_close(out, expected, rtol=0, atol=1e-12)


@pytest.mark.parametrize("search", ["tree", "dense"])
def test_queries_far_beyond_the_data_get_the_nearest_theta(search):
    x, theta = _data(200, m=2)
    model = LWR(bandwidth=0.05, degree=2, search=search).fit(x, theta)
    queries = torch.tensor([[1e200, -1e200], [-1e300, 0.5], [0.5, 0.5]], dtype=torch.float64)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        out = model(queries)
    assert torch.isfinite(out).all()
    # Far away the nearest sample in σ units is the one with the largest projection on the direction.
    ref = _reference(x.numpy(), theta.numpy(), queries[2:].numpy(), np.array([0.05, 0.05]), 0.0, 2)
    np.testing.assert_allclose(out[2:].numpy(), ref, rtol=1e-9, atol=1e-11)
    for i in range(2):
        direction = queries[i] / queries[i].abs().max()
        torch.testing.assert_close(out[i], theta[(x @ direction).argmax()])


def test_auto_takes_the_tree_for_narrow_kernels_and_dense_for_wide_ones(monkeypatch):
    x, theta = _data(lwr_module._TREE_MIN_SAMPLES + 500)
    queries = torch.rand(40, 3, generator=torch.Generator().manual_seed(4), dtype=torch.float64) * 0.8 + 0.1
    calls = []
    original = LWR._predict_tree
    monkeypatch.setattr(LWR, "_predict_tree", lambda self, q, u: calls.append(1) or original(self, q, u))

    narrow = LWR(bandwidth=0.03, cutoff=1e-4).fit(x, theta)
    out = narrow(queries)
    assert calls == [1]
    narrow.search = "dense"
    torch.testing.assert_close(out, narrow(queries), rtol=1e-10, atol=1e-12)
    assert calls == [1]

    # The study's σ = std with cutoff 0: the radius holds every sample, the dense path is cheaper.
    wide = LWR().fit(x, theta)
    wide(queries)
    assert calls == [1]


def test_a_loaded_model_rebuilds_its_tree():
    x, theta = _data(lwr_module._TREE_MIN_SAMPLES + 100)
    model = LWR(bandwidth=0.03, cutoff=1e-3).fit(x, theta)
    queries = x[:30] + 0.001
    fresh = LWR()
    fresh.load_state_dict(model.state_dict())
    torch.testing.assert_close(fresh(queries), model(queries), rtol=0, atol=0)
    # New data in the same model: the old tree must not be reused.
    x2, theta2 = _data(lwr_module._TREE_MIN_SAMPLES + 100, seed=1)
    model.fit(x2, theta2)
    model.search = "dense"
    dense = model(queries)
    model.search = "auto"
    torch.testing.assert_close(model(queries), dense, rtol=1e-10, atol=1e-12)


def test_tree_search_off_the_cpu_is_refused_and_auto_stays_on_the_device(device):
    x, theta = _data(500)
    x, theta = x.to(device), theta.to(device)
    queries = x[:7] + 0.01
    model = LWR(bandwidth=0.1, cutoff=1e-3, degree=2).fit(x, theta)
    out = model(queries)
    assert out.device == queries.device
    expected = _reference(x.cpu().numpy(), theta.cpu().numpy(), queries.cpu().numpy(), np.full(3, 0.1), 1e-3, 2)
    np.testing.assert_allclose(out.cpu().numpy(), expected, rtol=1e-10, atol=1e-12)
    if device.type != "cpu":
        model.search = "tree"
        with pytest.raises(ValueError, match="search='tree'"):
            model(queries)


def test_bad_search_value():
    with pytest.raises(ValueError, match="search"):
        LWR(search="ball")
    model = LWR()
    with pytest.raises(TypeError, match="search"):
        model.search = None
    assert math.isfinite(lwr_module._TAIL)


@pytest.mark.parametrize("degree", [1, 2])
def test_gradients_with_respect_to_the_queries(degree):
    # The neighbour path is differentiable like the dense one; both against central differences (cutoff 0,
    # where the prediction is smooth in the query).
    x, theta = _data(3000)
    q = (torch.rand(4, 3, generator=torch.Generator().manual_seed(6), dtype=torch.float64) * 0.6 + 0.2)
    grads = {}
    for search in ("tree", "dense"):
        model = LWR(bandwidth=0.05, degree=degree, search=search).fit(x, theta)
        qq = q.clone().requires_grad_()
        (grads[search],) = torch.autograd.grad(model(qq)[:, 1].sum(), qq)
    torch.testing.assert_close(grads["tree"], grads["dense"], rtol=1e-7, atol=1e-9)
    h = 1e-5
    steps = torch.eye(3, dtype=q.dtype) * h
    fd = torch.stack([(model(q + e)[:, 1] - model(q - e)[:, 1]) / (2 * h) for e in steps], dim=1)
    torch.testing.assert_close(grads["tree"], fd, rtol=1e-5, atol=1e-7)
