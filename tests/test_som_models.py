"""Tests of the SOM-based local models: LLM, KSOM and CP."""

from __future__ import annotations

import io
import warnings

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from torchik.exceptions import NotFittedError
from torchik.models.cp import CP
from torchik.models.ksom import KSOM
from torchik.models.llm import LLM
from torchik.quantizers import SOMSchedule

SMALL = dict(schedule=SOMSchedule(epochs=4))


def make_data(n=300, m=2, n_out=3, seed=0, dtype=torch.float64):
    g = torch.Generator().manual_seed(seed)
    x = torch.rand(n, m, generator=g, dtype=torch.float64)
    theta = torch.stack([torch.sin(3 * x.sum(-1) + j) for j in range(n_out)], -1)
    return x.to(dtype), theta.to(dtype)


def all_models(seed=0, mode="online"):
    return [
        LLM((3, 3), seed=seed, schedule=SOMSchedule(epochs=4, mode=mode)),
        LLM((3, 3), bias=False, seed=seed, schedule=SOMSchedule(epochs=4, mode=mode)),
        KSOM((4, 4), k=5, seed=seed, schedule=SOMSchedule(epochs=4, mode=mode)),
        KSOM((4, 4), k=5, bias=False, seed=seed, schedule=SOMSchedule(epochs=4, mode=mode)),
        CP((4, 4), seed=seed, schedule=SOMSchedule(epochs=4, mode=mode)),
    ]


@settings(max_examples=12, deadline=None)
@given(
    m=st.integers(1, 3),
    n_out=st.integers(1, 3),
    seed=st.integers(0, 2**16),
)
def test_affine_maps_are_reproduced_exactly(m, n_out, seed):
    g = torch.Generator().manual_seed(seed)
    a = torch.randn(m, n_out, generator=g, dtype=torch.float64) * 3
    b = torch.randn(n_out, generator=g, dtype=torch.float64)
    x = torch.rand(200, m, generator=g, dtype=torch.float64) * 2 - 1
    theta = x @ a + b
    q = torch.rand(50, m, generator=g, dtype=torch.float64) * 2 - 1
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # a cell may be tiny; it borrows the same affine map
        llm = LLM((2, 2), schedule=SOMSchedule(epochs=3), seed=seed).fit(x, theta)
    ksom = KSOM((3, 3), k=m + 3, schedule=SOMSchedule(epochs=3), seed=seed).fit(x, theta)
    torch.testing.assert_close(llm(q), q @ a + b, atol=1e-8, rtol=0)
    torch.testing.assert_close(ksom(q), q @ a + b, atol=1e-8, rtol=0)


def test_linear_maps_are_reproduced_without_bias():
    x, _ = make_data()
    a = torch.tensor([[1.0, -2.0], [0.5, 3.0]], dtype=torch.float64)
    llm = LLM((2, 2), bias=False, schedule=SOMSchedule(epochs=3), seed=0).fit(x, x @ a)
    ksom = KSOM((3, 3), k=4, bias=False, schedule=SOMSchedule(epochs=3), seed=0).fit(x, x @ a)
    torch.testing.assert_close(llm(x), x @ a, atol=1e-10, rtol=0)
    torch.testing.assert_close(ksom(x), x @ a, atol=1e-10, rtol=0)


def test_llm_with_one_unit_is_the_global_affine_least_squares():
    x, theta = make_data(m=3)
    model = LLM((1, 1), schedule=SOMSchedule(epochs=2), seed=0).fit(x, theta)
    design = np.hstack([np.ones((x.shape[0], 1)), x.numpy()])
    coef, *_ = np.linalg.lstsq(design, theta.numpy(), rcond=None)
    q = torch.rand(20, 3, dtype=torch.float64)
    expected = np.hstack([np.ones((20, 1)), q.numpy()]) @ coef
    np.testing.assert_allclose(model(q).numpy(), expected, atol=1e-10)
    # The study's linear form with one unit is the global linear fit.
    lin = LLM((1, 1), bias=False, schedule=SOMSchedule(epochs=2), seed=0).fit(x, theta)
    coef, *_ = np.linalg.lstsq(x.numpy(), theta.numpy(), rcond=None)
    np.testing.assert_allclose(lin(q).numpy(), q.numpy() @ coef, atol=1e-10)


def test_llm_predicts_with_the_winner_map():
    x, theta = make_data(m=2)
    model = LLM((3, 3), seed=1, **SMALL).fit(x, theta)
    q = torch.rand(30, 2, dtype=torch.float64)
    w = model.som.prototypes[0].numpy()
    win = ((q.numpy()[:, None, :] - w[None]) ** 2).sum(-1).argmin(-1)
    coef = model.coef_.numpy()
    expected = np.stack([np.concatenate([[1.0], qi - w[i]]) @ coef[i] for qi, i in zip(q.numpy(), win)])
    np.testing.assert_allclose(model(q).numpy(), expected, atol=1e-12)


def test_cp_returns_the_theta_part_of_the_winner_by_x():
    x, theta = make_data(m=2, n_out=3)
    model = CP((4, 4), seed=0, **SMALL).fit(x, theta)
    protos = model.prototypes
    assert protos.shape == (16, 5)
    q = torch.rand(40, 2, dtype=torch.float64)
    px = protos[:, :2].numpy()
    win = ((q.numpy()[:, None, :] - px[None]) ** 2).sum(-1).argmin(-1)
    assert torch.equal(model(q), protos[torch.from_numpy(win), 2:])


def test_ksom_is_least_squares_over_the_k_nearest_prototypes():
    x, theta = make_data(m=2, n_out=3)
    model = KSOM((5, 5), k=7, seed=0, **SMALL).fit(x, theta)
    protos = model.prototypes.numpy()
    q = torch.rand(25, 2, dtype=torch.float64)
    expected = []
    for qi in q.numpy():
        nearest = np.argsort(((protos[:, :2] - qi) ** 2).sum(-1))[:7]
        design = np.hstack([np.ones((7, 1)), protos[nearest, :2]])
        coef, *_ = np.linalg.lstsq(design, protos[nearest, 2:], rcond=None)
        expected.append(np.concatenate([[1.0], qi]) @ coef)
    np.testing.assert_allclose(model(q).numpy(), np.array(expected), atol=1e-10)
    # k = 1 (rank deficient, minimum norm through the centred fit) predicts the nearest prototype.
    model.k = 1
    nearest = ((protos[None, :, :2] - q.numpy()[:, None]) ** 2).sum(-1).argmin(-1)
    np.testing.assert_allclose(model(q).numpy(), protos[nearest, 2:], atol=1e-12)


def test_ksom_k_is_validated_and_settable():
    with pytest.raises(ValueError, match="k"):
        KSOM((3, 3), k=10)
    with pytest.raises(ValueError, match="k"):
        KSOM((3, 3), k=0)
    x, theta = make_data()
    model = KSOM((3, 3), k=4, seed=0, **SMALL).fit(x, theta)
    before = model(x[:5])
    model.k = 9
    assert model.k == 9 and not torch.equal(model(x[:5]), before)
    with pytest.raises(ValueError, match="k"):
        model.k = 10


@pytest.mark.parametrize("mode", ["online", "batch"])
def test_fit_ensemble_equals_individual_fits(mode):
    datasets = [make_data(seed=s) for s in range(3)]
    q = torch.rand(30, 2, dtype=torch.float64)
    for make in (
        lambda s: LLM((3, 3), seed=s, schedule=SOMSchedule(epochs=4, mode=mode)),
        lambda s: KSOM((4, 4), k=5, seed=s, schedule=SOMSchedule(epochs=4, mode=mode)),
        lambda s: CP((4, 4), seed=s, schedule=SOMSchedule(epochs=4, mode=mode)),
    ):
        together = make(0).fit_ensemble([make(s) for s in range(3)], [d[0] for d in datasets], [d[1] for d in datasets])
        for s, (x, theta) in enumerate(datasets):
            alone = make(s).fit(x, theta)
            assert torch.equal(alone.som.prototypes, together[s].som.prototypes)
            assert torch.equal(alone(q), together[s](q))
            assert torch.equal(alone.domain_radius, together[s].domain_radius)


def test_fit_ensemble_rejects_mixed_hyper_parameters():
    x, theta = make_data()
    with pytest.raises(ValueError, match="hyper-parameters"):
        LLM.fit_ensemble([LLM((3, 3)), LLM((2, 2))], [x, x], [theta, theta])


def test_empty_cell_borrows_the_nearest_unit_map_and_warns():
    x = torch.linspace(0.0, 1.0, 60, dtype=torch.float64)[:, None]
    theta = x**2
    model = LLM((1, 3), schedule=SOMSchedule(epochs=2), seed=0).fit(x, theta)
    # Move unit 2 far from the data: its cell is empty and unit 1 (at 0.8) is its nearest neighbour.
    model.som.prototypes = torch.tensor([[[0.2], [0.8], [5.0]]], dtype=torch.float64)
    model._warned = False
    with pytest.warns(RuntimeWarning, match="1 of 3 units"):
        model._refit(x, theta)
    assert bool(torch.isfinite(model.coef_).all())
    b1, slope1 = model.coef_[1, 0], model.coef_[1, 1]
    q = torch.tensor([[4.9]], dtype=torch.float64)
    torch.testing.assert_close(model(q)[0], b1 + slope1 * (4.9 - 0.8), atol=1e-12, rtol=0)


def test_all_cells_degenerate_fall_back_to_the_global_fit():
    # Two distinct inputs and three units: no cell holds two distinct x, every unit takes the global fit.
    x = torch.tensor([[0.0]] * 5 + [[1.0]] * 5, dtype=torch.float64)
    theta = 2 * x + 1
    with pytest.warns(RuntimeWarning, match="Voronoi"):
        model = LLM((1, 3), schedule=SOMSchedule(epochs=2), seed=0).fit(x, theta)
    out = model(torch.tensor([[0.0], [0.5], [1.0]], dtype=torch.float64))
    assert bool(torch.isfinite(out).all())
    torch.testing.assert_close(out[:, 0], torch.tensor([1.0, 2.0, 3.0], dtype=torch.float64))


@pytest.mark.parametrize("index", range(5))
def test_errors_on_bad_input(index):
    model = all_models()[index]
    x, theta = make_data()
    with pytest.raises(NotFittedError):
        model(x)
    with pytest.raises(ValueError, match="NaN"):
        model.fit(torch.full_like(x, float("nan")), theta)
    model.fit(x, theta)
    with pytest.raises(ValueError, match="shape"):
        model(torch.zeros(3, 4, dtype=torch.float64))
    with pytest.raises(ValueError, match="NaN"):
        model(torch.tensor([[float("nan"), 0.0]], dtype=torch.float64))
    with pytest.raises(ValueError, match="samples"):
        type(model)((10, 10)).fit(x[:50], theta[:50])


@pytest.mark.parametrize("index", range(5))
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_contract(index, dtype):
    x, theta = make_data(dtype=dtype)
    model = all_models(seed=4)[index]
    assert model.fit(x, theta) is model
    q = torch.rand(4, 6, 2, dtype=dtype)
    out = model(q)
    assert out.shape == (4, 6, 3) and out.dtype == dtype
    torch.testing.assert_close(torch.stack([model(qi[None])[0] for qi in q.reshape(-1, 2)]), out.reshape(-1, 3))
    again = all_models(seed=4)[index].fit(x, theta)
    assert torch.equal(again(q), out)
    buf = io.BytesIO()
    torch.save(model.state_dict(), buf)
    buf.seek(0)
    fresh = all_models()[index]
    fresh.load_state_dict(torch.load(buf, weights_only=True))
    assert torch.equal(fresh(q), out)
    assert torch.equal(fresh.in_domain(q), model.in_domain(q))
    assert bool(model.in_domain(x).all())


def test_gradients_with_respect_to_x():
    x, _ = make_data()
    a = torch.tensor([[1.0, -2.0, 0.5], [0.5, 3.0, 1.0]], dtype=torch.float64)
    theta = x @ a
    q = torch.rand(5, 2, dtype=torch.float64, requires_grad=True)
    for model in (LLM((2, 2), **SMALL, seed=0), KSOM((3, 3), k=5, **SMALL, seed=0)):
        model.fit(x, theta)
        jac = torch.autograd.functional.jacobian(lambda z: model(z).sum(0), q)  # [n, B, m]
        torch.testing.assert_close(jac.sum(1), (5 * a).T, atol=1e-8, rtol=0)
    cp = CP((3, 3), **SMALL, seed=0).fit(x, theta)
    (grad,) = torch.autograd.grad(cp(q).sum(), q)
    assert torch.equal(grad, torch.zeros_like(q))
