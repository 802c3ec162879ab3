"""The study's cache of fitted fit points: one file ``cache/<model>/<key>.pt`` per fit point, written
atomically (:func:`torchik._io.write_torch`), read back only when its key (:func:`cell_meta`: cache version,
seed, runs, hyper-parameters, variants, split sizes and, for a sampled data set, its fingerprint) matches the
current run (:func:`load_cell`), so a killed study resumes where it stopped.
"""

from __future__ import annotations

import math
from dataclasses import fields
from pathlib import Path

import torch

from torchik._io import write_torch
from torchik.study.config import StudyConfig
from torchik.study.grids import FitPoint
from torchik.study.records import CellResult, Splits

__all__ = ["CACHE_VERSION", "save_cell", "load_cell", "cell_meta"]

#: Bump when the cache layout or the meaning of a cached number changes.
CACHE_VERSION = 2


def save_cell(cell: CellResult, meta: dict, path: Path) -> None:
    """Write one fitted fit point and its cache key ``meta`` to ``path`` (atomically; its folder is created)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    write_torch(path, {**{f.name: getattr(cell, f.name) for f in fields(cell)}, "meta": meta})


_FIELDS = frozenset(f.name for f in fields(CellResult)) | {"meta"}


def _is_str_list(v) -> bool:
    return isinstance(v, list) and all(isinstance(s, str) for s in v)


def _valid(entry, seeds: list[int], n_variants: int) -> bool:
    """Whether ``entry`` is a successful cell of ``len(seeds)`` runs and ``n_variants`` variants."""
    runs = len(seeds)
    val = entry["val_mse"]
    if not (isinstance(val, torch.Tensor) and val.dtype == torch.float64 and tuple(val.shape) == (runs, n_variants)
            and not bool(torch.isnan(val).any()) and bool((val >= 0).all())):
        return False
    shown, states, seconds = entry["shown"], entry["states"], entry["seconds"]
    return (entry["error"] is None and entry["seeds"] == seeds and _is_str_list(entry["warnings"])
            and isinstance(seconds, float) and math.isfinite(seconds) and seconds >= 0
            and isinstance(shown, list) and len(shown) == runs
            and all(isinstance(row, list) and len(row) == n_variants and all(isinstance(d, dict) for d in row)
                    for row in shown)
            and isinstance(states, list) and len(states) == runs
            and all(isinstance(st, dict) and all(isinstance(k, str) for k in st) for st in states))


def load_cell(path: Path, meta: dict, *, seeds: list[int], n_variants: int) -> CellResult | None:
    """The cached fit point at ``path`` if it is a valid record of this cell, else ``None`` (it is refitted).

    Valid means: a file ``torch.load`` reads with ``weights_only=True``, holding exactly the fields of a
    :class:`~torchik.study.records.CellResult` plus ``meta``, with ``meta`` equal to this cell's key, the
    expected seeds, a finite, non-negative float64 ``val_mse [runs, n_variants]``, one state per run and no
    error. Whether the states load into the model is checked by the caller, which knows the model.

    Args:
        path: The cache file.
        meta: The cell's key (:func:`cell_meta`).
        seeds: The seed of every run.
        n_variants: The fit point's number of variants.
    """
    if not path.is_file():
        return None
    try:
        entry = torch.load(path, weights_only=True)
    except Exception:  # a foreign, truncated or hostile file is refitted, never trusted
        return None
    if not isinstance(entry, dict) or set(entry) != _FIELDS or entry["meta"] != meta:
        return None
    if not _valid(entry, seeds, n_variants):
        return None
    return CellResult(**{k: v for k, v in entry.items() if k != "meta"})


def cell_meta(point: FitPoint, splits: Splits, cfg: StudyConfig, runs: int | None = None) -> dict:
    """The cache key of one fit point under the settings ``cfg``, with ``runs`` runs (``None``: ``cfg.runs``; a
    tuned grid's cells run fewer)."""
    meta = {
        "version": CACHE_VERSION,
        "seed": cfg.seed,
        "runs": cfg.runs if runs is None else runs,
        "kwargs": repr(sorted(point.kwargs.items())),
        "variants": repr(point.variants),
        "sizes": repr(splits.sizes),
    }
    if splits.fingerprint:  # a sampled data set changes with --samples and --joint-ranges
        meta["data"] = splits.fingerprint
    return meta
