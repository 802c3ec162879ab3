"""LMN and LLM do not depend on the unit of the inputs (×1e-6 to ×1e8), and the models refuse half precision.

Two laws, checked on data written here: an affine map ``θ = b + A x`` is reproduced exactly whatever the unit
(reference: the map itself), and the predictions of a model fitted on ``x · k`` at ``x · k`` equal those of
the model fitted on ``x`` at ``x``.
"""

from __future__ import annotations

import warnings

import pytest
import torch

from torchik.linalg import offset_scale
from torchik.models import CP, GP, KSOM, LLM, LMN, LWR, MLP, RBFN
from torchik.quantizers import SOMSchedule

UNITS = [1e-6, 1e-3, 1.0, 1e3, 1e6, 1e8]


def planar_data(n=600, seed=0):
    """The planar 2R arm's positions (L1 = 0.10 m, L2 = 0.07 m) and joint angles, written from the equations."""
    g = torch.Generator().manual_seed(seed)
    theta = torch.rand(n, 2, generator=g, dtype=torch.float64) * torch.tensor([3.0, 2.5], dtype=torch.float64)
    t1, t12 = theta[:, 0], theta.sum(-1)
    x = torch.stack([0.1 * t1.cos() + 0.07 * t12.cos(), 0.1 * t1.sin() + 0.07 * t12.sin()], dim=-1)
    return x, theta


MODELS = {
    "LMN-local": lambda: LMN(12, seed=0, fitting="local"),
    "LMN-global": lambda: LMN(6, seed=0, fitting="global"),
    "LMN-ridge": lambda: LMN(12, seed=0, fitting="local", ridge=1e-3),
    "LLM": lambda: LLM((3, 3), schedule=SOMSchedule(epochs=4), seed=0),
    "LLM-quadratic": lambda: LLM((2, 2), degree=2, schedule=SOMSchedule(epochs=4), seed=0),
}


def quiet_fit(model, x, theta):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # rank-deficient cells at the centre of a grid warn; not the point here
        return model.fit(x, theta)


@pytest.mark.parametrize("unit", UNITS)
@pytest.mark.parametrize("name", list(MODELS))
def test_an_affine_map_is_reproduced_in_any_unit(name, unit):
    x, _ = planar_data()
    a = torch.tensor([[2.0, -1.0], [0.5, 3.0]], dtype=torch.float64)
    b = torch.tensor([0.3, -0.2], dtype=torch.float64)
    theta = b + x @ a  # the map in metres; in the unit u the inputs are x·u and the slopes a/u
    model = quiet_fit(MODELS[name](), x * unit, theta)
    torch.testing.assert_close(model(x * unit), theta, rtol=0, atol=1e-9)


@pytest.mark.parametrize("unit", [u for u in UNITS if u != 1.0])
@pytest.mark.parametrize("name", list(MODELS))
def test_fits_in_another_unit_predict_the_same(name, unit):
    x, theta = planar_data()
    queries = x[::7]
    reference = quiet_fit(MODELS[name](), x, theta)(queries)
    scaled = quiet_fit(MODELS[name](), x * unit, theta)(queries * unit)
    torch.testing.assert_close(scaled, reference, rtol=0, atol=1e-7)


def test_offset_scale_is_one_for_metres_and_follows_the_unit_in_steps_of_2_to_the_20():
    x, _ = planar_data()
    assert offset_scale(x) == 1.0
    assert offset_scale(x * 2.0**20) == 2.0**20 and offset_scale(x * 2.0**-40) == 2.0**-40
    assert offset_scale(x * 1e-6) == 2.0**-20 and offset_scale(x * 1e8) == 2.0**20
    assert offset_scale(torch.zeros(5, 2, dtype=torch.float64)) == 1.0
    assert offset_scale(x[:0]) == 1.0


HALF = [torch.float16, torch.bfloat16]
ALL = {"RBFN": lambda: RBFN(4, seed=0), "LMN": lambda: LMN(4, seed=0), "LWR": lambda: LWR(),
       "KSOM": lambda: KSOM((2, 2), k=2, schedule=SOMSchedule(epochs=2), seed=0),
       "LLM": lambda: LLM((2, 2), schedule=SOMSchedule(epochs=2), seed=0), "CP": lambda: CP((2, 2), seed=0),
       "MLP": lambda: MLP((4,), epochs=2), "GP": lambda: GP()}


@pytest.mark.parametrize("dtype", HALF)
@pytest.mark.parametrize("name", list(ALL))
def test_half_precision_is_a_type_error_naming_the_model_and_the_argument(name, dtype):
    if name == "GP":
        pytest.importorskip("gpytorch")
    x, theta = planar_data(80)
    with pytest.raises(TypeError, match=rf"{name}\.fit: x must be .*float32 or float64.*got {dtype}"):
        ALL[name]().fit(x.to(dtype), theta)
    with pytest.raises(TypeError, match=rf"{name}\.fit: theta must be .*got {dtype}"):
        ALL[name]().fit(x, theta.to(dtype))
    model = ALL[name]().fit(x, theta)
    with pytest.raises(TypeError, match=rf"{name}: x must be .*got {dtype}"):
        model(x.to(dtype))
