"""The tuned variants' grids: extended, validation-selected grids beyond the study's (accuracy issue #11).

Each of the six models gets a second registry record, ``<name>-tuned``
(:data:`torchik.study.registry.TUNED`), run through the same protocol machinery as the study's own records:
grid columns j, runs i, the j*/i* selection on validation, one cache file per fit point (under
``cache/<name>-tuned/``, so no tuned cell ever shares a file with a protocol cell), resume, the same backends.
Only the grids differ, and the number of runs: a tuned grid runs :data:`TUNED_RUNS` runs per column (the
study's 10 where ``--runs`` asks for fewer than that), so that the three robots' tuned grids fit in about
100 s each on a 2-core machine. Three runs still give the selection a mean over re-splits, which is what
j* needs; i* then picks the best of three fits rather than of ten.

The grids (full; the quick grids keep two or three points of each):

* RBFN, LMN: more centres (Q up to 200) and Gaussian units wider than the study's γ = dmax/√(2Q) rule;
  LMN fitted globally (one least-squares problem over the blended local maps), which the study's per-cell
  fit is not.
* LWR: narrower bandwidths than the study's σ_j = std of input j (factors of σ), the cutoff steps of the
  protocol as variants.
* LLM, KSOM, CP: larger maps and longer SOM training.

Which settings the grids hold, and why, is in each builder's docstring; the report and ``results.json``
show the selected settings decoded (``Q``, ``width_factor``, ``grid``, ``epochs``, ...).
"""

from __future__ import annotations

from torchik.quantizers import SOMSchedule
from torchik.study.grids import QUICK_EPOCHS, FitPoint, ksom_k_values

__all__ = ["TUNED_RUNS", "SUFFIX", "rbfn_points", "lmn_points", "lwr_points", "llm_points", "ksom_points",
           "cp_points"]

#: Runs per column of a tuned grid (at most the study's ``--runs``).
TUNED_RUNS = 3
#: The suffix of a tuned record's name (a study model name + SUFFIX).
SUFFIX = "-tuned"


def _num(v: float) -> str:
    """A number as a file-name-safe key part: 8 -> ``8``, 0.25 -> ``0.25``, 1e-8 -> ``1e-08``."""
    return f"{v:g}"


def _kernel_points(qs, extra: dict, hp_extra: dict | None = None) -> list[FitPoint]:
    return [FitPoint(key=f"Q{q:03d}", kwargs={"n_centers": q, **extra}, hp={"Q": q, **(hp_extra or {})})
            for q in qs]


def rbfn_points(task_dim: int, quick: bool) -> list[FitPoint]:
    """RBFN: Q centres (K-means), the output layer by least squares."""
    return _kernel_points([25, 100] if quick else [50, 100, 150, 200], {})


def lmn_points(task_dim: int, quick: bool) -> list[FitPoint]:
    """LMN: Q centres, the local affine maps fitted globally (one least-squares problem over the blend)."""
    return _kernel_points([25, 100] if quick else [50, 100, 150, 200], {"fitting": "global"},
                          {"fitting": "global"})


def lwr_points(task_dim: int, quick: bool) -> list[FitPoint]:
    """LWR: one fit per bandwidth; the protocol's cutoff steps K = −5..5 as variants (K = −5 cuts nothing)."""
    ks = (-5, 0) if quick else tuple(range(-5, 6))
    return [FitPoint(key="lwr", kwargs={}, hp={}, variants=tuple({"K": k} for k in ks))]


def _som_points(sides, epochs: int, extra: dict | None = None) -> list[FitPoint]:
    return [FitPoint(key=f"P{p:02d}x{p:02d}_e{epochs}",
                     kwargs={"grid": (p, p), "schedule": SOMSchedule(epochs=epochs), **(extra or {})},
                     hp={"grid": [p, p], "units": p * p, "epochs": epochs})
            for p in sides]


def llm_points(task_dim: int, quick: bool) -> list[FitPoint]:
    """LLM: square maps up to 14×14 units, trained 100 epochs (the protocol: up to 11×11, 50 epochs)."""
    if quick:
        return _som_points([5, 8], QUICK_EPOCHS)
    return _som_points([8, 10, 12, 14], 100)


def cp_points(task_dim: int, quick: bool) -> list[FitPoint]:
    """CP: square maps up to 24×24 units, trained 100 epochs (the protocol: up to 16×16, 50 epochs)."""
    if quick:
        return _som_points([6, 10], QUICK_EPOCHS)
    return _som_points([12, 16, 20, 24], 100)


def ksom_points(task_dim: int, quick: bool) -> list[FitPoint]:
    """KSOM: square maps up to 14×14 units trained 100 epochs; the numbers of winners K as variants."""
    sides, epochs = ([5, 8], QUICK_EPOCHS) if quick else ([8, 10, 12, 14], 100)
    points = []
    for p in sides:
        ks = ksom_k_values(p * p, task_dim)
        if quick:
            ks = sorted({ks[0], ks[-1]})
        points.append(FitPoint(key=f"P{p:02d}x{p:02d}_e{epochs}",
                               kwargs={"grid": (p, p), "k": ks[0], "schedule": SOMSchedule(epochs=epochs)},
                               hp={"grid": [p, p], "units": p * p, "epochs": epochs},
                               variants=tuple({"K": k} for k in ks)))
    return points
