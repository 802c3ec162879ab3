"""InputMetric (per-dimension input weights on standardized inputs) and select_input_scale, against references
written here: the wrapped model equals the model fitted on inputs transformed by hand, and the selection follows
its coordinate-search rule and finds the direction a synthetic anisotropic map needs."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
import torch
import yaml

from torchik.exceptions import NotFittedError
from torchik.models import CP, KSOM, LLM, LMN, LWR, RBFN
from torchik.models.metric import InputMetric, select_input_scale
from torchik.quantizers import SOMSchedule

# Unweighted raw inputs make some of the small test fits rank deficient (a warning); the comparisons hold regardless.
pytestmark = pytest.mark.filterwarnings("ignore:.*rank deficient")

CONFIG = Path(__file__).resolve().parents[1] / "configs" / "tuned_ard.yaml"


def _data(n=300, seed=0):
    g = torch.Generator().manual_seed(seed)
    x = torch.rand(n, 2, generator=g, dtype=torch.float64) * torch.tensor([2.0, 0.5], dtype=torch.float64)
    theta = torch.stack([torch.sin(3 * x[:, 0]) + x[:, 1], x[:, 0] * x[:, 1]], dim=-1)
    return x, theta


def _by_hand(x, train_x, w, standardize=True):
    """z = (x − mean) ⊙ (w / std) with the training inputs' mean and (unbiased) standard deviation."""
    if not standardize:
        return x * torch.tensor(w, dtype=x.dtype)
    return (x - train_x.mean(0)) * (torch.tensor(w, dtype=x.dtype) / train_x.std(0))


BUILDERS = {
    "RBFN": lambda: RBFN(20, seed=0),
    "LMN": lambda: LMN(15, seed=0),
    "LWR": lambda: LWR(bandwidth=0.3, degree=2),
    "LLM": lambda: LLM((4, 4), schedule=SOMSchedule(epochs=3), seed=0),
    "KSOM": lambda: KSOM((4, 4), 6, schedule=SOMSchedule(epochs=3), seed=0),
    "CP": lambda: CP((4, 4), schedule=SOMSchedule(epochs=3), seed=0),
}


@pytest.mark.parametrize("name", list(BUILDERS))
@pytest.mark.parametrize("standardize", [True, False])
def test_wrapped_model_equals_the_model_on_hand_scaled_inputs(name, standardize):
    x, theta = _data()
    q = _data(40, seed=1)[0]
    w = (2.0, 0.5)
    wrapped = InputMetric(BUILDERS[name](), w, standardize=standardize).fit(x, theta)
    plain = BUILDERS[name]().fit(_by_hand(x, x, w, standardize), theta)
    zq = _by_hand(q, x, w, standardize)
    torch.testing.assert_close(wrapped(q), plain(zq), rtol=1e-10, atol=1e-12)
    assert torch.equal(wrapped.in_domain(q), plain.in_domain(zq))


class _SeesValidation(RBFN):
    """An RBFN whose ``fit`` takes a validation pair, as the GP's and the MLP's do, and records it."""

    def fit(self, x, theta, val=None):
        self.seen_val = val
        return super().fit(x, theta)


def test_validation_pair_is_rescaled_for_models_that_take_one():
    x, theta = _data(120)
    xv, tv = _data(40, seed=4)
    w = (2.0, 0.5)
    wrapped = InputMetric(_SeesValidation(10, seed=0), w).fit(x, theta, val=(xv, tv))
    seen_x, seen_theta = wrapped.model.seen_val
    torch.testing.assert_close(seen_x, _by_hand(xv, x, w), rtol=1e-12, atol=1e-14)
    assert torch.equal(seen_theta, tv)
    assert InputMetric(_SeesValidation(10, seed=0), w).fit(x, theta).model.seen_val is None
    with pytest.raises(ValueError, match="x_val"):
        InputMetric(_SeesValidation(10, seed=0), w).fit(x, theta, val=(xv[:, :1], tv))


def test_weights_change_the_fit_and_unit_weights_equal_standardizing():
    x, theta = _data()
    q = _data(40, seed=1)[0]
    unit = InputMetric(RBFN(20, seed=0)).fit(x, theta)
    ones = InputMetric(RBFN(20, seed=0), (1.0, 1.0)).fit(x, theta)
    torch.testing.assert_close(unit(q), ones(q), rtol=0, atol=0)
    weighted = InputMetric(RBFN(20, seed=0), (3.0, 1.0)).fit(x, theta)
    assert (weighted(q) - unit(q)).abs().max() > 1e-4


def test_step_by_step_equals_fit():
    x, theta = _data()
    q = _data(40, seed=1)[0]
    fitted = InputMetric(RBFN(12, seed=3), (1.5, 0.7)).fit(x, theta)
    stepped = InputMetric(RBFN(12, seed=3), (1.5, 0.7)).start(x, theta)
    for _ in range(stepped.max_steps):
        if stepped.step(x, theta):
            break
    torch.testing.assert_close(stepped(q), fitted(q), rtol=1e-10, atol=1e-12)


def test_state_dict_round_trip_and_shapes():
    x, theta = _data()
    q = _data(12, seed=2)[0]
    model = InputMetric(LWR(bandwidth=0.4), (2.0, 1.0)).fit(x, theta)
    fresh = InputMetric(LWR(bandwidth=0.4), (2.0, 1.0))
    fresh.load_state_dict(model.state_dict())
    torch.testing.assert_close(fresh(q), model(q), rtol=0, atol=0)
    assert model(q.reshape(3, 4, 2)).shape == (3, 4, 2)
    torch.testing.assert_close(model(q.reshape(3, 4, 2)).reshape(12, 2), model(q), rtol=1e-12, atol=1e-14)
    one_by_one = torch.cat([model(q[i : i + 1]) for i in range(12)])
    torch.testing.assert_close(one_by_one, model(q), rtol=1e-10, atol=1e-12)
    assert model(q.float()).dtype == torch.float32


def test_unfitted_and_bad_arguments():
    with pytest.raises(NotFittedError):
        InputMetric(RBFN(5))(torch.zeros(3, 2, dtype=torch.float64))
    with pytest.raises(TypeError, match="LocalModel"):
        InputMetric(torch.nn.Linear(2, 2))
    with pytest.raises(TypeError, match="LocalModel"):
        InputMetric(InputMetric(RBFN(5)))
    with pytest.raises(ValueError, match="scale"):
        InputMetric(RBFN(5), (1.0, -2.0))
    with pytest.raises(TypeError, match="scale"):
        InputMetric(RBFN(5), "1,2")
    x, theta = _data()
    with pytest.raises(ValueError, match="3 weights but x has 2 coordinates"):
        InputMetric(RBFN(5), (1.0, 1.0, 1.0)).fit(x, theta)
    with pytest.raises(ValueError, match="factors must not contain 1"):
        select_input_scale(lambda: RBFN(5, seed=0), x, theta, x, theta, factors=(0.5, 1.0))
    with pytest.raises(TypeError, match="build must be a callable"):
        select_input_scale(RBFN(5), x, theta, x, theta)
    with pytest.raises(TypeError, match="build must return a LocalModel"):
        select_input_scale(lambda: torch.nn.Linear(2, 2), x, theta, x, theta)
    with pytest.raises(ValueError, match="x_val"):
        select_input_scale(lambda: RBFN(5, seed=0), x, theta, x[:, :1], theta)


def _val_ms(build, w, x, theta, xv, tv):
    """Validation MS (mean over joints of the per-joint MSE) of the model fitted on hand-scaled inputs."""
    model = build().fit(_by_hand(x, x, w), theta)
    with torch.no_grad():
        return float((model(_by_hand(xv, x, w)) - tv).pow(2).mean(0).mean())


def test_selection_follows_the_coordinate_search_rule():
    x, theta = _data(200)
    xv, tv = _data(80, seed=5)
    build = lambda: LWR(bandwidth=0.5)  # noqa: E731
    factors = (0.5, 2.0)
    sel = select_input_scale(build, x, theta, xv, tv, factors=factors, rounds=1)
    # Reference: from (1, 1), coordinate 0 then coordinate 1, each keeping the best of {current, ×0.5, ×2}.
    w = [1.0, 1.0]
    best = _val_ms(build, tuple(w), x, theta, xv, tv)
    for j in range(2):
        current = list(w)
        for f in factors:
            cand = list(current)
            cand[j] *= f
            ms = _val_ms(build, tuple(cand), x, theta, xv, tv)
            if ms < best:
                best, w = ms, cand
    assert sel.scale == tuple(w)
    assert math.isclose(sel.val_ms, best, rel_tol=1e-9)
    assert len(sel.trials) == 1 + 2 * len(factors)
    assert min(ms for _, ms in sel.trials) == pytest.approx(sel.val_ms, rel=1e-12)


def test_selection_over_re_splits_scores_the_mean_validation_ms():
    (x1, t1), (x2, t2) = _data(200, seed=0), _data(200, seed=1)
    (v1, w1), (v2, w2) = _data(80, seed=2), _data(80, seed=3)
    build = lambda: LWR(bandwidth=0.5)  # noqa: E731
    sel = select_input_scale(build, [x1, x2], [t1, t2], [v1, v2], [w1, w2], factors=(0.5, 2.0), rounds=1)
    for weights, ms in sel.trials:
        mean = (_val_ms(build, weights, x1, t1, v1, w1) + _val_ms(build, weights, x2, t2, v2, w2)) / 2
        assert math.isclose(ms, mean, rel_tol=1e-9), weights
    # The model returned is the one fitted on the first split.
    torch.testing.assert_close(sel.model(v1), build().fit(_by_hand(x1, x1, sel.scale), t1)(_by_hand(v1, x1, sel.scale)))
    with pytest.raises(ValueError, match="same number of re-splits"):
        select_input_scale(build, [x1, x2], [t1, t2], [v1], [w1])


@pytest.mark.parametrize("swap", [False, True])
def test_selection_weighs_the_coordinate_the_map_varies_along(swap):
    # θ = sin(4 x0) varies fast along x0 and not at all along x1 (both inputs uniform on [0, 1]): a fixed-width
    # kernel wants a short length scale along x0 and a long one along x1, i.e. w0 > w1. Swapping the columns
    # must swap the weights.
    g = torch.Generator().manual_seed(0)
    x = torch.rand(400, 2, generator=g, dtype=torch.float64)
    xv = torch.rand(200, 2, generator=g, dtype=torch.float64)
    f = lambda a: torch.sin(4 * a[:, :1])  # noqa: E731
    theta, tv = f(x), f(xv)
    if swap:
        x, xv = x.flip(1), xv.flip(1)
    sel = select_input_scale(lambda: LWR(bandwidth=0.6), x, theta, xv, tv, factors=(0.5, 2.0), rounds=3)
    fast, slow = (1, 0) if swap else (0, 1)
    assert sel.scale[fast] / sel.scale[slow] >= 4.0
    unit = _val_ms(lambda: LWR(bandwidth=0.6), (1.0, 1.0), x, theta, xv, tv)
    assert sel.val_ms < 0.5 * unit


def test_shipped_tuned_ard_config_instantiates():
    classes = {"RBFN": RBFN, "LMN": LMN, "LWR": LWR, "LLM": LLM, "KSOM": KSOM, "CP": CP}
    config = yaml.safe_load(CONFIG.read_text())
    assert sorted(config) == ["hp6", "planar2r", "puma560"]
    for robot, models in config.items():
        assert sorted(models) == sorted(classes), robot
        m = 2 if robot == "planar2r" else 3
        for name, entry in models.items():
            kwargs = dict(entry["settings"])
            if "schedule" in kwargs:
                kwargs["schedule"] = SOMSchedule(**kwargs["schedule"])
            if "grid" in kwargs:
                kwargs["grid"] = tuple(kwargs["grid"])
            scale = entry["scale"]
            # null weights: the selection kept the tuned model (raw inputs; LWR: standardized, unit weights).
            assert entry["standardize"] == (scale is not None or name == "LWR"), (robot, name)
            model = InputMetric(classes[name](**kwargs, seed=0), None if scale is None else tuple(scale),
                                standardize=entry["standardize"])
            assert (scale is None or len(model.scale) == m) and not model.is_fitted
