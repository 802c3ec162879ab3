"""One cell of the study: the ``runs`` models of one (model, fit point), fitted and scored.

:func:`fit_cell` is a pure function of its arguments (the model is named by its registry key, so the
arguments pickle): the runner calls it in this process or in worker processes, and any other executor can
call it the same way.
"""

from __future__ import annotations

import math
import time
import warnings

import torch
from torch import Tensor

from torchik import metrics
from torchik.study.config import derive_seed
from torchik.study.grids import FitPoint
from torchik.study.records import CellResult, Splits
from torchik.study.registry import get

__all__ = ["cell_seeds", "fit_cell"]


def cell_seeds(name: str, key: str, seed: int, runs: int) -> list[int]:
    """The model seed of every run of the cell (model ``name``, fit point ``key``) under study seed ``seed``."""
    family = get(name).seed_family
    return [derive_seed(seed, family, key, r) for r in range(runs)]


def fit_cell(name: str, point: FitPoint, splits: Splits, *, seed: int, runs: int) -> CellResult:
    """Fit ``runs`` models of one fit point (one ``fit_ensemble`` call) and score every variant on validation.

    Run r is trained on ``splits.train_x[r]`` with seed ``cell_seeds(...)[r]``. A fit that fails with a
    ``ValueError`` (e.g. more units than samples: the column is infeasible) or a ``RuntimeError`` (a numerical
    failure inside a kernel) does not raise: the cell is scored inf and its ``error`` says why.

    Args:
        name: The model's registry name.
        point: The fit point.
        splits: The study's data, with at least ``runs`` runs.
        seed: The study seed.
        runs: Number of runs.

    Returns:
        The fitted cell.

    Shape:
        - splits: ``runs`` (or more) runs of ``[N_train, m]`` / ``[N_train, n]`` training and ``[N_val, m]`` /
          ``[N_val, n]`` validation tensors
        - output.val_mse: ``[runs, V]`` with V = ``len(point.variants)``
    """
    spec = get(name)
    seeds = cell_seeds(name, point.key, seed, runs)
    models = [spec.build(point.kwargs, s) for s in seeds]
    n_var = len(point.variants)
    val = torch.full((runs, n_var), math.inf, dtype=torch.float64)
    shown: list[list[dict]] = [[{} for _ in range(n_var)] for _ in range(runs)]
    states = []
    failed = None
    with warnings.catch_warnings(record=True) as caught:
        # Rank-deficient cells are expected in a grid sweep (tiny Voronoi cells, large K); they are recorded
        # in the cell instead of flooding the terminal.
        warnings.simplefilter("always")
        t0 = time.perf_counter()
        try:
            models = spec.cls.fit_ensemble(models, splits.train_x[:runs], splits.train_theta[:runs])
        except (ValueError, RuntimeError) as exc:
            failed = f"{type(exc).__name__}: {exc}"
        seconds = time.perf_counter() - t0
        if failed is None:
            for r, model in enumerate(models):
                for v, variant in enumerate(point.variants):
                    shown[r][v] = spec.apply_variant(model, variant, splits.val_x[r])
                    with torch.no_grad():
                        pred = model(splits.val_x[r])
                    err = float(metrics.mse(pred, splits.val_theta[r]))
                    val[r, v] = err if math.isfinite(err) else math.inf
                states.append({k: t.detach().clone() if isinstance(t, Tensor) else t
                               for k, t in model.state_dict().items()})
    return CellResult(val_mse=val, shown=shown, states=states, seconds=seconds, error=failed, seeds=seeds,
                      warnings=sorted({str(w.message) for w in caught})[:5])
