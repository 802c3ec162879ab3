"""The tuning settings beyond the study (issue #11): width_factor and ridge (RBFN, LMN), degree 2 (LLM, KSOM).

Every reference is written here from the model's equations with torch.linalg, not with the code under test.
"""

from __future__ import annotations

import io
import math
import warnings

import pytest
import torch

from torchik.models import KSOM, LLM, LMN, RBFN
from torchik.quantizers import SOMSchedule

SHORT = SOMSchedule(epochs=5)


def planar(n: int = 400, seed: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
    """Random joint angles of the study's planar arm (L1 = 0.10 m, L2 = 0.07 m) and their positions."""
    g = torch.Generator().manual_seed(seed)
    t = torch.stack([torch.rand(n, generator=g) * math.pi / 2, 0.3 + torch.rand(n, generator=g) * 2.5], -1).double()
    x = torch.stack([0.1 * t[:, 0].cos() + 0.07 * t.sum(-1).cos(), 0.1 * t[:, 0].sin() + 0.07 * t.sum(-1).sin()], -1)
    return x, t


def responses(x: torch.Tensor, c: torch.Tensor, width: float) -> torch.Tensor:
    """Normalized Gaussian responses z_i(x) = exp(−‖x − c_i‖²/(2γ²)) / Σ_j exp(−‖x − c_j‖²/(2γ²))."""
    d2 = ((x[:, None, :] - c[None]) ** 2).sum(-1)
    e = torch.exp(-(d2 - d2.amin(1, keepdim=True)) / (2 * width**2))
    return e / e.sum(1, keepdim=True)


def quad(d: torch.Tensor) -> torch.Tensor:
    """[1, d_1, ..., d_m, d_a d_b for a <= b] written out with loops."""
    m = d.shape[-1]
    cols = [torch.ones_like(d[..., 0])] + [d[..., a] for a in range(m)]
    cols += [d[..., a] * d[..., b] for a in range(m) for b in range(a, m)]
    return torch.stack(cols, -1)


# ---------------------------------------------------------------------------------------------- width_factor
@pytest.mark.filterwarnings("ignore:.*rank deficient:RuntimeWarning")  # wide units: expected here
@pytest.mark.parametrize("cls", [RBFN, LMN])
def test_width_factor_multiplies_the_rule_and_the_given_width(cls):
    x, t = planar()
    model = cls(12, width_factor=5.0, seed=0).fit(x, t)
    c = model.centers_
    dmax = max(float((c[i] - c[j]).norm()) for i in range(12) for j in range(12))
    assert float(model.width_) == pytest.approx(5.0 * dmax / math.sqrt(2 * 12), rel=1e-12)
    given = cls(12, width=0.02, width_factor=3.0, seed=0).fit(x, t)
    assert float(given.width_) == pytest.approx(0.06, rel=1e-12)


def test_wider_rbfn_equals_the_hand_written_fit_with_that_width():
    x, t = planar()
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # well posed: the reference is then unique
        model = RBFN(15, width_factor=2.0, seed=0).fit(x, t)
    z = responses(x, model.centers_, float(model.width_))
    w = torch.linalg.lstsq(z, t, driver="gelsd").solution
    q = x[:20] + 1e-3
    torch.testing.assert_close(model(q), responses(q, model.centers_, float(model.width_)) @ w, rtol=1e-6, atol=1e-8)


# ---------------------------------------------------------------------------------------------- ridge
@pytest.mark.parametrize("ridge", [1e-8, 1e-4, 1e-1])
def test_rbfn_ridge_is_ridge_on_the_study_form_with_a_free_bias(ridge):
    x, t = planar()
    model = RBFN(20, width_factor=6.0, ridge=ridge, seed=0).fit(x, t)
    c, width = model.centers_, float(model.width_)
    z = responses(x, c, width)
    # θ = b + Σ z_i m_i: design [1, z], penalty λ s ‖m‖², s = tr(zᵀz)/Q, b unpenalized.
    a = torch.cat([torch.ones(len(x), 1, dtype=x.dtype), z], 1)
    s = torch.trace(z.T @ z) / 20
    penalty = torch.diag(torch.cat([torch.zeros(1, dtype=x.dtype), torch.full((20,), ridge * float(s), dtype=x.dtype)]))
    beta = torch.linalg.solve(a.T @ a + penalty, a.T @ t)
    q = x[:30] * 1.01
    aq = torch.cat([torch.ones(30, 1, dtype=x.dtype), responses(q, c, width)], 1)
    torch.testing.assert_close(model(q), aq @ beta, rtol=1e-7, atol=1e-9)


def test_rbfn_ridge_zero_is_ordinary_least_squares_and_large_ridge_shrinks_to_the_mean():
    x, t = planar()
    plain = RBFN(20, seed=0).fit(x, t)
    zero = RBFN(20, ridge=0.0, seed=0).fit(x, t)
    torch.testing.assert_close(zero(x), plain(x), rtol=0, atol=0)
    huge = RBFN(20, ridge=1e6, seed=0).fit(x, t)
    # Every unit weight tends to the one free bias, the least-squares constant: the mean of θ.
    torch.testing.assert_close(huge(x[:10]), t.mean(0).expand(10, -1), rtol=0, atol=1e-4)


@pytest.mark.parametrize("bias", [True, False])
def test_lmn_global_ridge_equals_the_augmented_least_squares(bias):
    x, t = planar()
    ridge, q = 1e-3, 6
    model = LMN(q, fitting="global", bias=bias, width_factor=3.0, ridge=ridge, seed=0).fit(x, t)
    c, width = model.centers_, float(model.width_)

    def features(xx):
        z = responses(xx, c, width)
        local = (torch.cat([torch.ones(len(xx), q, 1, dtype=xx.dtype), xx[:, None] - c[None]], 2) if bias
                 else xx[:, None].expand(-1, q, -1))
        return (z[:, :, None] * local).reshape(len(xx), -1)

    f = features(x)
    p = f.shape[1] // q
    # Penalty rows sqrt(λ s_j) (I − 11ᵀ/Q) on feature j's coefficients, s_j the mean of ‖f_{·(i,j)}‖² over i.
    proj = torch.eye(q, dtype=x.dtype) - 1.0 / q
    rows = []
    for j in range(p):
        s_j = (f[:, j::p] ** 2).sum(0).mean()
        r = torch.zeros(q, q * p, dtype=x.dtype)
        r[:, j::p] = proj * math.sqrt(ridge * float(s_j))
        rows.append(r)
    a = torch.cat([f, *rows])
    b = torch.cat([t, torch.zeros(q * p, t.shape[1], dtype=x.dtype)])
    coef = torch.linalg.lstsq(a, b, driver="gelsd").solution
    queries = x[:25] + 2e-3
    torch.testing.assert_close(model(queries), features(queries) @ coef, rtol=1e-7, atol=1e-9)


def test_lmn_local_ridge_shrinks_each_cell_towards_the_global_slopes():
    x, t = planar()
    ridge = 0.3
    model = LMN(5, ridge=ridge, fitting="local", seed=0).fit(x, t)
    c = model.centers_
    labels = ((x[:, None] - c[None]) ** 2).sum(-1).argmin(1)
    glob = torch.linalg.lstsq(torch.cat([torch.ones(len(x), 1, dtype=x.dtype), x], 1), t).solution
    for i in range(5):
        xi, ti = x[labels == i], t[labels == i]
        a = torch.cat([torch.ones(len(xi), 1, dtype=x.dtype), xi - c[i]], 1)
        prior = torch.cat([(glob[:1] + c[i] @ glob[1:]), glob[1:]])  # the global map in the cell's coordinates
        s = ((xi - c[i]) ** 2).sum(0).mean()  # mean diagonal of the slope Gram matrix
        pen = torch.diag(torch.tensor([0.0, ridge * float(s), ridge * float(s)], dtype=x.dtype))
        delta = torch.linalg.solve(a.T @ a + pen, a.T @ (ti - a @ prior))
        torch.testing.assert_close(model.coef_[i], prior + delta, rtol=1e-8, atol=1e-10)
    huge = LMN(5, ridge=1e6, fitting="local", seed=0).fit(x, t)
    torch.testing.assert_close(huge.coef_[:, 1:], glob[1:].expand(5, -1, -1), rtol=0, atol=1e-3)


@pytest.mark.parametrize("cls", [RBFN, LMN])
@pytest.mark.parametrize("kwargs", [{"width_factor": 0.0}, {"width_factor": -2.0}, {"width_factor": math.inf},
                                    {"ridge": -1e-3}, {"ridge": math.nan}])
def test_bad_width_factor_and_ridge_are_refused(cls, kwargs):
    name = next(iter(kwargs))
    with pytest.raises(ValueError, match=f"{cls.__name__}: {name} must be"):
        cls(4, **kwargs)


@pytest.mark.parametrize("cls", [RBFN, LMN])
def test_width_factor_and_ridge_must_be_numbers(cls):
    with pytest.raises(TypeError, match="width_factor must be a number"):
        cls(4, width_factor="2")
    with pytest.raises(TypeError, match="ridge must be a number"):
        cls(4, ridge=torch.tensor(1e-3))


# ---------------------------------------------------------------------------------------------- fit refits once
@pytest.mark.parametrize("make", [lambda: RBFN(10, width_factor=2.0, ridge=1e-6, seed=3),
                                  lambda: LMN(8, fitting="local", seed=3),
                                  lambda: LMN(8, fitting="global", ridge=1e-6, seed=3)])
def test_fit_equals_start_and_step_until_converged(make):
    x, t = planar()
    fitted = make().fit(x, t)
    stepped = make().start(x, t)
    for _ in range(stepped.max_steps):
        if stepped.step(x, t):
            break
    assert int(fitted.kmeans.n_iter_) == int(stepped.kmeans.n_iter_)
    for name in ("width_", "coef_", "domain_radius"):
        torch.testing.assert_close(getattr(fitted, name), getattr(stepped, name), rtol=0, atol=0)
    torch.testing.assert_close(fitted(x), stepped(x), rtol=0, atol=0)


# ---------------------------------------------------------------------------------------------- degree 2
def test_llm_quadratic_unit_map_is_the_cell_least_squares_on_the_quadratic_design():
    x, t = planar(800)
    model = LLM((2, 2), degree=2, schedule=SHORT, seed=0).fit(x, t)
    w = model.som.prototypes[0]
    win = ((x[:, None] - w[None]) ** 2).sum(-1).argmin(1)
    for i in range(4):
        coef = torch.linalg.lstsq(quad(x[win == i] - w[i]), t[win == i], driver="gelsd").solution
        torch.testing.assert_close(model.coef_[i], coef, rtol=1e-6, atol=1e-8)
    q = x[:40] * 0.999
    wq = ((q[:, None] - w[None]) ** 2).sum(-1).argmin(1)
    expected = torch.einsum("bp,bpn->bn", quad(q - w[wq]), model.coef_[wq])
    torch.testing.assert_close(model(q), expected, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("m", [1, 2, 3])
def test_quadratic_maps_reproduce_quadratic_functions(m):
    g = torch.Generator().manual_seed(m)
    x = torch.rand(500, m, generator=g, dtype=torch.float64)
    a = torch.randn(m, m, 2, generator=g, dtype=torch.float64)
    t = torch.einsum("bi,ijn,bj->bn", x, a, x) + x.sum(-1, keepdim=True) - 0.3
    q = torch.rand(30, m, generator=g, dtype=torch.float64) * 0.8 + 0.1
    expected = torch.einsum("bi,ijn,bj->bn", q, a, q) + q.sum(-1, keepdim=True) - 0.3
    llm = LLM((2, 2), degree=2, schedule=SHORT, seed=0).fit(x, t)
    torch.testing.assert_close(llm(q), expected, rtol=0, atol=1e-9)


@pytest.mark.filterwarnings("ignore:LLM.*Voronoi cell:RuntimeWarning")  # the affine reference's small cells
def test_llm_small_cells_keep_their_affine_map_and_warn():
    x, t = planar(120)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        quadratic = LLM((6, 6), degree=2, schedule=SHORT, seed=1).fit(x, t)
    affine = LLM((6, 6), schedule=SHORT, seed=1).fit(x, t)
    w = quadratic.som.prototypes[0]
    counts = torch.bincount(((x[:, None] - w[None]) ** 2).sum(-1).argmin(1), minlength=36)
    small = counts < 6
    assert bool(small.any()) and bool((~small).any())
    assert any("for a quadratic map; they keep their affine map" in str(c.message) for c in caught)
    torch.testing.assert_close(quadratic.coef_[small, :3], affine.coef_[small], rtol=0, atol=0)
    assert bool((quadratic.coef_[small, 3:] == 0).all())


def test_ksom_quadratic_is_the_intercept_of_the_quadratic_fit_through_the_k_nearest_prototypes():
    x, t = planar(600)
    k = 9
    model = KSOM((5, 5), k=k, degree=2, schedule=SHORT, seed=0).fit(x, t)
    protos = model.prototypes
    px, pt = protos[:, :2], protos[:, 2:]
    q = x[:25] + 1e-3
    expected = []
    for xq in q:
        idx = ((px - xq) ** 2).sum(-1).argsort()[:k]
        coef = torch.linalg.lstsq(quad(px[idx] - xq), pt[idx], driver="gelsd").solution
        expected.append(coef[0])  # the fit's value at the query, d = 0
    torch.testing.assert_close(model(q), torch.stack(expected), rtol=1e-6, atol=1e-8)


def test_ksom_degree_1_is_unchanged_by_the_degree_option():
    x, t = planar(300)
    a = KSOM((4, 4), k=6, schedule=SHORT, seed=0).fit(x, t)
    b = KSOM((4, 4), k=6, degree=1, schedule=SHORT, seed=0).fit(x, t)
    torch.testing.assert_close(a(x), b(x), rtol=0, atol=0)


@pytest.mark.parametrize("cls", [LLM, KSOM])
def test_bad_degree_is_refused(cls):
    with pytest.raises(ValueError, match="degree must be 1 .* or 2"):
        cls((3, 3), degree=3)
    with pytest.raises(ValueError, match="degree must be >= 1"):
        cls((3, 3), degree=0)
    with pytest.raises(TypeError, match="degree must be an int"):
        cls((3, 3), degree=2.0)
    with pytest.raises(ValueError, match="degree=2 needs bias=True"):
        cls((3, 3), degree=2, bias=False)


def test_fit_ensemble_refuses_mixed_degrees():
    x, t = planar(200)
    with pytest.raises(ValueError, match="equal hyper-parameters"):
        LLM.fit_ensemble([LLM((2, 2), schedule=SHORT), LLM((2, 2), degree=2, schedule=SHORT)], [x, x], [t, t])


# ---------------------------------------------------------------------------------------------- saved settings
@pytest.mark.parametrize(
    "tuned, fresh, settings",
    [
        (lambda: RBFN(9, width_factor=4.0, ridge=1e-5, seed=0), lambda: RBFN(9), {"width_factor": 4.0, "ridge": 1e-5}),
        (lambda: LMN(7, fitting="global", width_factor=2.0, ridge=1e-6, seed=0), lambda: LMN(7),
         {"width_factor": 2.0, "ridge": 1e-6, "fitting": "global"}),
        (lambda: LLM((3, 3), degree=2, schedule=SHORT, seed=0), lambda: LLM((3, 3)), {"degree": 2}),
        (lambda: KSOM((4, 4), k=10, degree=2, schedule=SHORT, seed=0), lambda: KSOM((4, 4)), {"degree": 2, "k": 10}),
    ],
)
def test_saved_models_carry_the_new_settings(tuned, fresh, settings):
    x, t = planar(300)
    model = tuned().fit(x, t)
    buffer = io.BytesIO()
    torch.save(model.state_dict(), buffer)
    buffer.seek(0)
    loaded = fresh()
    loaded.load_state_dict(torch.load(buffer, weights_only=True))
    for key, value in settings.items():
        assert getattr(loaded, key) == value
    torch.testing.assert_close(loaded(x), model(x), rtol=0, atol=0)


def test_ksom_state_saved_before_degree_loads_as_affine():
    x, t = planar(300)
    model = KSOM((4, 4), k=6, schedule=SHORT, seed=0).fit(x, t)
    state = model.state_dict()
    state["_extra_state"] = {k: v for k, v in state["_extra_state"].items() if k != "degree"}
    loaded = KSOM((4, 4), k=10, degree=2)
    loaded.load_state_dict(state)
    assert loaded.degree == 1 and loaded.k == 6
    torch.testing.assert_close(loaded(x), model(x), rtol=0, atol=0)


# ---------------------------------------------------------------------------------------------- linalg additions
def test_solve_normal_equations_rcond_lowers_the_rank_floor():
    from torchik.linalg import solve_normal_equations

    gram = torch.diag(torch.tensor([1.0, 1e-14], dtype=torch.float64))
    rhs = torch.tensor([[2.0], [3e-14]], dtype=torch.float64)
    default = solve_normal_equations(gram, rhs, warn=False)
    assert bool(default.deficient) and float(default.solution[1, 0]) == 0.0  # truncated: minimum norm
    lowered = solve_normal_equations(gram, rhs, warn=False, rcond=1e-16)
    assert not bool(lowered.deficient)
    torch.testing.assert_close(lowered.solution, torch.tensor([[2.0], [3.0]], dtype=torch.float64))


def test_quadratic_features_are_the_upper_triangle_row_by_row():
    from torchik.linalg import quadratic_features

    d = torch.tensor([[2.0, 3.0, 5.0]])
    torch.testing.assert_close(quadratic_features(d), torch.tensor([[4.0, 6.0, 10.0, 9.0, 15.0, 25.0]]))


def test_normal_equations_are_the_accumulated_gram_and_rhs():
    from torchik.linalg import normal_equations

    g = torch.Generator().manual_seed(0)
    a, b, w = (torch.rand(30, 4, generator=g), torch.rand(30, 2, generator=g), torch.rand(30, generator=g))
    gram, rhs, dtype = normal_equations([(a[:10], b[:10], w[:10]), (a[10:], b[10:], w[10:])])
    assert gram.dtype == torch.float64 and dtype == torch.float32
    ad, bd, wd = a.double(), b.double(), w.double()
    torch.testing.assert_close(gram, ad.T @ (wd[:, None] * ad))
    torch.testing.assert_close(rhs, ad.T @ (wd[:, None] * bd))


@pytest.mark.filterwarnings("ignore:.*rank deficient:RuntimeWarning")  # the truncated comparison fit
def test_tiny_ridges_are_solved_under_the_default_rank_floor():
    # Wide units: the Gram matrix's small eigenvalues sit below the default floor, and a ridge of 1e-12
    # must decide the solution rather than the floor's truncation.
    x, t = planar()
    model = RBFN(40, width_factor=8.0, ridge=1e-12, seed=0).fit(x, t)
    z = responses(x, model.centers_, float(model.width_))
    a = torch.cat([torch.ones(len(x), 1, dtype=x.dtype), z], 1)
    s = torch.trace(z.T @ z) / 40
    penalty = torch.diag(torch.cat([torch.zeros(1, dtype=x.dtype), torch.full((40,), 1e-12 * float(s), dtype=x.dtype)]))
    beta = torch.linalg.solve(a.T @ a + penalty, a.T @ t)
    torch.testing.assert_close(model(x), a @ beta, rtol=0, atol=1e-5)
    truncated = RBFN(40, width_factor=8.0, seed=0).fit(x, t)
    assert float(((model(x) - a @ beta) ** 2).mean()) < float(((truncated(x) - a @ beta) ** 2).mean())


# ---------------------------------------------------------------------------------------------- refit
@pytest.mark.parametrize("cls, extra", [(RBFN, {}), (LMN, {}), (LMN, {"fitting": "global"})])
def test_refit_with_new_width_and_ridge_equals_a_fresh_fit(cls, extra):
    x, t = planar()
    model = cls(12, seed=4, **extra).fit(x, t)
    model.width_factor, model.ridge = 3.0, 1e-8
    assert model.refit(x, t) is model
    fresh = cls(12, width_factor=3.0, ridge=1e-8, seed=4, **extra).fit(x, t)
    torch.testing.assert_close(model.coef_, fresh.coef_, rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(model(x), fresh(x), rtol=1e-12, atol=1e-12)


def test_refit_after_loading_a_state_and_its_errors():
    x, t = planar()
    model = LMN(10, seed=1).fit(x, t)
    loaded = LMN(10)
    loaded.load_state_dict(model.state_dict())
    loaded.ridge = 0.5
    loaded.refit(x, t)
    torch.testing.assert_close(loaded(x), LMN(10, ridge=0.5, seed=1).fit(x, t)(x), rtol=1e-10, atol=1e-12)
    from torchik.exceptions import NotFittedError

    with pytest.raises(NotFittedError, match="before refit"):
        RBFN(5).refit(x, t)
    with pytest.raises(ValueError, match="fitted with widths"):
        model.refit(x[:, :1], t)
    model.ridge = -1.0
    with pytest.raises(ValueError, match="ridge must be"):
        model.refit(x, t)


@pytest.mark.parametrize("make", [lambda: LLM((3, 3), degree=2, schedule=SHORT, seed=2),
                                  lambda: KSOM((4, 4), k=7, schedule=SHORT, seed=2)])
def test_som_model_fit_equals_start_and_step(make):
    x, t = planar(300)
    fitted = make().fit(x, t)
    stepped = make().start(x, t)
    for _ in range(stepped.max_steps):
        if stepped.step(x, t):
            break
    torch.testing.assert_close(fitted.som.prototypes, stepped.som.prototypes, rtol=0, atol=0)
    torch.testing.assert_close(fitted(x), stepped(x), rtol=0, atol=0)
    torch.testing.assert_close(fitted.domain_radius, stepped.domain_radius, rtol=0, atol=0)


def test_degree_changed_after_fit():
    x, t = planar(300)
    ksom = KSOM((4, 4), k=10, schedule=SHORT, seed=0).fit(x, t)
    quadratic = KSOM((4, 4), k=10, degree=2, schedule=SHORT, seed=0).fit(x, t)
    ksom.degree = 2  # nothing is fitted per degree: the same as fitting with degree 2
    torch.testing.assert_close(ksom(x), quadratic(x), rtol=0, atol=0)
    with pytest.raises(ValueError, match="degree must be 1"):
        ksom.degree = 3
    llm = LLM((2, 2), schedule=SHORT, seed=0).fit(x, t)
    llm.degree = 2
    with pytest.raises(ValueError, match="refit after changing degree"):
        llm(x)
