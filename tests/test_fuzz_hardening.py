"""Hypothesis fuzz battery over the hardened surfaces; every case asserts its outcome.

* ``load_robot`` on random forests of links (several roots, any base and end link): the FK of what loads
  equals the product of the test's own origins and joint motions, everything else is one ``ValueError``
  naming ``load_robot`` and the file, and a request that has an answer always loads.
* LWR on duplicate-heavy data: the neighbour-list path (duplicates merged) equals the weighted local affine
  fit written here over the unmerged samples.
* LMN and LLM in random units: an affine map is reproduced.
* Every model against every dtype: float32/float64 fit, anything else is a ``TypeError`` naming the model,
  the argument and the dtype.
* The Ray backend's settings: accepted exactly when valid, else a ``TypeError``/``ValueError`` naming it.
"""

from __future__ import annotations

import importlib.util
import math
import warnings

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from test_robots_trees import reference_pose, urdf
from torchik.models import CP, KSOM, LLM, LMN, LWR, RBFN
from torchik.quantizers import SOMSchedule
from torchik.robots import load_robot

FUZZ = settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])

# ---------------------------------------------------------------------------------------------- URDF forests

coordinate = st.floats(-1.0, 1.0, allow_nan=False)
angle = st.floats(-math.pi, math.pi, allow_nan=False)
axis = st.tuples(coordinate, coordinate, coordinate).filter(lambda a: math.sqrt(sum(v * v for v in a)) > 0.1)


@st.composite
def forests(draw):
    """Links ``l0..l{n-1}``; each later link hangs from an earlier one or starts a new tree."""
    n = draw(st.integers(2, 7))
    joints = []
    for i in range(1, n):
        parent = draw(st.one_of(st.none(), st.integers(0, i - 1)))
        if parent is None:
            continue  # l{i} is another root
        kind = draw(st.sampled_from(["revolute", "prismatic", "fixed"]))
        joints.append((f"j{i}", f"l{parent}", f"l{i}", draw(st.tuples(coordinate, coordinate, coordinate)),
                       draw(st.tuples(angle, angle, angle)), None if kind == "fixed" else draw(axis), kind))
    links = [f"l{i}" for i in range(n)]
    base = draw(st.one_of(st.none(), st.sampled_from(links)))
    end = draw(st.one_of(st.none(), st.sampled_from(links)))
    return links, joints, base, end


def _path(joints, base, end):
    """Joints from ``base`` (None: the root) down to ``end``, or None when ``base`` is not above ``end``."""
    by_child = {j[2]: j for j in joints}
    names, link = [], end
    while link in by_child and link != base:
        names.append(by_child[link][0])
        link = by_child[link][1]
    if base is not None and link != base:
        return None
    return link, names[::-1]


@FUZZ
@given(forests())
def test_load_robot_on_random_forests(tmp_path, forest):
    links, joints, base, end = forest
    if not joints:
        return
    path = tmp_path / "forest.urdf"
    path.write_text(urdf(joints, links_first=links))
    kinds = {j[0]: j[6] for j in joints}
    expected = None if end is None else _path(joints, base, end)
    loadable = expected is not None and any(kinds[n] != "fixed" for n in expected[1])
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)  # finger and joint-count warnings: not the point here
            robot = load_robot(path, base_link=base, end_link=end)
    except ValueError as err:
        assert str(err).startswith("load_robot: ") and "forest.urdf" in str(err)
        assert not loadable, f"a valid request was refused: {err}"
        return
    root, names = _path(joints, base, robot.end_link)
    assert robot.base_link == root and robot.joint_names == [n for n in names if kinds[n] != "fixed"]
    theta = torch.rand(3, robot.dof, generator=torch.Generator().manual_seed(0), dtype=torch.float64) * 0.04
    pose = robot.fk_pose(theta)
    for i in range(3):
        torch.testing.assert_close(pose[i], reference_pose(joints, names, theta[i].tolist()), rtol=0, atol=1e-13)


# ---------------------------------------------------------------------------------------------- LWR duplicates


def lwr_reference(x, theta, q, sigma, cutoff):
    """The weighted local affine fit of one query, from its definition, over every (unmerged) sample.

    Returns None where the kept samples do not determine the affine map (fewer than 4 affinely independent
    points): the model's minimum-norm answer there is a convention, not the definition.
    """
    w = np.exp(-0.5 * (((x - q) / sigma) ** 2).sum(-1))
    keep = w > cutoff
    if not keep.any():
        keep = w == w.max()
    a = np.concatenate([np.ones((x.shape[0], 1)), x - q], axis=1)[keep]
    if np.linalg.matrix_rank(a) < a.shape[1]:
        return None
    root = np.sqrt(w[keep] / w[keep].max())[:, None]
    coef, *_ = np.linalg.lstsq(a * root, theta[keep] * root, rcond=None)
    return coef[0]


@FUZZ
@given(seed=st.integers(0, 2**31 - 1), counts=st.lists(st.integers(1, 40), min_size=6, max_size=12),
       cutoff=st.sampled_from([0.0, 1e-3, 0.2]))
def test_lwr_tree_path_on_duplicates_equals_the_definition(seed, counts, cutoff):
    g = torch.Generator().manual_seed(seed)
    distinct = torch.rand(len(counts), 3, generator=g, dtype=torch.float64)
    x = distinct.repeat_interleave(torch.tensor(counts), dim=0)
    theta = torch.rand(x.shape[0], 2, generator=g, dtype=torch.float64)  # duplicates with different outputs
    queries = torch.rand(5, 3, generator=g, dtype=torch.float64)
    model = LWR(bandwidth=0.4, cutoff=cutoff, search="tree").fit(x, theta)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # a query with fewer than 4 kept distinct points is rank deficient
        got = model(queries).numpy()
    assert np.isfinite(got).all()
    for q, row in zip(queries.numpy(), got):
        expected = lwr_reference(x.numpy(), theta.numpy(), q, 0.4, cutoff)
        if expected is not None:
            np.testing.assert_allclose(row, expected, rtol=1e-7, atol=1e-9)


# ---------------------------------------------------------------------------------------------- units


@FUZZ
@given(exponent=st.integers(-6, 8), mantissa=st.floats(1.0, 9.99), model=st.sampled_from(["LMN", "LMN-global", "LLM"]),
       slopes=st.lists(st.floats(-5.0, 5.0), min_size=4, max_size=4))
def test_affine_maps_are_reproduced_in_random_units(exponent, mantissa, model, slopes):
    unit = mantissa * 10.0**exponent
    g = torch.Generator().manual_seed(exponent + 10)
    x = torch.rand(300, 2, generator=g, dtype=torch.float64) * 0.2
    a = torch.tensor(slopes, dtype=torch.float64).reshape(2, 2)
    theta = 0.1 + x @ a
    make = {"LMN": lambda: LMN(8, seed=0), "LMN-global": lambda: LMN(4, seed=0, fitting="global"),
            "LLM": lambda: LLM((3, 3), schedule=SOMSchedule(epochs=3), seed=0)}[model]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        fitted = make().fit(x * unit, theta)
    torch.testing.assert_close(fitted(x * unit), theta, rtol=0, atol=1e-8 * (1 + a.abs().max().item()))


# ---------------------------------------------------------------------------------------------- dtypes

DTYPES = [torch.float16, torch.bfloat16, torch.float32, torch.float64, torch.complex64, torch.int64, torch.int32,
          torch.uint8, torch.bool]
MODELS = {"RBFN": lambda: RBFN(3, seed=0), "LMN": lambda: LMN(3, seed=0), "LWR": lambda: LWR(),
          "KSOM": lambda: KSOM((2, 2), k=2, schedule=SOMSchedule(epochs=1), seed=0),
          "LLM": lambda: LLM((2, 2), schedule=SOMSchedule(epochs=1), seed=0), "CP": lambda: CP((2, 2), seed=0)}


@FUZZ
@given(name=st.sampled_from(list(MODELS)), x_dtype=st.sampled_from(DTYPES), theta_dtype=st.sampled_from(DTYPES))
def test_every_dtype_fits_or_is_a_type_error_naming_it(name, x_dtype, theta_dtype):
    g = torch.Generator().manual_seed(0)
    x = (torch.rand(40, 2, generator=g, dtype=torch.float64) * 3).to(x_dtype)
    theta = (torch.rand(40, 2, generator=g, dtype=torch.float64) * 3).to(theta_dtype)
    good = (torch.float32, torch.float64)
    if x_dtype in good and theta_dtype in good:
        model = MODELS[name]().fit(x, theta)
        assert model(x).dtype == x_dtype and torch.isfinite(model(x)).all()
        return
    bad, dtype = ("x", x_dtype) if x_dtype not in good else ("theta", theta_dtype)
    with pytest.raises(TypeError, match=rf"^{name}\.fit: {bad} must be float32 or float64, got {dtype}"):
        MODELS[name]().fit(x, theta)


# ---------------------------------------------------------------------------------------------- Ray settings

anything = st.one_of(st.none(), st.booleans(), st.integers(-5, 5), st.floats(allow_nan=True, allow_infinity=True),
                     st.text(max_size=5))


@FUZZ
@given(timeout=anything, address=st.one_of(st.none(), st.text(max_size=30)))
def test_ray_settings_are_accepted_exactly_when_valid(timeout, address):
    if importlib.util.find_spec("ray") is None:  # never import ray here: it reads the loopback switch once
        pytest.skip("needs the ray extra")
    from torchik.study.backends import RayBackend, _host_port

    number = isinstance(timeout, (int, float)) and not isinstance(timeout, bool)
    valid = number and math.isfinite(timeout) and timeout > 0 and (address is None or address.strip() != "")
    if address is not None:
        parsed = _host_port(address)
        assert parsed is None or (isinstance(parsed[1], int) and parsed[0])
    try:
        backend = RayBackend(address, timeout=timeout)
    except (TypeError, ValueError) as err:
        assert str(err).startswith("RayBackend: ") and not valid
        empty = address is not None and not address.strip()
        assert isinstance(err, ValueError if empty or number else TypeError)
        assert ("address" if empty else "timeout") in str(err)
        return
    assert valid and backend.timeout == float(timeout) and backend.address == address
