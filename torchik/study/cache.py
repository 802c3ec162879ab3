"""The study's cache of fitted fit points: one file ``cache/<model>/<key>.pt`` per fit point, written
atomically (:func:`atomic_save`), read back only when its key (:func:`cell_meta`: cache version, seed, runs,
hyper-parameters, variants, split sizes and, for a sampled data set, its fingerprint) matches the current
run (:func:`load_cell`), so a killed study resumes where it stopped.
"""

from __future__ import annotations

import os
from dataclasses import asdict
from pathlib import Path

import torch

from torchik.study.config import StudyConfig
from torchik.study.grids import FitPoint
from torchik.study.records import CellResult, Splits

__all__ = ["CACHE_VERSION", "atomic_save", "save_cell", "load_cell", "cell_meta"]

#: Bump when the cache layout or the meaning of a cached number changes.
CACHE_VERSION = 1


def atomic_save(obj, path: Path) -> None:
    """``torch.save(obj, path)`` through a temporary file and a rename, so ``path`` is never half-written."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    torch.save(obj, tmp)
    os.replace(tmp, path)


def save_cell(cell: CellResult, meta: dict, path: Path) -> None:
    """Write one fitted fit point and its cache key ``meta`` to ``path``."""
    atomic_save({**asdict(cell), "meta": meta}, path)


def load_cell(path: Path, meta: dict) -> CellResult | None:
    """The cached fit point at ``path`` if its key equals ``meta``, else ``None`` (it is then refitted)."""
    if not path.is_file():
        return None
    try:
        entry = torch.load(path, weights_only=True)
    except Exception:  # a foreign or truncated file is refitted, not trusted
        return None
    if not isinstance(entry, dict) or entry.get("meta") != meta:
        return None
    return CellResult(**{k: v for k, v in entry.items() if k != "meta"})


def cell_meta(point: FitPoint, splits: Splits, cfg: StudyConfig) -> dict:
    """The cache key of one fit point under the settings ``cfg``."""
    meta = {
        "version": CACHE_VERSION,
        "seed": cfg.seed,
        "runs": cfg.runs,
        "kwargs": repr(sorted(point.kwargs.items())),
        "variants": repr(point.variants),
        "sizes": repr(splits.sizes),
    }
    if splits.fingerprint:  # a sampled data set changes with --samples and --joint-ranges
        meta["data"] = splits.fingerprint
    return meta
