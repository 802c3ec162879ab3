"""The Lightning layer: data module splits, the task's one-step-per-epoch loop, logging and checkpoints."""

from __future__ import annotations

import csv
import math
import subprocess
import sys
import warnings

import lightning.pytorch as pl
import pytest
import torch
from lightning.pytorch.loggers import CSVLogger

from torchik.lightning import (
    FigureCallback,
    IKDataModule,
    LocalModelTask,
    MSECurveCallback,
    TimingCallback,
    build_model,
    model_spec,
)
from torchik.linalg import add_bias, lstsq
from torchik.models.base import LocalModel

# Tiny hyper-parameters: the point is the loop, not the accuracy.
SPECS = {
    "rbfn": {"class_path": "torchik.models.rbfn.RBFN", "init_args": {"n_centers": 6, "max_iter": 3, "seed": 0}},
    "lmn": {"class_path": "torchik.models.lmn.LMN", "init_args": {"n_centers": 6, "max_iter": 3, "seed": 0}},
    "llm": {"class_path": "torchik.models.llm.LLM", "init_args": {"grid": (3, 3), "schedule": {"epochs": 3}, "seed": 0}},
    "ksom": {"class_path": "torchik.models.ksom.KSOM", "init_args": {"grid": (3, 3), "k": 4, "schedule": {"epochs": 3}, "seed": 0}},
    "cp": {"class_path": "torchik.models.cp.CP", "init_args": {"grid": (3, 3), "schedule": {"epochs": 3}, "seed": 0}},
    "lwr": {"class_path": "torchik.models.lwr.LWR", "init_args": {}},
}


class CountingAffine(LocalModel):
    """A global affine fit that converges after ``n_steps`` steps and counts the calls it gets."""

    def __init__(self, n_steps: int = 3, *, seed: int | None = None, domain_factor: float = 1.5) -> None:
        super().__init__(seed=seed, domain_factor=domain_factor)
        self.n_steps = n_steps
        self.starts = 0
        self.steps = 0
        self.register_buffer("coef_", torch.zeros(0, 0))
        self.register_buffer("anchors_", torch.zeros(0, 0))

    @property
    def max_steps(self) -> int:
        return self.n_steps

    def _start(self, x, theta):
        self.starts += 1
        self._done = 0

    def _step(self, x, theta):
        self.steps += 1
        self._done += 1
        self.coef_ = lstsq(add_bias(x), theta).solution
        self.anchors_ = x[:8].clone()
        return self._done >= self.n_steps

    def _predict(self, x):
        return add_bias(x) @ self.coef_

    def _anchors(self):
        return self.anchors_


@pytest.fixture(scope="module")
def planar() -> IKDataModule:
    dm = IKDataModule("planar2r", seed=0, run=0)
    dm.setup()
    return dm


def _trainer(tmp_path, max_epochs=3, **kwargs) -> pl.Trainer:
    options = dict(
        max_epochs=max_epochs,
        logger=CSVLogger(tmp_path, name="logs"),
        enable_progress_bar=False,
        enable_model_summary=False,
        num_sanity_val_steps=0,
        log_every_n_steps=1,
        default_root_dir=tmp_path,
    )
    options.update(kwargs)
    return pl.Trainer(**options)


def _rows(trainer: pl.Trainer) -> list[dict[str, str]]:
    with open(f"{trainer.logger.log_dir}/metrics.csv") as f:
        return list(csv.DictReader(f))


def _column(rows, key) -> list[float]:
    return [float(r[key]) for r in rows if r.get(key)]


# ---------------------------------------------------------------------------------------------- data module
def test_datamodule_split_sizes_and_fixed_test(planar):
    x_tr, th_tr = planar.splits["train"]
    x_va, _ = planar.splits["val"]
    x_te, _ = planar.splits["test"]
    assert (len(x_tr), len(x_va), len(x_te)) == (1210, 403, 403)
    assert x_tr.dtype == th_tr.dtype == torch.float64 and th_tr.shape[-1] == 2
    other = IKDataModule("planar2r", seed=0, run=1)
    other.setup()
    assert torch.equal(other.splits["test"][0], x_te)
    assert not torch.equal(other.splits["train"][0], x_tr)
    pool = torch.cat([x_tr, x_va])
    other_pool = torch.cat([other.splits["train"][0], other.splits["val"][0]])
    assert torch.equal(pool.sort(0).values, other_pool.sort(0).values)


def test_datamodule_loaders_yield_the_whole_split(planar):
    batches = list(planar.train_dataloader())
    assert len(batches) == 1 and torch.equal(batches[0][0], planar.splits["train"][0])
    chunked = IKDataModule("planar2r", batch_size=100)
    chunked.setup()
    val = list(chunked.val_dataloader())
    assert [len(b[0]) for b in val] == [100, 100, 100, 100, 3]
    assert len(list(chunked.train_dataloader())) == 1


def test_datamodule_noise_dtype_and_trajectory(planar):
    noisy = IKDataModule("planar2r", noise=1e-3, dtype="float32", predict_set="circle")
    noisy.setup()
    x_tr, th_tr = noisy.splits["train"]
    assert x_tr.dtype == th_tr.dtype == torch.float32
    assert torch.equal(noisy.splits["test"][0], planar.splits["test"][0].float())
    d = x_tr.double() - planar.splits["train"][0]
    assert 0.5e-3 < float(d.std()) < 2e-3
    assert torch.equal(th_tr, planar.splits["train"][1].float())
    x, _ = next(iter(noisy.predict_dataloader()))
    assert x.shape == (1001, 2)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"robot": "no_such_robot"}, "unknown robot"),
        ({"dtype": "float16"}, "dtype"),
        ({"run": -1}, "run"),
        ({"noise": -0.1}, "noise"),
        ({"batch_size": 0}, "batch_size"),
    ],
)
def test_datamodule_rejects_bad_values(kwargs, match):
    with pytest.raises(ValueError, match=match):
        IKDataModule(**kwargs)


# ---------------------------------------------------------------------------------------------- the task loop
def test_one_start_and_one_step_per_epoch_until_converged(tmp_path, planar):
    model = CountingAffine(4)
    trainer = _trainer(tmp_path, max_epochs=10)
    trainer.fit(LocalModelTask(model), datamodule=planar)
    assert (model.starts, model.steps) == (1, 4)
    assert trainer.current_epoch == 4 and trainer.global_step == 4
    rows = _rows(trainer)
    assert len(_column(rows, "train/mse")) == len(_column(rows, "val/mse")) == 4
    assert _column(rows, "train/converged") == [0.0, 0.0, 0.0, 1.0]


def test_max_epochs_below_the_schedule_warns(tmp_path, planar):
    trainer = _trainer(tmp_path, max_epochs=2)
    with pytest.warns(UserWarning, match="max_epochs=2 is below"):
        trainer.fit(LocalModelTask(CountingAffine(5)), datamodule=planar)


def test_fit_again_restarts_the_model(tmp_path, planar):
    model = CountingAffine(2)
    task = LocalModelTask(model)
    _trainer(tmp_path / "a").fit(task, datamodule=planar)
    _trainer(tmp_path / "b").fit(task, datamodule=planar)
    assert (model.starts, model.steps) == (2, 4)


@pytest.mark.parametrize("name", list(SPECS))
def test_each_model_trains_logs_tests_and_round_trips(name, tmp_path, planar):
    task = LocalModelTask(SPECS[name])
    curves, timing = MSECurveCallback(), TimingCallback()
    trainer = _trainer(tmp_path, callbacks=[curves, timing])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # rank-deficient cells of tiny grids are expected
        trainer.fit(task, datamodule=planar)
        test = trainer.test(task, datamodule=planar, verbose=False)[0]

    epochs = trainer.current_epoch
    assert 1 <= epochs <= 3
    rows = _rows(trainer)
    train_mse, val_mse = _column(rows, "train/mse"), _column(rows, "val/mse")
    assert len(train_mse) == len(val_mse) == epochs
    assert curves.curves["train/mse"] == pytest.approx(train_mse) and len(curves.curves["val/mse"]) == epochs
    assert all(math.isfinite(v) for v in train_mse + val_mse)
    assert timing.fit_seconds is not None and timing.fit_seconds > 0

    # Test metrics against the study's definitions, computed here from the predictions.
    x, theta = planar.splits["test"]
    err2 = (task(x) - theta).square()
    assert test["test/mse"] == pytest.approx(float(err2.sum(-1).mean()), rel=1e-9)
    for k in range(theta.shape[-1]):
        assert test[f"test/mse_joint{k + 1}"] == pytest.approx(float(err2[:, k].mean()), rel=1e-9)
    assert test["test/ms"] == pytest.approx(float(err2.mean()), rel=1e-9)

    # Checkpoint: plain contents, and a fresh unfitted model restores identical predictions.
    path = trainer.checkpoint_callback.best_model_path
    ckpt = torch.load(path, weights_only=True)
    assert ckpt["hyper_parameters"]["model"]["class_path"] == SPECS[name]["class_path"]
    restored = LocalModelTask.load_from_checkpoint(path)
    assert type(restored.model) is type(task.model)
    assert torch.equal(restored(x), task(x))

    predicted = torch.cat(trainer.predict(restored, datamodule=planar))
    assert torch.equal(predicted, task(x))


def test_model_spec_round_trip_and_errors():
    model = build_model(SPECS["llm"])
    spec = model_spec(model)
    assert spec["class_path"] == "torchik.models.llm.LLM"
    assert tuple(spec["init_args"]["grid"]) == (3, 3) and spec["init_args"]["schedule"]["epochs"] == 3
    with pytest.raises(ValueError, match="not a torchik LocalModel"):
        build_model({"class_path": "collections.OrderedDict", "init_args": {}})
    with pytest.raises(ValueError, match="cannot import"):
        build_model({"class_path": "torchik.models.nope.Nope"})
    with pytest.raises(TypeError, match="LocalModel"):
        LocalModelTask(torch.nn.Linear(2, 2))


def test_figure_callback_writes_a_png_without_tensorboard(tmp_path, planar):
    task = LocalModelTask(CountingAffine(1))
    figure = FigureCallback()
    trainer = _trainer(tmp_path, max_epochs=1, callbacks=[figure])
    trainer.fit(task, datamodule=planar)
    trainer.test(task, datamodule=planar, verbose=False)
    assert figure.path is not None and figure.path.stat().st_size > 0


def test_models_import_without_lightning_or_matplotlib():
    code = (
        "import sys, torchik.models, torchik.models.rbfn, torchik.models.lmn, torchik.models.llm, "
        "torchik.models.ksom, torchik.models.lwr, torchik.models.cp; "
        "print(sorted(m for m in ('lightning', 'matplotlib') if m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"
