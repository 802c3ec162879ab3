"""Building blocks of the study's hyper-parameter grids (§6.2 of the reference).

A grid is a list of :class:`FitPoint` s. A fit point is one set of constructor arguments (one model is
trained per run for it); its *variants* are hyper-parameters that are evaluated on that same fitted model
without refitting (a number of winners K, a weight cutoff). The grid's columns j — the columns of the
study's ξ matrix — are the (fit point, variant) pairs in order (:func:`columns`).

Which model uses which grid, and why, is written in its entry of :mod:`torchik.study.registry`.
"""

from __future__ import annotations

import re
from collections.abc import Iterable
from dataclasses import dataclass, field

__all__ = ["QUICK_EPOCHS", "SAFE_NAME", "FitPoint", "columns", "ksom_k_values", "unit_points", "square_map_points",
           "winner_points", "cutoff_points"]

#: A file-name-safe identifier: fit point keys and model names become cache and figure file names.
SAFE_NAME = r"[A-Za-z0-9_][A-Za-z0-9_.-]{0,63}"
_SAFE_NAME = re.compile(SAFE_NAME)

#: SOM epochs of the quick grids (the models' default, 50, in the full grids).
QUICK_EPOCHS = 10


@dataclass(frozen=True)
class FitPoint:
    """One set of constructor arguments of a model and the variants evaluated on each fit.

    Attributes:
        key: File-name-safe identifier, unique within the model's grid (the cache entry's name).
        kwargs: Constructor keyword arguments (besides ``seed``).
        hp: The hyper-parameters shown in reports, e.g. ``{"Q": 25}`` or ``{"grid": [8, 8]}``.
        variants: Per-variant hyper-parameters applied after fitting, ``({},)`` when there are none.
    """

    key: str
    kwargs: dict = field(default_factory=dict)
    hp: dict = field(default_factory=dict)
    variants: tuple[dict, ...] = ({},)

    def __post_init__(self) -> None:
        # The key names a cache file: it must not be able to name a path.
        if not isinstance(self.key, str) or not _SAFE_NAME.fullmatch(self.key):
            raise ValueError(f"FitPoint: key must be a file-name-safe identifier (letters, digits, _ . -, not "
                             f"starting with . or -), got {self.key!r}")
        if not self.variants:
            raise ValueError("FitPoint: variants must hold at least one entry ({} for none)")


def ksom_k_values(units: int, task_dim: int) -> list[int]:
    """K values tried for a map of ``units`` prototypes: m + 1 (the smallest K that supports an affine map in
    m inputs) doubling up to ``units``, which is always included."""
    k_min = task_dim + 1
    ks: list[int] = []
    k = k_min
    while k < units:
        ks.append(k)
        k *= 2
    ks.append(units)
    return ks


def unit_points(qs: Iterable[int], extra: dict | None = None) -> list[FitPoint]:
    """One fit point per number of centres Q (constructor argument ``n_centers``), with ``extra`` constructor
    arguments."""
    return [FitPoint(key=f"Q{q:03d}", kwargs={"n_centers": q, **(extra or {})}, hp={"Q": q}) for q in qs]


def square_map_points(sides: Iterable[int], extra: dict | None = None) -> list[FitPoint]:
    """One fit point per square P×P map (constructor argument ``grid``), with ``extra`` constructor arguments."""
    return [
        FitPoint(key=f"P{p:02d}x{p:02d}", kwargs={"grid": (p, p), **(extra or {})}, hp={"grid": [p, p], "units": p * p})
        for p in sides
    ]


def winner_points(sides: Iterable[int], task_dim: int, *, quick: bool, extra: dict | None = None) -> list[FitPoint]:
    """Square P×P maps whose variants are the numbers of winners K of :func:`ksom_k_values` (three of them in
    a quick grid); one trained map serves every K."""
    points = []
    for p in sides:
        ks = ksom_k_values(p * p, task_dim)
        if quick:
            ks = sorted({ks[0], ks[len(ks) // 2], ks[-1]})
        points.append(
            FitPoint(
                key=f"P{p:02d}x{p:02d}",
                kwargs={"grid": (p, p), "k": ks[0], **(extra or {})},
                hp={"grid": [p, p], "units": p * p},
                variants=tuple({"K": k} for k in ks),
            )
        )
    return points


def cutoff_points(key: str, ks: Iterable[int], extra: dict | None = None) -> list[FitPoint]:
    """One fit point named ``key`` (a lazy model's single fit) whose variants are the cutoff steps K, with
    ``extra`` constructor arguments."""
    return [FitPoint(key=key, kwargs=dict(extra or {}), hp={}, variants=tuple({"K": k} for k in ks))]


def columns(points: list[FitPoint]) -> list[tuple[int, int, dict]]:
    """The ξ-matrix columns: ``(fit point index, variant index, hyper-parameters)`` in order."""
    return [(i, v, {**p.hp, **var}) for i, p in enumerate(points) for v, var in enumerate(p.variants)]
