"""The quantizer protocol shared by KMeans and SOM: start / step -> bool / distortion, state, batches of maps."""

from __future__ import annotations

import io
import threading

import numpy as np
import pytest
import torch

import torchik.quantizers._som_kernels as kernels
import torchik.quantizers.som as som_module
from torchik.exceptions import NotFittedError
from torchik.quantizers import SOM, KMeans, SOMSchedule

QUANTIZERS = {
    "KMeans": lambda seed=0: KMeans(5, seed=seed),
    "SOM-online": lambda seed=0: SOM((2, 3), schedule=SOMSchedule(epochs=3), seed=seed),
    "SOM-batch": lambda seed=0: SOM((2, 3), schedule=SOMSchedule(epochs=3, mode="batch"), seed=seed),
}


@pytest.fixture(params=list(QUANTIZERS))
def make(request):
    return QUANTIZERS[request.param]


def blobs(n=240, d=3, dtype=torch.float64, device="cpu"):
    g = torch.Generator().manual_seed(0)
    centres = torch.tensor([[0.0, 0.0, 0.0], [3.0, 0.0, 1.0], [0.0, 4.0, -1.0]], dtype=torch.float64)[:, :d]
    x = centres[torch.arange(n) % 3] + 0.3 * torch.randn(n, d, generator=g, dtype=torch.float64)
    return x.to(dtype=dtype, device=device)


def prototypes(q):
    return q.prototypes.reshape(-1, q.prototypes.shape[-1])


def test_start_step_loop_equals_fit(make):
    x = blobs()
    fitted = make().fit(x)
    stepped = make()
    assert stepped.start(x) is stepped
    for _ in range(200):
        done = stepped.step(x)
        assert isinstance(done, bool)
        if done:
            break
    assert done
    assert torch.equal(prototypes(stepped), prototypes(fitted))


def test_distortion_is_the_mean_squared_distance_to_the_nearest_prototype(make):
    x = blobs()
    q = make().fit(x)
    c = prototypes(q).numpy()
    points = blobs(n=50).numpy() + 0.5
    expected = np.mean(np.min(((points[:, None, :] - c[None]) ** 2).sum(-1), axis=1))
    got = q.distortion(torch.from_numpy(points))
    assert got.shape == ()
    np.testing.assert_allclose(float(got), expected, rtol=1e-12)


def test_kmeans_and_som_distortion_agree_on_the_same_prototypes():
    x = blobs()
    km = KMeans(6, seed=0).fit(x)
    som = SOM((2, 3), schedule=SOMSchedule(epochs=1), seed=0).fit(x)
    som.prototypes = km.prototypes[None].clone()
    torch.testing.assert_close(som.distortion(x), km.distortion(x), rtol=1e-12, atol=0)
    # The fitted K-means distortion_ is the same quantity on the training data.
    torch.testing.assert_close(km.distortion(x), km.distortion_, rtol=1e-12, atol=0)


def test_step_before_start_raises(make):
    with pytest.raises(NotFittedError, match="start"):
        make().step(blobs())


def test_state_round_trip_and_weights_only_load(make):
    x = blobs()
    q = make().fit(x)
    buffer = io.BytesIO()
    torch.save(q.state_dict(), buffer)
    buffer.seek(0)
    fresh = make(seed=99)
    fresh.load_state_dict(torch.load(buffer, weights_only=True))
    assert torch.equal(prototypes(fresh), prototypes(q))
    assert torch.equal(fresh.winner(x), q.winner(x))


def test_foreign_sizes_are_adopted_from_the_state():
    x = blobs()
    small = KMeans(3, seed=0).fit(x)
    big = KMeans(7)
    big.load_state_dict(small.state_dict())
    assert big.n_clusters == 3 and torch.equal(big.winner(x), small.winner(x))
    som = SOM((2, 2), schedule=SOMSchedule(epochs=2), seed=0).fit(x)
    other = SOM((5, 5))
    other.load_state_dict(som.state_dict())
    assert other.grid == (2, 2) and other.num_units == 4
    assert torch.equal(other.winner(x), som.winner(x))


def test_batch_of_maps_equals_single_maps():
    xs = torch.stack([blobs(), blobs() * 2.0 + 1.0])
    for mode in ("online", "batch"):
        together = SOM((2, 3), schedule=SOMSchedule(epochs=3, mode=mode), seed=[4, 9]).fit(xs)
        assert together.prototypes.shape == (2, 6, 3)
        for r, seed in enumerate((4, 9)):
            alone = SOM((2, 3), schedule=SOMSchedule(epochs=3, mode=mode), seed=seed).fit(xs[r])
            assert torch.equal(alone.prototypes[0], together.prototypes[r])
        assert together.distortion(xs).shape == (2,)
        assert together.winner(xs[:, :7]).shape == (2, 7)


@pytest.mark.parametrize(
    "bad, error",
    [
        (torch.zeros(20, 0, dtype=torch.float64), ValueError),  # zero width
        (torch.full((20, 3), float("nan"), dtype=torch.float64), ValueError),
        (torch.full((20, 3), float("inf"), dtype=torch.float64), ValueError),
        (torch.ones(20, 3, dtype=torch.float16), TypeError),
        (torch.ones(20, 3, dtype=torch.bfloat16), TypeError),
        (torch.ones(20, 3, dtype=torch.int64), TypeError),
        ([[0.0, 1.0, 2.0]] * 20, TypeError),
    ],
)
def test_bad_training_data(make, bad, error):
    with pytest.raises(error):
        make().fit(bad)


def test_bad_queries_and_empty_batches(make):
    q = make().fit(blobs())
    assert q.winner(blobs()[:0]).shape == (0,)
    with pytest.raises(ValueError, match=r"\[\.\.\., 3\]"):
        q.winner(torch.zeros(4, 2, dtype=torch.float64))
    with pytest.raises(ValueError, match="NaN"):
        q.winner(torch.full((2, 3), float("nan"), dtype=torch.float64))
    with pytest.raises(TypeError):
        q.distortion(torch.ones(2, 3, dtype=torch.float16))


def test_inputs_that_require_grad_fit(make):
    x = blobs().requires_grad_(True)
    q = make().fit(x)
    assert torch.equal(prototypes(q), prototypes(make().fit(x.detach())))


def test_follows_the_device(make, device):
    x = blobs(device=device)
    q = make().fit(x)
    assert q.prototypes.device.type == device.type
    assert q.winner(x).device.type == device.type


@pytest.mark.parametrize(
    "build, error, name",
    [
        (lambda: KMeans(2.0), TypeError, "n_clusters"),
        (lambda: KMeans(0), ValueError, "n_clusters"),
        (lambda: KMeans(2, tol=torch.tensor(0.1)), TypeError, "tol"),
        (lambda: KMeans(2, seed=1.5), TypeError, "seed"),
        (lambda: KMeans(2, seed=2**70), ValueError, "seed"),
        (lambda: SOM((2, 2), seed=[1, 1.5]), TypeError, "seed"),
        (lambda: SOMSchedule(mode=3), TypeError, "mode"),
        (lambda: SOMSchedule(sigma_f=float("inf")), ValueError, "sigma_f"),
    ],
)
def test_bad_hyper_parameters_name_the_argument_once(build, error, name):
    with pytest.raises(error, match=name) as err:
        build()
    assert str(err.value).count(": ") == 1


def test_a_huge_grid_allocates_nothing_until_start_and_then_says_why():
    som = SOM((3000, 3000))  # 9e6 units: a Q x Q table would be 6.5e13 entries
    assert sum(b.numel() for b in som.buffers()) <= 1
    with pytest.raises(ValueError, match="number of units 9000000"):
        som.fit(blobs())


def test_grid_distances_without_the_table_equal_the_table(monkeypatch):
    x = blobs()
    with_table = SOM((3, 4), schedule=SOMSchedule(epochs=2), seed=1).fit(x)
    monkeypatch.setattr(som_module, "_TABLE_UNITS", 0)
    without = SOM((3, 4), schedule=SOMSchedule(epochs=2), seed=1).fit(x)
    assert torch.equal(with_table.prototypes, without.prototypes)
    monkeypatch.setattr(som_module, "_UPDATE_BLOCK", 7)  # epochs scheduled in many small blocks
    blocked = SOM((3, 4), schedule=SOMSchedule(epochs=2), seed=1).fit(x)
    # The same updates; only the vectorized exp/pow of the schedule may round differently on other lengths.
    torch.testing.assert_close(blocked.prototypes, with_table.prototypes, rtol=1e-12, atol=1e-12)


def test_one_thread_leaves_other_threads_alone(monkeypatch):
    if torch.get_num_threads() < 2:
        torch.set_num_threads(2)
    before = torch.get_num_threads()
    # Earlier tests may leave helper threads (loggers, progress bars): pretend this one is alone first.
    monkeypatch.setattr(threading, "active_count", lambda: 1)
    with kernels.one_thread():
        assert torch.get_num_threads() == 1
        with kernels.one_thread():
            assert torch.get_num_threads() == 1
        assert torch.get_num_threads() == 1
    assert torch.get_num_threads() == before
    monkeypatch.undo()
    release = threading.Event()
    worker = threading.Thread(target=release.wait)
    worker.start()
    try:
        with kernels.one_thread():
            # Another thread is alive (it could be running large ops): the process-wide count is not touched.
            assert torch.get_num_threads() == before
    finally:
        release.set()
        worker.join()


def test_torchscript_failure_warns_once(monkeypatch):
    def refuse(fn):
        raise RuntimeError("no TorchScript here")

    kernels.online_epoch.cache_clear()
    monkeypatch.setattr(torch.jit, "script", refuse)
    try:
        with pytest.warns(RuntimeWarning, match="TorchScript") as record:
            x = blobs()
            SOM((2, 2), schedule=SOMSchedule(epochs=2), seed=0).fit(x)
            SOM((2, 2), schedule=SOMSchedule(epochs=2), seed=0).fit(x)
        assert len([w for w in record if "TorchScript" in str(w.message)]) == 1
        assert record[0].filename == __file__
    finally:
        monkeypatch.undo()
        kernels.online_epoch.cache_clear()
