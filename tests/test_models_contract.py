"""The shared contract of the six local models (RBFN, LMN, LWR, LLM, KSOM, CP)."""

from __future__ import annotations

import importlib
import io
import math

import pytest
import torch

import torchik.models
from torchik.exceptions import NotFittedError
from torchik.quantizers import SOMSchedule

# The six models of the study, written out here (models.__all__ also lists the base class and baselines).
STUDY_MODELS = {"RBFN", "LMN", "LLM", "KSOM", "LWR", "CP"}

# (id, module, class, args, kwargs): small hyper-parameters so the whole battery runs in seconds.
SPECS = [
    ("RBFN", "torchik.models.rbfn", "RBFN", (8,), {}),
    ("LMN", "torchik.models.lmn", "LMN", (6,), {}),
    ("LMN-global", "torchik.models.lmn", "LMN", (6,), {"fitting": "global"}),
    ("LWR", "torchik.models.lwr", "LWR", (), {"bandwidth": 0.05}),
    ("LLM", "torchik.models.llm", "LLM", ((3, 3),), {"schedule": SOMSchedule(epochs=4)}),
    ("KSOM", "torchik.models.ksom", "KSOM", ((3, 3), 4), {"schedule": SOMSchedule(epochs=4)}),
    ("CP", "torchik.models.cp", "CP", ((3, 3),), {"schedule": SOMSchedule(epochs=4)}),
    # The tuning settings beyond the study (issue #11).
    ("RBFN-tuned", "torchik.models.rbfn", "RBFN", (8,), {"width_factor": 4.0, "ridge": 1e-6}),
    ("LMN-global-tuned", "torchik.models.lmn", "LMN", (6,), {"fitting": "global", "width_factor": 3.0, "ridge": 1e-6}),
    ("LLM-quadratic", "torchik.models.llm", "LLM", ((2, 2),), {"degree": 2, "schedule": SOMSchedule(epochs=4)}),
    ("KSOM-quadratic", "torchik.models.ksom", "KSOM", ((3, 3), 7), {"degree": 2, "schedule": SOMSchedule(epochs=4)}),
]


def planar_2r(n1: int = 12, n2: int = 14, dtype=torch.float64) -> tuple[torch.Tensor, torch.Tensor]:
    """A joint grid of the study's planar arm (L1 = 0.10 m, L2 = 0.07 m) and its end-effector positions."""
    t1, t2 = torch.meshgrid(
        torch.linspace(0.0, math.pi / 2, n1, dtype=dtype), torch.linspace(0.3, math.pi - 0.3, n2, dtype=dtype), indexing="ij"
    )
    theta = torch.stack([t1.reshape(-1), t2.reshape(-1)], dim=-1)
    x = torch.stack(
        [
            0.10 * theta[:, 0].cos() + 0.07 * theta.sum(-1).cos(),
            0.10 * theta[:, 0].sin() + 0.07 * theta.sum(-1).sin(),
        ],
        dim=-1,
    )
    return x, theta


@pytest.fixture(params=SPECS, ids=[s[0] for s in SPECS])
def make(request):
    _, module, cls, args, kwargs = request.param
    model_cls = getattr(importlib.import_module(module), cls)

    def factory(seed: int | None = 0):
        return model_cls(*args, seed=seed, **kwargs)

    return factory


@pytest.fixture(scope="module")
def data():
    return planar_2r()


@pytest.fixture
def fitted(make, data):
    return make().fit(*data)


def test_all_six_models_are_covered():
    covered = {cls for _, _, cls, _, _ in SPECS}
    assert covered == STUDY_MODELS
    for _, module, cls, _, _ in SPECS:
        exported = getattr(torchik.models, cls)
        assert exported is getattr(importlib.import_module(module), cls)
        assert cls in torchik.models.__all__ and issubclass(exported, torchik.models.LocalModel)


def test_fit_returns_self(make, data):
    model = make()
    assert model.fit(*data) is model
    assert model.is_fitted


def test_unfitted_raises_not_fitted_error_mentioning_fit(make, data):
    with pytest.raises(NotFittedError, match="fit"):
        make()(data[0][:3])


@pytest.mark.parametrize("lead", [(), (5,), (2, 3)])
def test_shapes_for_leading_dims(fitted, data, lead):
    x = data[0][: math.prod(lead) if lead else 1].reshape(*lead, 2)
    assert fitted(x).shape == (*lead, 2)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_dtype_is_kept(make, dtype):
    x, theta = planar_2r(dtype=dtype)
    out = make().fit(x, theta)(x[:4])
    assert out.dtype == dtype
    assert torch.isfinite(out).all()


def test_batched_equals_per_sample(fitted, data):
    x = data[0][::7]
    batched = fitted(x)
    single = torch.stack([fitted(row[None])[0] for row in x])
    torch.testing.assert_close(batched, single, rtol=1e-9, atol=1e-11)


def _round_trip(make, state):
    fresh = make(seed=123)
    assert not fresh.is_fitted
    fresh.load_state_dict(state)
    return fresh


def test_state_dict_round_trip(make, fitted, data):
    fresh = _round_trip(make, fitted.state_dict())
    torch.testing.assert_close(fresh(data[0]), fitted(data[0]), rtol=0, atol=0)


def test_torch_save_load_weights_only(make, fitted, data):
    buffer = io.BytesIO()
    torch.save(fitted.state_dict(), buffer)
    buffer.seek(0)
    fresh = _round_trip(make, torch.load(buffer, weights_only=True))
    torch.testing.assert_close(fresh(data[0]), fitted(data[0]), rtol=0, atol=0)


def test_to_float32(fitted, data):
    reference = fitted(data[0])
    fitted.to(torch.float32)
    out = fitted(data[0].float())
    assert out.dtype == torch.float32
    torch.testing.assert_close(out.double(), reference, rtol=1e-3, atol=1e-3)


def test_same_seed_same_result(make, data):
    a = make(seed=7).fit(*data)(data[0])
    b = make(seed=7).fit(*data)(data[0])
    torch.testing.assert_close(a, b, rtol=0, atol=0)


@pytest.mark.parametrize("bad", [math.nan, math.inf])
def test_non_finite_input_raises(fitted, make, data, bad):
    x = data[0][:4].clone()
    x[1, 0] = bad
    with pytest.raises(ValueError):
        fitted(x)
    with pytest.raises(ValueError):
        make().fit(torch.cat([x, data[0]]), torch.cat([data[1][:4], data[1]]))


def test_wrong_width_names_expected_width(fitted):
    with pytest.raises(ValueError, match=r"\[\.\.\., 2\]"):
        fitted(torch.zeros(4, 3, dtype=torch.float64))


def test_autograd_gradient_exists_and_is_finite(fitted, data):
    x = data[0][::9].clone().requires_grad_(True)
    fitted(x).sum().backward()
    assert x.grad is not None
    assert torch.isfinite(x.grad).all()


def test_in_domain(fitted, data):
    assert fitted.in_domain(data[0]).all()
    assert not fitted.in_domain(torch.full((3, 2), 10.0, dtype=torch.float64)).any()
