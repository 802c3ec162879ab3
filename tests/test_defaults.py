"""The constructor defaults are the measured better settings their docstrings state; the study's protocol
passes the study's own settings (study.md §5–§6), whatever the defaults."""

from __future__ import annotations

import math

import pytest
import torch

from torchik.models import KSOM, LLM, LMN, LWR, RBFN
from torchik.study.config import StudyConfig
from torchik.study.registry import REGISTRY, STUDY_SETTINGS


def _data(n: int = 300, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    x = torch.rand(n, 2, generator=g, dtype=torch.float64)
    theta = torch.stack([x.sum(-1), torch.sin(3 * x[:, 0]) * x[:, 1]], dim=-1)
    return x, theta


def _width_rule(centers: torch.Tensor) -> float:
    # study.md §5: γ = dmax / √(2Q), dmax the largest distance between centres.
    q = centers.shape[0]
    dmax = max(float((centers[i] - centers[j]).norm()) for i in range(q) for j in range(q))
    return dmax / math.sqrt(2 * q)


def test_defaults_are_what_the_docstrings_say():
    x, theta = _data()
    rbfn = RBFN(12, seed=0).fit(x, theta)
    assert rbfn.width_factor == 2.0 and "None (the default) is 2 with" in RBFN.__doc__
    assert float(rbfn.width_) == pytest.approx(2.0 * _width_rule(rbfn.centers_), rel=1e-12)
    assert RBFN(12, width=0.3).width_factor == 1.0  # a given width is used as given
    assert LMN(12).fitting == "global" and '``"global"`` (the default' in LMN.__doc__
    assert LMN(12).width_factor == 1.0
    lwr = LWR().fit(x, theta)
    assert lwr.bandwidth_factor == 0.1 and "None (the default) is 0.1 with" in LWR.__doc__
    torch.testing.assert_close(lwr.bandwidth_, 0.1 * x.std(dim=0), rtol=1e-12, atol=0)
    assert LWR(bandwidth=0.2).fit(x, theta).bandwidth_.tolist() == [0.2, 0.2]


def _protocol_models(name: str, task_dim: int = 2):
    spec = REGISTRY[name]
    for quick in (False, True):
        for point in spec.grid(task_dim, quick):
            yield point, spec.build(point.kwargs, 0)


def test_the_study_registry_passes_the_studys_rbfn_and_lmn():
    # study.md §5: normalized Gaussians, γ = dmax/√(2Q), θ = M [1; z] by OLS; LMN maps by least squares on the
    # samples whose largest basis response is i (each on its own cell).
    x, theta = _data()
    for name in ("RBFN", "LMN"):
        for point, model in _protocol_models(name):
            assert (model.width, model.width_factor, model.ridge) == (None, 1.0, 0.0), (name, point.key)
            if name == "RBFN":
                assert model.normalized is True and model.trend is None
            else:
                assert model.fitting == "local"
        model = REGISTRY[name].build(REGISTRY[name].grid(2, True)[1].kwargs, 0).fit(x, theta)
        assert float(model.width_) == pytest.approx(_width_rule(model.centers_), rel=1e-12)


def test_the_study_registry_passes_the_studys_lwr():
    # study.md §5: D = diag(1/σ_j²), σ_j² the variance of input j; a local affine fit on [1; x_k − x_q].
    x, theta = _data()
    for point, model in _protocol_models("LWR"):
        assert model.bandwidth is None and model.bandwidth_factor == 1.0 and model.degree == 1
        assert model.cutoff == 0.0  # the cutoff steps K are the grid's variants
        model.fit(x, theta)
        torch.testing.assert_close(model.bandwidth_, x.std(dim=0), rtol=1e-12, atol=0)


def test_the_study_registry_passes_local_linear_maps():
    for name, cls in (("LLM", LLM), ("KSOM", KSOM)):
        for point, model in _protocol_models(name):
            assert isinstance(model, cls) and model.degree == 1 and model.bias is True


def test_every_protocol_fit_point_names_the_study_settings_in_its_cache_key():
    from torchik.study.cache import cell_meta
    from torchik.study.records import Splits

    none = torch.zeros(0, 2, dtype=torch.float64)
    splits = Splits(train_x=[], train_theta=[], val_x=[], val_theta=[], test_x=none, test_theta=none, n_samples=10,
                    sizes={"train": 6, "val": 2, "test": 2})
    cfg = StudyConfig(robot="planar2r")
    for name, settings in STUDY_SETTINGS.items():
        for point in REGISTRY[name].grid(2, True):
            key = cell_meta(point, splits, cfg)["kwargs"]
            assert all(repr((k, v)) in key for k, v in settings.items()), (name, key)
