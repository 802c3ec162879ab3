"""Batch K-means (Lloyd): monotone distortion, obvious clusters, winners, seeding, validation."""

from __future__ import annotations

import math
import os
import subprocess
import sys

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from torchik import _numba
from torchik.exceptions import NotFittedError
from torchik.quantizers import _kmeans_kernels
from torchik.quantizers.kmeans import KMeans

@pytest.fixture
def restore_threads():
    """Tests that change torch's intra-op thread count get it back afterwards."""
    threads = torch.get_num_threads()
    yield
    torch.set_num_threads(threads)


# The large-run tests run on both CPU paths: the compiled bounded assignment (numba) and NumPy's BLAS.
PATHS = [
    pytest.param(True, id="compiled", marks=pytest.mark.skipif(not _kmeans_kernels.AVAILABLE, reason="needs numba")),
    pytest.param(False, id="blas"),
]


@settings(max_examples=25, deadline=None)
@given(
    n=st.integers(5, 60),
    d=st.integers(1, 4),
    q=st.integers(1, 5),
    seed=st.integers(0, 2**31 - 1),
)
def test_distortion_never_increases(n, d, q, seed):
    x = torch.randn(n, d, generator=torch.Generator().manual_seed(seed), dtype=torch.float64)
    km = KMeans(q, seed=seed).start(x)
    history = [float(km.distortion_)]
    for _ in range(20):
        done = km.step(x)
        history.append(float(km.distortion_))
        if done:
            break
    assert all(b <= a * (1 + 1e-12) + 1e-15 for a, b in zip(history, history[1:]))
    # distortion_ describes the current prototypes
    brute = torch.cdist(x, km.prototypes).pow(2).amin(-1).mean()
    torch.testing.assert_close(km.distortion_, brute)


def test_two_obvious_clusters():
    g = torch.Generator().manual_seed(0)
    a = torch.randn(40, 2, generator=g, dtype=torch.float64) * 0.1 + torch.tensor([-5.0, 0.0], dtype=torch.float64)
    b = torch.randn(60, 2, generator=g, dtype=torch.float64) * 0.1 + torch.tensor([5.0, 1.0], dtype=torch.float64)
    x = torch.cat([a, b])
    km = KMeans(2, seed=3).fit(x)
    found = km.prototypes[km.prototypes[:, 0].argsort()]
    torch.testing.assert_close(found, torch.stack([a.mean(0), b.mean(0)]))
    labels = km.winner(x)
    assert (labels[:40] == labels[0]).all() and (labels[40:] == labels[40]).all() and labels[0] != labels[40]


def test_winner_is_brute_force_argmin():
    g = torch.Generator().manual_seed(1)
    x = torch.randn(300, 3, generator=g, dtype=torch.float64)
    km = KMeans(7, seed=0).fit(x)
    queries = torch.randn(4, 5, 3, generator=g, dtype=torch.float64)
    c = km.prototypes
    expected = torch.empty(4, 5, dtype=torch.long)
    for i in range(4):
        for j in range(5):
            dists = [float(((queries[i, j] - c[k]) ** 2).sum()) for k in range(c.shape[0])]
            expected[i, j] = min(range(len(dists)), key=dists.__getitem__)
    assert torch.equal(km.winner(queries), expected)


def test_same_seed_same_result():
    x = torch.rand(200, 2, generator=torch.Generator().manual_seed(2))
    a = KMeans(10, seed=5).fit(x).prototypes
    b = KMeans(10, seed=5).fit(x).prototypes
    assert torch.equal(a, b)


def test_initial_prototypes_are_distinct_samples():
    x = torch.arange(20, dtype=torch.float64)[:, None]
    km = KMeans(20, seed=0).start(x)
    assert torch.equal(km.prototypes.sort(0).values, x)


def test_empty_cells_do_not_produce_nan():
    # Two distinct points, three prototypes: one cell stays empty.
    x = torch.tensor([[0.0, 0.0]] * 5 + [[1.0, 1.0]] * 5, dtype=torch.float64)
    km = KMeans(3, seed=0).fit(x)
    assert torch.isfinite(km.prototypes).all()
    assert float(km.distortion_) == 0.0


def test_state_dict_round_trip():
    x = torch.rand(50, 3, dtype=torch.float64, generator=torch.Generator().manual_seed(3))
    km = KMeans(4, seed=0).fit(x)
    fresh = KMeans(4)
    fresh.load_state_dict(km.state_dict())
    assert torch.equal(fresh.prototypes, km.prototypes)
    assert torch.equal(fresh.winner(x), km.winner(x))


@pytest.mark.parametrize(
    "kwargs, name",
    [
        ({"n_clusters": 0}, "n_clusters"),
        ({"n_clusters": 2, "max_iter": 0}, "max_iter"),
        ({"n_clusters": 2, "tol": -1.0}, "tol"),
        ({"n_clusters": 2, "tol": float("nan")}, "tol"),
    ],
)
def test_bad_hyper_parameters(kwargs, name):
    with pytest.raises(ValueError, match=name):
        KMeans(**kwargs)


def test_bad_types_and_data():
    with pytest.raises(TypeError, match="n_clusters"):
        KMeans(2.5)
    with pytest.raises(ValueError, match="n_clusters=5"):
        KMeans(5).fit(torch.rand(3, 2))
    with pytest.raises(ValueError, match="NaN"):
        KMeans(1).fit(torch.tensor([[float("nan")]]))
    with pytest.raises(NotFittedError, match="fit"):
        KMeans(2).winner(torch.rand(3, 2))
    with pytest.raises(NotFittedError):
        KMeans(2).step(torch.rand(3, 2))


@pytest.mark.parametrize("compiled", PATHS)
def test_large_run_split_over_threads_matches_brute_force(compiled, monkeypatch, restore_threads):
    # N > 2**22 / Q, so the samples are scored in small blocks on one slice per thread (or by the compiled path).
    monkeypatch.setattr(_kmeans_kernels, "ENABLED", compiled)
    torch.set_num_threads(2)
    g = torch.Generator().manual_seed(4)
    x = torch.rand(4500, 3, generator=g, dtype=torch.float64)
    km = KMeans(1000, max_iter=2, tol=0.0, seed=0).start(x)
    start = km.prototypes.clone()
    d2 = ((x[:, None, :] - start[None, :, :]) ** 2).sum(-1)
    assert torch.equal(km.labels_, d2.argmin(-1))
    torch.testing.assert_close(km.distortion_, d2.amin(-1).mean())
    km.step(x)
    labels = d2.argmin(-1)
    for i in range(0, 1000, 97):  # moved cells sit at the mean of their samples
        if (labels == i).any():
            torch.testing.assert_close(km.prototypes[i], x[labels == i].mean(0))
    d2 = ((x[:, None, :] - km.prototypes[None, :, :]) ** 2).sum(-1)
    assert torch.equal(km.labels_, d2.argmin(-1))


@pytest.mark.parametrize("compiled", PATHS)
def test_blocked_threaded_lloyd_step_matches_the_definition(compiled, monkeypatch, restore_threads):
    # N·Q above one block, two threads: the CPU path scores slices of samples per thread through NumPy's BLAS,
    # or the compiled path assigns through its bounds.
    monkeypatch.setattr(_kmeans_kernels, "ENABLED", compiled)
    # One Lloyd step must assign every sample to its nearest centre and move each centre to its cluster's mean.
    torch.set_num_threads(2)
    g = torch.Generator().manual_seed(3)
    x = torch.rand(20000, 3, generator=g, dtype=torch.float64)
    km = KMeans(500, max_iter=1, tol=0.0, seed=0)
    km.start(x)
    before = km.prototypes.clone()
    km.step(x)
    labels = torch.cdist(x, before).argmin(1)
    for i in labels.unique()[:50]:
        torch.testing.assert_close(km.prototypes[i], x[labels == i].mean(0), rtol=1e-10, atol=1e-12)
    torch.testing.assert_close(km.winner(x), torch.cdist(x, km.prototypes).argmin(1))


# ---------------------------------------------------------------- the compiled bounded assignment
needs_numba = pytest.mark.skipif(not _kmeans_kernels.AVAILABLE, reason="needs numba")


def _lloyd_reference(x, c):
    """Nearest centre by direct squared differences (first index on ties), then the cell means."""
    d2 = ((x[:, None, :] - c[None, :, :]) ** 2).sum(-1)
    labels = d2.argmin(1)
    new = c.copy()
    for i in np.unique(labels):
        new[i] = x[labels == i].mean(0)
    return d2, labels, new


@needs_numba
@pytest.mark.parametrize(
    "d, q, clustered", [(1, 200, False), (3, 200, True), (3, 200, False), (9, 200, True), (2, 20, True)]
)
def test_grouped_assignment_matches_a_full_scan_over_lloyd_iterations(d, q, clustered):
    # q = 200: 6 groups of centres; q = 20: one group (a single lower bound per sample).
    rng = np.random.default_rng(d)
    n = 3000
    if clustered:  # samples around 40 centres: most samples keep their cell and most groups are pruned
        x = rng.normal(size=(40, d))[rng.integers(0, 40, n)] + 0.05 * rng.normal(size=(n, d))
    else:
        x = rng.random((n, d))
    c = x[rng.choice(n, q, replace=False)]
    xsq = (x * x).sum(1)
    assign = _kmeans_kernels.GroupedAssignment(np.ascontiguousarray(x), q, xsq)
    for it in range(8):
        if it == 5:
            assign._full = 1  # one full re-scan in the middle: the bounds are rebuilt and must stay valid
        score, index = assign(c)
        d2, labels, new = _lloyd_reference(x, c)
        np.testing.assert_array_equal(index, labels)
        np.testing.assert_allclose(score + xsq, d2.min(1), rtol=1e-10, atol=1e-12)
        c = new


@needs_numba
def test_grouped_assignment_breaks_ties_to_the_lowest_index():
    # Only 30 distinct samples, and every centre repeated: every winner is a tie between equal centres.
    rng = np.random.default_rng(0)
    points = rng.random((30, 2))
    x = np.ascontiguousarray(points[rng.integers(0, 30, 4000)])
    c = np.concatenate([points[:20], points[:20], points[20:]])  # centre i + 20 equals centre i < 20
    assign = _kmeans_kernels.GroupedAssignment(x, c.shape[0], (x * x).sum(1))
    for shift in (0.0, 1e-3):  # the full scan, then a bounded step after every centre moved
        moved = c + shift
        _, index = assign(moved)
        d2 = ((x[:, None, :] - moved[None, :, :]) ** 2).sum(-1)
        np.testing.assert_array_equal(index, d2.argmin(1))  # argmin takes the first of equal minima
        assert not ((index >= 20) & (index < 40)).any()  # never the later copy


@needs_numba
def test_compiled_path_equals_the_blas_path_and_ignores_the_thread_count(monkeypatch, restore_threads):
    g = torch.Generator().manual_seed(7)
    # Clustered samples in 3-D with Q = 1000 (N·Q above one block): some cells empty out and are re-seeded.
    centres = torch.randn(60, 3, generator=g, dtype=torch.float64)
    noise = 0.02 * torch.randn(6000, 3, generator=g, dtype=torch.float64)
    x = centres[torch.randint(0, 60, (6000,), generator=g)] + noise
    fits = {}
    for compiled, n_threads in ((True, 1), (True, 2), (False, 2)):
        monkeypatch.setattr(_kmeans_kernels, "ENABLED", compiled)
        torch.set_num_threads(n_threads)
        km = KMeans(1000, max_iter=6, tol=0.0, seed=3).fit(x)
        assert (km._samples._grouped is not None) == compiled
        fits[compiled, n_threads] = km
    one, two, blas = fits[True, 1], fits[True, 2], fits[False, 2]
    assert torch.equal(one.labels_, two.labels_) and torch.equal(one.prototypes, two.prototypes)
    assert torch.equal(two.labels_, blas.labels_)
    torch.testing.assert_close(two.prototypes, blas.prototypes, rtol=1e-12, atol=1e-14)
    torch.testing.assert_close(two.distortion_, blas.distortion_, rtol=1e-12, atol=1e-15)
    d2 = ((x[:, None, :] - two.prototypes[None, :, :]) ** 2).sum(-1)
    assert torch.equal(two.labels_, d2.argmin(1))


@pytest.mark.parametrize("compiled", PATHS)
@pytest.mark.parametrize("dtype, exponent", [(torch.float64, 600), (torch.float64, 1000), (torch.float32, 70)])
@pytest.mark.parametrize("n, q", [(400, 20), (6000, 1000)])
def test_data_whose_squares_overflow_is_clustered_like_the_same_data_at_unit_scale(
    compiled, dtype, exponent, n, q, monkeypatch
):
    # Lloyd's algorithm is scale-equivariant: at x·2^e (squares far beyond the dtype's range) the labels must be
    # those at unit scale and the prototypes those times 2^e exactly (a power of two scales exactly).
    monkeypatch.setattr(_kmeans_kernels, "ENABLED", compiled)
    x = torch.rand(n, 3, generator=torch.Generator().manual_seed(5), dtype=dtype)
    scale = 2.0**exponent
    unit = KMeans(q, max_iter=4, tol=0.0, seed=0).fit(x)
    big = KMeans(q, max_iter=4, tol=0.0, seed=0).fit(x * scale)
    assert torch.equal(big.labels_, unit.labels_)
    assert torch.isfinite(big.prototypes).all()
    assert torch.equal(big.prototypes, unit.prototypes * scale)
    assert torch.equal(big.winner(x * scale), unit.winner(x))
    # The distortion is scale² times larger: finite where the dtype can hold it, inf beyond its range.
    expected = float(torch.tensor(float(unit.distortion_) * scale * scale, dtype=torch.float64).to(dtype))
    if math.isfinite(expected):
        assert float(big.distortion_) == pytest.approx(expected, rel=1e-5 if dtype == torch.float32 else 1e-12)
    else:
        assert float(big.distortion_) == math.inf


def test_numba_is_imported_only_by_a_large_run():
    # The compiled path's import (about 0.4 s) is paid by the first large float64 CPU run, not by the imports.
    code = (
        "import sys, torch, torchik.models, torchik.quantizers\n"
        "print('numba' in sys.modules)\n"
        "torchik.quantizers.KMeans(4, max_iter=1, seed=0).fit(torch.rand(50, 2, dtype=torch.float64))\n"
        "print('numba' in sys.modules)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.split() == ["False", "False"]


@pytest.mark.skipif(not _numba.ENV_ENABLED or (os.cpu_count() or 1) < 2, reason="needs numba and two cores")
def test_a_compiled_run_keeps_torchs_thread_count():
    # numba's OpenMP layer shares torch's OpenMP runtime: its first parallel launch set the runtime's thread count to
    # numba's pool, so a user's torch.set_num_threads(1) was undone by a large K-means fit. In a fresh process, with
    # the pool at two threads whatever the test run's environment.
    code = (
        "import torch, torchik.quantizers\n"
        "torch.set_num_threads(1)\n"
        "x = torch.rand(100000, 9, generator=torch.Generator().manual_seed(0), dtype=torch.float64)\n"
        "torchik.quantizers.KMeans(256, max_iter=2, seed=0).fit(x)\n"
        "print(torch.get_num_threads())\n"
    )
    env = {k: v for k, v in os.environ.items() if k not in ("OMP_NUM_THREADS", "MKL_NUM_THREADS")}
    env["NUMBA_NUM_THREADS"] = "2"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, env=env).stdout
    assert out.split() == ["1"]
