"""Tests of the self-organizing map (torchik.quantizers.SOM)."""

from __future__ import annotations

import io
import math

import numpy as np
import pytest
import torch

from torchik.exceptions import NotFittedError
from torchik.quantizers import SOM, SOMSchedule


def line_data(n: int = 200) -> torch.Tensor:
    return torch.linspace(0.0, 1.0, n, dtype=torch.float64)[:, None]


@pytest.mark.parametrize("mode", ["online", "batch"])
@pytest.mark.parametrize("grid", [(1, 10), (10, 1)])
def test_line_is_topologically_ordered(mode, grid):
    som = SOM(grid, schedule=SOMSchedule(epochs=20, mode=mode), seed=3).fit(line_data())
    steps = torch.diff(som.prototypes[0, :, 0])
    assert bool((steps > 0).all()) or bool((steps < 0).all())
    # An ordered map on uniform data also spreads over the data.
    assert float(steps.abs().min()) > 0.02


@pytest.mark.parametrize("mode", ["online", "batch"])
def test_batched_maps_equal_maps_trained_alone(mode):
    x = torch.rand(3, 300, 5, dtype=torch.float64, generator=torch.Generator().manual_seed(0))
    batched = SOM((4, 5), schedule=SOMSchedule(epochs=3, mode=mode), seed=[11, 12, 13]).fit(x)
    assert batched.prototypes.shape == (3, 20, 5)
    for r in range(3):
        alone = SOM((4, 5), schedule=SOMSchedule(epochs=3, mode=mode), seed=11 + r).fit(x[r])
        assert torch.equal(alone.prototypes[0], batched.prototypes[r])
    # An int seed s seeds the R maps with s, s+1, ...
    assert torch.equal(SOM((4, 5), schedule=SOMSchedule(epochs=3, mode=mode), seed=11).fit(x).prototypes, batched.prototypes)


def test_run_together_equals_running_alone():
    g = torch.Generator().manual_seed(1)
    xs = [torch.rand(250, 3, generator=g, dtype=torch.float64) for _ in range(3)]
    together = [SOM((3, 3), schedule=SOMSchedule(epochs=4), seed=s).start(x) for s, x in zip((5, 6, 7), xs)]
    SOM.run_together(together, xs)
    for s, x, som in zip((5, 6, 7), xs, together):
        assert som.done
        assert torch.equal(SOM((3, 3), schedule=SOMSchedule(epochs=4), seed=s).fit(x).prototypes, som.prototypes)


@pytest.mark.parametrize(
    "kwargs, name",
    [
        (dict(grid=(0, 3)), "grid"),
        (dict(grid=(3, -1)), "grid"),
        (dict(sigma_f=2.0), "sigma_f"),
        (dict(epochs=0), "epochs"),
        (dict(eta0=0.0), "eta0"),
        (dict(eta_f=0.0), "eta_f"),
        (dict(eta0=0.1, eta_f=0.2), "eta_f"),
        (dict(sigma0=-1.0), "sigma0"),
        (dict(sigma_f=0.0), "sigma_f"),
        (dict(sigma0=1.0, sigma_f=2.0), "sigma_f"),
        (dict(eta0=float("nan")), "eta0"),
        (dict(mode="stochastic"), "mode"),
    ],
)
def test_bad_hyper_parameters_raise_value_error_naming_them(kwargs, name):
    grid = kwargs.pop("grid", (3, 3))
    with pytest.raises(ValueError, match=name) as err:
        SOM(grid, schedule=SOMSchedule(**kwargs))
    # One prefix only: the record that found the error names itself, once.
    assert str(err.value).count(":") == 1 or "max(" in str(err.value)


def test_bad_types_raise_type_error():
    with pytest.raises(TypeError, match="epochs"):
        SOMSchedule(epochs=2.5)
    with pytest.raises(TypeError, match="eta0"):
        SOMSchedule(eta0="0.5")
    with pytest.raises(TypeError, match="grid"):
        SOM((3.0, 3))
    with pytest.raises(TypeError, match="schedule"):
        SOM((3, 3), schedule={"epochs": 3})


def test_online_schedule_matches_the_study_formula():
    schedule = SOMSchedule(eta0=0.5, eta_f=0.01, sigma0=2.0, sigma_f=0.3)
    kmax = 1000
    k = torch.tensor([0, 1, 250, 999])
    eta, sigma = schedule.online((4, 4), k, kmax)
    for i, kk in enumerate(k.tolist()):
        assert math.isclose(float(eta[i]), 0.5 * (0.01 / 0.5) ** (kk / kmax), rel_tol=1e-12)
        assert math.isclose(float(sigma[i]), 2.0 * (0.3 / 2.0) ** (kk / kmax), rel_tol=1e-12)
    assert schedule.initial_sigma((4, 4)) == 2.0 and SOMSchedule().initial_sigma((4, 6)) == 3.0


def test_batch_sigma_ends_at_sigma_f():
    schedule = SOMSchedule(epochs=5, sigma0=2.0, sigma_f=0.3, mode="batch")
    assert schedule.batch_sigma((4, 4), 0) == 2.0
    assert math.isclose(schedule.batch_sigma((4, 4), 4), 0.3)


def test_single_unit_online_rule_is_the_study_update():
    # One unit: h = 1 and w <- w + eta(k) (x - w). With N = 1 the order is fixed, so the trajectory is known.
    x = torch.tensor([[0.0, 0.0]], dtype=torch.float64)
    som = SOM((1, 1), schedule=SOMSchedule(epochs=7, eta0=0.5, eta_f=0.05)).start(x)
    som.prototypes = torch.tensor([[[1.0, 2.0]]], dtype=torch.float64)
    while not som.done:
        som.step(x)
    expected = np.array([1.0, 2.0])
    for k in range(7):
        expected = expected + 0.5 * (0.05 / 0.5) ** (k / 7) * (0.0 - expected)
    np.testing.assert_allclose(som.prototypes.numpy()[0, 0], expected, rtol=1e-12)


def test_winner_is_the_brute_force_argmin():
    g = torch.Generator().manual_seed(2)
    x = torch.rand(400, 4, generator=g, dtype=torch.float64)
    som = SOM((5, 4), schedule=SOMSchedule(epochs=2), seed=0).fit(x)
    q = torch.rand(7, 9, 4, generator=g, dtype=torch.float64)
    w = som.prototypes[0].numpy()
    expected = np.array([[np.argmin(((row - w) ** 2).sum(axis=1)) for row in block] for block in q.numpy()])
    got = som.winner(q)
    assert got.dtype == torch.long and got.shape == (7, 9)
    np.testing.assert_array_equal(got.numpy(), expected)


def test_errors_on_bad_use():
    som = SOM((3, 3), schedule=SOMSchedule(epochs=1), seed=0)
    with pytest.raises(NotFittedError):
        som.winner(torch.zeros(2, 2))
    with pytest.raises(NotFittedError):
        som.step(torch.zeros(20, 2))
    with pytest.raises(ValueError, match="n_samples"):
        som.fit(torch.rand(5, 2))
    with pytest.raises(ValueError, match="NaN"):
        som.fit(torch.full((20, 2), float("nan")))
    som.fit(torch.rand(20, 2))
    with pytest.raises(ValueError, match="shape"):
        som.winner(torch.zeros(4, 3))
    with pytest.raises(ValueError, match="already run"):
        som.step(torch.rand(20, 2))


def test_float32_state_dict_round_trip_and_weights_only_load():
    x = torch.rand(100, 3)
    som = SOM((3, 3), schedule=SOMSchedule(epochs=2), seed=0).fit(x)
    assert som.prototypes.dtype == torch.float32
    buf = io.BytesIO()
    torch.save(som.state_dict(), buf)
    buf.seek(0)
    fresh = SOM((3, 3), schedule=SOMSchedule(epochs=2))
    fresh.load_state_dict(torch.load(buf, weights_only=True))
    assert torch.equal(fresh.prototypes, som.prototypes) and fresh.done
    assert torch.equal(fresh.winner(x), som.winner(x))
