"""Hostile but fair input to every public model: non-finite values, wrong shapes and dtypes, empty and zero-width
batches, extreme magnitudes, foreign state dicts, bad scalars, warnings that point at the caller."""

from __future__ import annotations

import math

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from torchik.models import CP, KSOM, LLM, LMN, LWR, RBFN
from torchik.quantizers import SOMSchedule

SHORT = SOMSchedule(epochs=3)
MODELS = {
    "RBFN": lambda: RBFN(8, seed=0),
    "LMN": lambda: LMN(6, seed=0),
    "LMN-global": lambda: LMN(4, seed=0, fitting="global"),
    "LWR": lambda: LWR(bandwidth=0.05),
    "LLM": lambda: LLM((3, 3), schedule=SHORT, seed=0),
    "KSOM": lambda: KSOM((3, 3), k=4, schedule=SHORT, seed=0),
    "CP": lambda: CP((3, 3), schedule=SHORT, seed=0),
}


def arm(n: int = 150, dtype=torch.float64, device="cpu") -> tuple[torch.Tensor, torch.Tensor]:
    """Planar 2R arm (0.10 m, 0.07 m) on one elbow branch."""
    g = torch.Generator().manual_seed(0)
    theta = torch.rand(n, 2, generator=g, dtype=torch.float64) * torch.tensor([1.5, 2.0], dtype=torch.float64) + 0.3
    x = torch.stack(
        [0.10 * theta[:, 0].cos() + 0.07 * theta.sum(-1).cos(), 0.10 * theta[:, 0].sin() + 0.07 * theta.sum(-1).sin()], -1
    )
    return x.to(dtype=dtype, device=device), theta.to(dtype=dtype, device=device)


@pytest.fixture(params=list(MODELS))
def make(request):
    return MODELS[request.param]


@pytest.fixture(scope="module")
def data():
    return arm()


def test_empty_batches_give_empty_answers(make, data):
    model = make().fit(*data)
    assert model(data[0][:0]).shape == (0, 2)
    assert model(data[0][:0].reshape(0, 5, 2)).shape == (0, 5, 2)
    assert model.in_domain(data[0][:0]).shape == (0,)


@pytest.mark.parametrize("which", ["x", "theta"])
def test_zero_width_inputs_are_one_clear_value_error(make, data, which):
    x, theta = data
    bad = (x[:, :0], theta) if which == "x" else (x, theta[:, :0])
    with pytest.raises(ValueError, match=f"{which} has zero width"):
        make().fit(*bad)


def test_zero_width_queries_name_the_expected_width(make, data):
    model = make().fit(*data)
    with pytest.raises(ValueError, match=r"\[\.\.\., 2\]"):
        model(torch.zeros(3, 0, dtype=torch.float64))


@pytest.mark.parametrize("dtype", [torch.float16, torch.bfloat16, torch.int64])
def test_unsupported_dtypes_are_a_type_error(make, data, dtype):
    x, theta = data
    with pytest.raises(TypeError, match="float32 or float64"):
        make().fit(x.to(dtype), theta)
    model = make().fit(x, theta)
    with pytest.raises(TypeError, match="float32 or float64"):
        model(x[:3].to(dtype))


def test_non_tensors_are_a_type_error(make, data):
    with pytest.raises(TypeError, match="torch.Tensor"):
        make().fit(data[0].tolist(), data[1])
    with pytest.raises(TypeError, match="torch.Tensor"):
        make().fit(*data)(data[0][:2].tolist())


def test_inputs_that_require_grad_fit_like_plain_ones(make, data):
    x, theta = data
    with_grad = make().fit(x.clone().requires_grad_(True), theta.clone().requires_grad_(True))
    plain = make().fit(x, theta)
    torch.testing.assert_close(with_grad(x), plain(x), rtol=0, atol=0)


@settings(max_examples=15, deadline=None)
@given(
    row=st.integers(0, 149),
    col=st.integers(0, 1),
    value=st.sampled_from([math.nan, math.inf, -math.inf]),
    target=st.sampled_from(["x", "theta", "query"]),
)
def test_any_non_finite_entry_is_refused(row, col, value, target):
    x, theta = arm()
    for make in MODELS.values():
        bad_x, bad_theta = x.clone(), theta.clone()
        if target == "query":
            model = make().fit(x, theta)
            bad_x[row, col] = value
            with pytest.raises(ValueError, match="NaN or inf"):
                model(bad_x)
            continue
        (bad_x if target == "x" else bad_theta)[row, col] = value
        with pytest.raises(ValueError, match="NaN or inf"):
            make().fit(bad_x, bad_theta)


@pytest.mark.parametrize("scale", [1e3, 1e6])
def test_far_queries_give_finite_answers(make, data, scale):
    model = make().fit(*data)
    far = data[0][:5] * scale
    out = model(far)
    assert torch.isfinite(out).all()
    assert not model.in_domain(far).any()


def test_lwr_query_at_1e200_is_the_nearest_sample():
    x, theta = arm()
    model = LWR(bandwidth=0.05).fit(x, theta)
    q = torch.tensor([[1e200, 0.0], [0.0, -1e200]], dtype=torch.float64)
    out = model(q)
    # The weights' limit: only the sample nearest to the query (largest x1, then smallest x2) is left.
    expected = torch.stack([theta[x[:, 0].argmax()], theta[x[:, 1].argmin()]])
    torch.testing.assert_close(out, expected, rtol=0, atol=0)


@pytest.mark.parametrize("cls", [RBFN, LMN])
@pytest.mark.parametrize("dtype, width", [(torch.float32, 1e-20), (torch.float64, 1e-200)])
def test_vanishing_width_is_the_nearest_centre_not_nan(cls, dtype, width):
    x, theta = arm(dtype=dtype)
    model = cls(6, width=width, seed=0).fit(x, theta)
    q = x[::10]
    out = model(q)
    assert torch.isfinite(out).all()
    if cls is RBFN:
        # Normalized Gaussians of vanishing width: response 1 at the nearest centre, 0 elsewhere.
        nearest = torch.cdist(q, model.centers_).argmin(-1)
        torch.testing.assert_close(out, model.coef_[nearest], rtol=1e-5, atol=1e-6)


def test_a_state_of_another_class_is_refused_naming_both(data):
    rbfn = RBFN(6, seed=0).fit(*data)
    with pytest.raises(ValueError, match="saved from a RBFN, not a LMN"):
        LMN(6).load_state_dict(rbfn.state_dict())
    with pytest.raises(ValueError, match="saved from a CP, not a KSOM"):
        KSOM((3, 3), k=4).load_state_dict(CP((3, 3), schedule=SHORT, seed=0).fit(*data).state_dict())


@pytest.mark.parametrize(
    "saved, target",
    [
        (lambda: LLM((3, 3), bias=False, schedule=SHORT, seed=0), lambda: LLM()),
        (lambda: KSOM((3, 3), k=4, schedule=SHORT, seed=0), lambda: KSOM((5, 5), k=20)),
        (lambda: KSOM((4, 4), k=12, bias=False, schedule=SHORT, seed=0), lambda: KSOM((2, 2), k=1)),
        (lambda: LMN(6, bias=False, seed=0), lambda: LMN(3)),
        (lambda: RBFN(8, seed=0), lambda: RBFN(3)),
        (lambda: LWR(bandwidth=0.05, cutoff=0.2, weighted=False), lambda: LWR()),
    ],
)
def test_a_foreign_state_brings_its_own_hyper_parameters(data, saved, target):
    model = saved().fit(*data)
    fresh = target()
    fresh.load_state_dict(model.state_dict())
    torch.testing.assert_close(fresh(data[0]), model(data[0]), rtol=0, atol=0)
    for name in ("bias", "k", "grid", "n_centers", "cutoff", "weighted"):
        if hasattr(model, name):
            assert getattr(fresh, name) == getattr(model, name), name


def test_ksom_k_set_after_fitting_survives_save_and_load(data):
    model = KSOM((3, 3), k=4, schedule=SHORT, seed=0).fit(*data)
    model.k = 7
    fresh = KSOM((3, 3), k=4)
    fresh.load_state_dict(model.state_dict())
    assert fresh.k == 7
    torch.testing.assert_close(fresh(data[0]), model(data[0]), rtol=0, atol=0)


@pytest.mark.parametrize(
    "build, error, message",
    [
        (lambda: LWR(bandwidth=torch.tensor(0.1)), TypeError, "LWR: bandwidth must be a number"),
        (lambda: LWR(bandwidth="0.1"), TypeError, "LWR: bandwidth"),
        (lambda: LWR(bandwidth=[]), ValueError, "LWR: bandwidth"),
        (lambda: LWR(cutoff=torch.tensor(0.1)), TypeError, "LWR: cutoff"),
        (lambda: LWR(weighted=1), TypeError, "LWR: weighted must be a bool"),
        (lambda: RBFN(3, width=torch.tensor(1.0)), TypeError, "RBFN: width"),
        (lambda: RBFN(3, tol=-1.0), ValueError, "RBFN: tol"),
        (lambda: LMN(3, max_iter=0), ValueError, "LMN: max_iter"),
        (lambda: LMN(3.0), TypeError, "LMN: n_centers must be an int"),
        (lambda: LMN(3, fitting=None), TypeError, "LMN: fitting"),
        (lambda: LLM((3, 3), bias=1), TypeError, "LLM: bias must be a bool"),
        (lambda: KSOM((3, 3), k=10), ValueError, "KSOM: k must be <= the number of units 9"),
        (lambda: CP((3, 3), seed=1.5), TypeError, "CP: seed must be an int"),
        (lambda: CP((3, 3), seed=2**70), ValueError, "CP: seed"),
        (lambda: CP((3, 3), domain_factor=math.nan), ValueError, "CP: domain_factor"),
        (lambda: CP((3, 3), schedule=SOMSchedule(epochs=0)), ValueError, "SOMSchedule: epochs"),
        (lambda: CP((3, 3), schedule={"epochs": 2.5}), TypeError, "SOMSchedule: epochs"),
    ],
)
def test_bad_scalars_name_the_argument_with_one_prefix(build, error, message):
    with pytest.raises(error, match=message.replace("(", r"\(")) as err:
        build()
    # "RBFN: KMeans: tol ..." would be a doubled prefix.
    assert "KMeans" not in str(err.value) and str(err.value).count(": ") == 1


def test_warnings_point_at_the_callers_line():
    x = torch.tensor([[0.0]] * 5 + [[1.0]] * 5, dtype=torch.float64)
    with pytest.warns(RuntimeWarning, match="Voronoi") as record:
        LLM((1, 3), schedule=SOMSchedule(epochs=2), seed=0).fit(x, 2 * x + 1)
    assert {w.filename for w in record} == {__file__}
    x, theta = arm(n=40)
    with pytest.warns(RuntimeWarning, match="rank deficient") as record:
        LMN(30, seed=0, fitting="global").fit(x, theta)
    assert {w.filename for w in record} == {__file__}
    with pytest.warns(RuntimeWarning, match="Voronoi") as record:
        LLM.fit_ensemble([LLM((1, 3), schedule=SOMSchedule(epochs=2), seed=0)], [x[:1].expand(10, 2).clone()], [theta[:10]])
    assert {w.filename for w in record} == {__file__}


def test_models_follow_the_device(make, device):
    x, theta = arm(device=device)
    model = make().fit(x, theta)
    assert model(x).device.type == device.type
    assert model.in_domain(x).device.type == device.type


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a second device")
def test_a_device_mismatch_is_a_clear_error(make):
    x, theta = arm()
    model = make().fit(x, theta)
    with pytest.raises(ValueError, match="fitted state is on cpu"):
        model(x.cuda())
    with pytest.raises(ValueError, match="one device"):
        make().fit(x, theta.cuda())


def test_a_state_saved_before_the_options_travelled_still_loads(data):
    model = KSOM((3, 3), k=4, schedule=SHORT, seed=0).fit(*data)
    legacy = {k: v for k, v in model.state_dict().items() if not k.endswith("_extra_state")}
    fresh = KSOM((3, 3), k=4)
    fresh.load_state_dict(legacy)
    torch.testing.assert_close(fresh(data[0]), model(data[0]), rtol=0, atol=0)
