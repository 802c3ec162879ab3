"""Hyper-parameter grids of the study (§6.2 of the reference), full and quick.

A grid is a list of :class:`FitPoint` s. A fit point is one set of constructor arguments (one model is
trained per run for it); its *variants* are hyper-parameters that are evaluated on that same fitted model
without refitting (KSOM's number of winners K, LWR's weight cutoff). The grid's columns j — the columns of
the study's ξ matrix — are the (fit point, variant) pairs in order.

Choices where the study is silent or inconsistent:

* RBFN, LMN: Q = 2..100 step 1 (the study's grid); width by the γ = dmax/√(2Q) default rule.
* LLM, KSOM: square maps P×P, P = 4..11 (16..121 units). KSOM's K runs over a handful of values per map,
  from the smallest workable K (an affine local map in m inputs needs m + 1 prototypes) doubling up to the
  number of units, which is always included. One trained map serves every K.
* CP: the study's text says 2..50 units for the planar arm and the PUMA and square maps for the HP6, but it
  selects 121 (planar) and 256 (PUMA) units, outside 2..50. torchik uses square maps for all three robots,
  P = 2..16 (4..256 units), which covers both the stated range and the selected sizes.
* LWR: one fit (the stored training set), cutoffs w_cut = mean(W) + 0.1 K for K = −5..5, with W the weights
  of the validation queries; a cutoff at or below zero cuts nothing.

The quick grids keep a few points of each and train the SOMs for ``QUICK_EPOCHS`` epochs, for smoke runs.
"""

from __future__ import annotations

from dataclasses import dataclass, field

__all__ = ["MODEL_NAMES", "FitPoint", "model_grid", "columns", "ksom_k_values"]

#: SOM epochs of the quick grids (the models' default, 50, in the full grids).
QUICK_EPOCHS = 10

#: The six models, in the study's order.
MODEL_NAMES: tuple[str, ...] = ("RBFN", "LMN", "LWR", "LLM", "CP", "KSOM")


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


def ksom_k_values(units: int, task_dim: int) -> list[int]:
    """K values tried for a KSOM map of ``units`` prototypes: m + 1 doubling up to ``units``."""
    k_min = task_dim + 1
    ks: list[int] = []
    k = k_min
    while k < units:
        ks.append(k)
        k *= 2
    ks.append(units)
    return ks


def _q_points(qs) -> list[FitPoint]:
    return [FitPoint(key=f"Q{q:03d}", kwargs={"n_centers": q}, hp={"Q": q}) for q in qs]


def _map_points(sides, extra: dict | None = None) -> list[FitPoint]:
    return [
        FitPoint(key=f"P{p:02d}x{p:02d}", kwargs={"grid": (p, p), **(extra or {})}, hp={"grid": [p, p], "units": p * p})
        for p in sides
    ]


def model_grid(name: str, task_dim: int, *, quick: bool = False) -> list[FitPoint]:
    """The grid of one model.

    Args:
        name: One of :data:`MODEL_NAMES`.
        task_dim: Input width m of the robot (2 or 3).
        quick: Return the small smoke-test grid.

    Returns:
        The fit points, in grid order.

    Raises:
        ValueError: For an unknown model name.
    """
    if name in ("RBFN", "LMN"):
        return _q_points([4, 12, 25, 40] if quick else range(2, 101))
    som_extra = {"schedule": {"epochs": QUICK_EPOCHS}} if quick else {}
    if name == "LLM":
        return _map_points([4, 7] if quick else range(4, 12), som_extra)
    if name == "CP":
        return _map_points([4, 8] if quick else range(2, 17), som_extra)
    if name == "KSOM":
        points = []
        for p in ([4, 7] if quick else range(4, 12)):
            ks = ksom_k_values(p * p, task_dim)
            if quick:
                ks = sorted({ks[0], ks[len(ks) // 2], ks[-1]})
            points.append(
                FitPoint(
                    key=f"P{p:02d}x{p:02d}",
                    kwargs={"grid": (p, p), "k": ks[0], **som_extra},
                    hp={"grid": [p, p], "units": p * p},
                    variants=tuple({"K": k} for k in ks),
                )
            )
        return points
    if name == "LWR":
        return [FitPoint(key="lwr", kwargs={}, hp={}, variants=tuple({"K": k} for k in range(-5, 6)))]
    raise ValueError(f"model_grid: unknown model {name!r}; expected one of {list(MODEL_NAMES)}")


def columns(points: list[FitPoint]) -> list[tuple[int, int, dict]]:
    """The ξ-matrix columns: ``(fit point index, variant index, hyper-parameters)`` in order."""
    return [(i, v, {**p.hp, **var}) for i, p in enumerate(points) for v, var in enumerate(p.variants)]
