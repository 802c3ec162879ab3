"""The study's cache of fitted fit points: one file ``cache/<model>/<key>.pt`` per fit point, written
atomically (:func:`atomic_save`), read back only when its key (:func:`cell_meta`: cache version, seed, runs,
hyper-parameters, variants, split sizes and, for a sampled data set, its fingerprint) matches the current
run (:func:`load_cell`), so a killed study resumes where it stopped.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import TYPE_CHECKING

import torch

from torchik.study.grids import FitPoint
from torchik.study.splits import Splits

if TYPE_CHECKING:
    from torchik.study.runner import StudyConfig

__all__ = ["CACHE_VERSION", "atomic_save", "load_cell", "cell_meta"]

#: Bump when the cache layout or the meaning of a cached number changes.
CACHE_VERSION = 1


def atomic_save(obj, path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    torch.save(obj, tmp)
    os.replace(tmp, path)


def load_cell(path: Path, meta: dict):
    if not path.is_file():
        return None
    try:
        entry = torch.load(path, weights_only=True)
    except Exception:  # a foreign or truncated file is refitted, not trusted
        return None
    return entry if entry.get("meta") == meta else None




def cell_meta(point: FitPoint, splits: Splits, cfg: StudyConfig) -> dict:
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
