"""The tuned variants' grids: extended, validation-selected grids beyond the study's (accuracy issue #11).

Each of the six models gets a second registry record, ``<name>-tuned``
(:data:`torchik.study.registry.TUNED`), run through the same protocol machinery as the study's own records:
grid columns j, runs i, the j*/i* selection on validation, one cache file per fit point (under
``cache/<name>-tuned/``, so no tuned cell ever shares a file with a protocol cell), resume, the same backends.
Only the grids differ, and the number of runs: a tuned grid runs :data:`TUNED_RUNS` runs per column (the
study's 10 where ``--runs`` asks for fewer than that), so that the three robots' tuned grids fit in about
100 s each on a 2-core machine. Three runs still give the selection a mean over re-splits, which is what
j* needs; i* then picks the best of three fits rather than of ten.

The grids (full; the quick grids keep two of each, for smoke runs):

* RBFN: Q = 200, 640 normalized units × widths 2–8× the study's γ = dmax/√(2Q) rule × ridge 1e-12, 1e-10,
  and 640 plain Gaussian units with a polynomial tail of degree 2 or 4 × the same widths and ridges (24 columns).
* LMN: fitted globally (one least-squares problem over the blended local maps, where the study fits each
  map on its own cell), Q = 50..200 × widths 1–6× × ridge 0, 1e-12, 1e-9 (45 columns).
* LWR: bandwidth factors 1/32..1/2 of the study's σ_j × (degree 1 or 2) × (cutoff 0 or 1e-4) (28 columns,
  7 fits).
* LLM: maps 3×3..12×12 × (affine or local quadratic maps) (14 columns).
* KSOM: maps 4×4..12×12 × (degree 1 or 2) × numbers of winners K (one trained map per size), plus 20×20 and
  25×25 maps trained in batch mode to a final neighbourhood of 0.2 with local quadratic fits over K winners doubling from 1 + m + m(m + 1)/2.
* CP: maps 16×16..28×28 at 50 epochs and 28×28 at 100 epochs (5 columns).

Which settings the grids hold, and why, is in each builder's docstring; the report and ``results.json``
show the selected settings decoded (``Q``, ``width_factor``, ``grid``, ``epochs``, ...).
"""

from __future__ import annotations

from torchik.quantizers import SOMSchedule
from torchik.study.grids import QUICK_EPOCHS, FitPoint, ksom_k_values

__all__ = ["TUNED_RUNS", "SUFFIX", "rbfn_points", "lmn_points", "lwr_points", "llm_points", "ksom_points",
           "cp_points", "set_local_fit", "set_degree_winners", "quadratic_terms"]

#: Runs per column of a tuned grid (at most the study's ``--runs``).
TUNED_RUNS = 3
#: The suffix of a tuned record's name (a study model name + SUFFIX).
SUFFIX = "-tuned"


def _num(v: float) -> str:
    """A number as a file-name-safe key part: 8 -> ``8``, 0.25 -> ``0.25``, 1e-8 -> ``1e-08``."""
    return f"{v:g}"


def set_local_fit(model, variant: dict, x_val) -> dict:
    """Variant "degree d, cutoff c" of a fitted LWR: both are prediction-time options, so one fit (one
    bandwidth) serves every variant; returns what the report shows."""
    model.degree = int(variant["degree"])
    model.cutoff = float(variant["cutoff"])
    return {"degree": int(variant["degree"]), "cutoff": float(variant["cutoff"])}


def set_degree_winners(model, variant: dict, x_val) -> dict:
    """Variant "degree d, K winners" of a fitted KSOM: the local map's degree and the number of winners are
    both applied at prediction, so one trained map serves every variant."""
    model.degree = int(variant["degree"])
    model.k = int(variant["K"])
    return {"degree": int(variant["degree"]), "K": int(variant["K"])}


def quadratic_terms(task_dim: int) -> int:
    """Coefficients of a local quadratic map in m = ``task_dim`` inputs: 1 + m + m(m + 1)/2."""
    return 1 + task_dim + task_dim * (task_dim + 1) // 2


def _kernel_points(qs, wfs, ridges, extra: dict) -> list[FitPoint]:
    return [FitPoint(key=f"Q{q:03d}_w{_num(w)}_r{_num(r)}",
                     kwargs={"n_centers": q, "width_factor": float(w), "ridge": float(r), **extra},
                     hp={"Q": q, "width_factor": float(w), "ridge": float(r)})
            for q in qs for w in wfs for r in ridges]


def rbfn_points(task_dim: int, quick: bool) -> list[FitPoint]:
    """RBFN, two families. The study's normalized units: Q = 200 or 640 K-means centres (640: the PUMA's
    training set, one centre per sample), widths 2–8× the study's γ rule, ridge 1e-12 or 1e-10 (relative to
    the Gram matrix's mean diagonal). And the classical RBF network with a polynomial tail: plain Gaussian
    units (``normalized=False``) on 640 centres plus a global polynomial of degree 2 or 4 in the standardized
    inputs (``trend``), same widths and ridges. The 6R arms' smooth maps select wide units held in check by a
    tiny ridge, and their test sets' points at the workspace's edge want the tail, which extrapolates where
    the units cannot (measured on one split: PUMA 4.2e-5 normalized, 2.1e-5 with the tail)."""
    if quick:
        return _kernel_points([25, 100], [1.0, 4.0], [0.0], {})
    return (_kernel_points([200, 640], [2, 4, 8], [1e-12, 1e-10], {})
            + [FitPoint(key=f"Q{q:03d}_w{_num(w)}_r{_num(r)}_t{t}",
                        kwargs={"n_centers": q, "width_factor": float(w), "ridge": float(r), "normalized": False,
                                "trend": t},
                        hp={"Q": q, "width_factor": float(w), "ridge": float(r), "normalized": False, "trend": t})
               for t in (2, 4) for q in (640,) for w in (2, 4, 8) for r in (1e-12, 1e-10)])


def lmn_points(task_dim: int, quick: bool) -> list[FitPoint]:
    """LMN fitted globally (one least-squares problem over the blended local maps, where the study fits each
    map on its own cell): Q = 50..200, widths 1–6× the γ rule, ridge 0, 1e-12 or 1e-9. Q = 400 selected
    slightly better on the HP6 in one split, at ten times a Q = 100 fit's cost; it is left out."""
    if quick:
        return _kernel_points([25, 50], [1.0, 2.0], [0.0], {"fitting": "global"})
    return _kernel_points([50, 100, 200], [1, 2, 3, 4, 6], [0.0, 1e-12, 1e-9], {"fitting": "global"})


def lwr_points(task_dim: int, quick: bool) -> list[FitPoint]:
    """LWR: one fit per bandwidth factor (times the study's σ_j = std of input j), 1/32..1/2; the variants
    are the local fit's degree (1 affine, 2 quadratic) and an absolute cutoff (0 or 1e-4): narrow kernels
    with a large cutoff leave queries too few samples, so the protocol's mean(W) + 0.1 K cutoffs are not
    used here."""
    factors = [1 / 16, 1 / 4] if quick else [1 / 32, 1 / 16, 1 / 8, 3 / 16, 1 / 4, 3 / 8, 1 / 2]
    variants = tuple({"degree": d, "cutoff": c} for d in (1, 2) for c in ((0.0,) if quick else (0.0, 1e-4)))
    return [FitPoint(key=f"b{_num(f)}", kwargs={"bandwidth_factor": f}, hp={"bandwidth_factor": f},
                     variants=variants) for f in factors]


def _som_points(sides, epochs, degrees=(1,), extra: dict | None = None) -> list[FitPoint]:
    return [FitPoint(key=f"P{p:02d}x{p:02d}_e{e}" + (f"_d{d}" if len(degrees) > 1 else ""),
                     kwargs={"grid": (p, p), "schedule": SOMSchedule(epochs=e), **({"degree": d} if len(degrees) > 1
                                                                                   else {}), **(extra or {})},
                     hp={"grid": [p, p], "units": p * p, "epochs": e, **({"degree": d} if len(degrees) > 1 else {})})
            for e in epochs for d in degrees for p in sides]


def llm_points(task_dim: int, quick: bool) -> list[FitPoint]:
    """LLM: square maps 3×3..12×12, affine (degree 1) or local quadratic (degree 2) maps per unit, 50 epochs
    (more epochs changed the validation error by a few per cent at three times the cost). Quadratic maps
    want small maps: each unit's cell must hold enough samples for 1 + m + m(m + 1)/2 coefficients."""
    if quick:
        return _som_points([4, 6], [QUICK_EPOCHS], (1, 2))
    return _som_points([3, 4, 5, 6, 8, 10, 12], [50], (1, 2))


def cp_points(task_dim: int, quick: bool) -> list[FitPoint]:
    """CP: square maps 16×16..28×28 (the protocol: up to 16×16), 50 epochs, and 28×28 at 100 epochs (three
    times the epochs lowered the validation error by about 5 % at three times the cost). A map with more units
    than training samples cannot be fitted and is scored inf."""
    if quick:
        return _som_points([6, 10], [QUICK_EPOCHS])
    return _som_points([16, 20, 24, 28], [50]) + _som_points([28], [100])


def ksom_points(task_dim: int, quick: bool) -> list[FitPoint]:
    """KSOM: square maps 4×4..12×12, 50 epochs; the variants are the local map's degree and the numbers of
    winners K: from m + 1 (degree 1) or 1 + m + m(m + 1)/2 (degree 2, the coefficients of a quadratic map)
    doubling up to the number of units."""
    sides, epochs = ([4, 6], QUICK_EPOCHS) if quick else ([4, 6, 8, 10, 12], 50)
    points = []
    for p in sides:
        units = p * p
        variants = []
        for degree in (1, 2):
            ks = ksom_k_values(units, task_dim) if degree == 1 else _doubling(quadratic_terms(task_dim), units)
            if quick:
                ks = sorted({ks[0], ks[-1]})
            variants += [{"degree": degree, "K": k} for k in ks]
        points.append(FitPoint(key=f"P{p:02d}x{p:02d}_e{epochs}",
                               kwargs={"grid": (p, p), "k": variants[0]["K"], "schedule": SOMSchedule(epochs=epochs)},
                               hp={"grid": [p, p], "units": units, "epochs": epochs},
                               variants=tuple(variants)))
    if not quick:
        # Large maps trained in batch mode down to a small final neighbourhood (sigma_f 0.2): less smoothed
        # prototypes, which the local quadratic fits over K winners need (HP6: 6.6e-5 against 5e-4 on 12x12).
        for p in (20, 25):
            units = p * p
            variants = [{"degree": 2, "K": k} for k in _doubling(quadratic_terms(task_dim), units)]
            points.append(FitPoint(key=f"P{p:02d}x{p:02d}_e50_batch_sf0.2",
                                   kwargs={"grid": (p, p), "k": variants[0]["K"],
                                           "schedule": SOMSchedule(epochs=50, mode="batch", sigma_f=0.2)},
                                   hp={"grid": [p, p], "units": units, "epochs": 50, "mode": "batch", "sigma_f": 0.2},
                                   variants=tuple(variants)))
    return points


def _doubling(k_min: int, units: int) -> list[int]:
    ks, k = [], k_min
    while k < units:
        ks.append(k)
        k *= 2
    return [*ks, units]
