"""The study's data sets as a Lightning data module: one robot, its fixed test split, one run's train/val split.

The closed-form local models fit on the whole training set at once, so every data loader yields its split as
a single ``(x, theta)`` batch (``batch_size`` chunks the evaluation splits only, for large query sets).
"""

from __future__ import annotations

import math
import os
from typing import Any, Literal

import lightning.pytorch as pl
import torch
from torch import Tensor
from torch.utils.data import DataLoader, Dataset

from torchik.data import make_dataset, split, trajectory
from torchik.robots import BUILTIN_ROBOTS, load_robot

__all__ = ["IKDataModule", "DTYPES"]

DTYPES: dict[str, torch.dtype] = {"float64": torch.float64, "float32": torch.float32}
"""Names accepted by ``IKDataModule(dtype=...)``."""

_SPLITS = ("train", "val", "test")


class _Chunks(Dataset):
    """A split as a sequence of ready-made ``(x, theta)`` batches (no per-sample collation)."""

    def __init__(self, x: Tensor, theta: Tensor, batch_size: int | None) -> None:
        self.x, self.theta = x, theta
        self.size = x.shape[0] if batch_size is None else batch_size

    def __len__(self) -> int:
        return max(1, math.ceil(self.x.shape[0] / self.size))

    def __getitem__(self, i: int) -> tuple[Tensor, Tensor]:
        if not 0 <= i < len(self):
            raise IndexError(i)
        rows = slice(i * self.size, (i + 1) * self.size)
        return self.x[rows], self.theta[rows]


class IKDataModule(pl.LightningDataModule):
    """Samples ``(x, theta)`` of one robot's inverse kinematics, split as in the study's protocol (§6.1).

    The test split (20 %) depends on ``seed`` only and stays the same in every run; the train+validation
    pool is re-split 60/20 for every ``run``, so runs ``0..nr-1`` with one seed are the study's repeated runs.

    Args:
        robot: A built-in robot name (``"planar2r"``, ``"puma560"``, ``"hp6"``) or a URDF path accepted by
            ``torchik.robots.load_robot``.
        seed: Seed of the test split (and of the input noise).
        run: Index of the run; selects the train/validation re-split of the pool.
        noise: Standard deviation (metres) of Gaussian noise added to the training and validation positions
            ``x``; the test split stays clean, so test errors measure the effect of noisy training data
            (the study's first named extension, §8).
        dtype: Floating-point type of the tensors, ``"float64"`` or ``"float32"``.
        batch_size: Rows per batch of the validation, test and predict loaders; None yields each split as
            one batch. Training always sees the whole training split as one batch.
        predict_set: What ``predict`` runs on: a split (``"train"``, ``"val"``, ``"test"``) or one of the
            robot's test trajectories (``"circle"``, ``"spiral"``; ``"helix"``, ``"sine"``; see
            ``torchik.data.trajectory``).

    Raises:
        ValueError: On an unknown robot (neither a built-in name nor an existing file) or dtype, a negative
            seed, run or noise, or a non-positive batch size. An unknown trajectory raises in ``setup``.

    Example:
        >>> dm = IKDataModule("planar2r", seed=0, run=3)
        >>> dm.setup()
        >>> x, theta = next(iter(dm.train_dataloader()))
    """

    def __init__(
        self,
        robot: str = "planar2r",
        *,
        seed: int = 0,
        run: int = 0,
        noise: float = 0.0,
        dtype: Literal["float64", "float32"] = "float64",
        batch_size: int | None = None,
        predict_set: str = "test",
    ) -> None:
        super().__init__()
        name = type(self).__name__
        if not isinstance(robot, str) or not robot:
            raise TypeError(f"{name}: robot must be a non-empty string, got {robot!r}")
        if robot not in BUILTIN_ROBOTS and not os.path.isfile(robot):
            raise ValueError(
                f"{name}: unknown robot {robot!r}; expected one of {list(BUILTIN_ROBOTS)} or the path of a URDF file"
            )
        for arg, value in (("seed", seed), ("run", run)):
            if isinstance(value, bool) or not isinstance(value, int):
                raise TypeError(f"{name}: {arg} must be an int, got {type(value).__name__}")
            if value < 0:
                raise ValueError(f"{name}: {arg} must be >= 0, got {value}")
        if not (isinstance(noise, (int, float)) and math.isfinite(noise) and noise >= 0):
            raise ValueError(f"{name}: noise must be a finite number >= 0, got {noise!r}")
        if dtype not in DTYPES:
            raise ValueError(f"{name}: dtype must be one of {sorted(DTYPES)}, got {dtype!r}")
        if batch_size is not None and (isinstance(batch_size, bool) or not isinstance(batch_size, int) or batch_size < 1):
            raise ValueError(f"{name}: batch_size must be a positive int or None, got {batch_size!r}")
        if not isinstance(predict_set, str) or not predict_set:
            raise TypeError(f"{name}: predict_set must be a non-empty string, got {predict_set!r}")
        self.robot_name = robot
        self.seed = seed
        self.run = run
        self.noise = float(noise)
        self.dtype = DTYPES[dtype]
        self.batch_size = batch_size
        self.predict_set = predict_set
        self.save_hyperparameters()
        self.robot: Any = None
        self.splits: dict[str, tuple[Tensor, Tensor]] = {}

    def setup(self, stage: str | None = None) -> None:
        """Load the robot, build its data set and split it (idempotent)."""
        if self.splits:
            return
        self.robot = load_robot(self.robot_name)
        data = make_dataset(self.robot, dtype=self.dtype)
        parts = split(data, seed=self.seed, run=self.run)
        gen = torch.Generator().manual_seed(self.seed * 1_000_003 + self.run)
        for key, part in zip(_SPLITS, parts):
            x = part.x.to(self.dtype)
            theta = part.theta.to(self.dtype)
            if self.noise > 0 and key != "test":
                x = x + self.noise * torch.randn(x.shape, generator=gen, dtype=self.dtype).to(x.device)
            self.splits[key] = (x, theta)
        if self.predict_set not in _SPLITS:
            path = trajectory(self.robot, self.predict_set, dtype=self.dtype)
            self.splits[self.predict_set] = (path.x, path.theta)

    def _loader(self, key: str, batch_size: int | None) -> DataLoader:
        if not self.splits:
            raise ValueError(f"{type(self).__name__}: call setup() before requesting the {key} data loader")
        x, theta = self.splits[key]
        # batch_size=None turns off the loader's own batching: each item already is a batch.
        return DataLoader(_Chunks(x, theta, batch_size), batch_size=None, shuffle=False)

    def train_dataloader(self) -> DataLoader:
        return self._loader("train", None)

    def val_dataloader(self) -> DataLoader:
        return self._loader("val", self.batch_size)

    def test_dataloader(self) -> DataLoader:
        return self._loader("test", self.batch_size)

    def predict_dataloader(self) -> DataLoader:
        return self._loader(self.predict_set, self.batch_size)
