"""The measurements behind the report's discussion of gaps (``results["diagnostics"]``), taken on the test
set with the selected models, and the sentences the report builds from them.

* :func:`boundary_shares`: the share of the planar arm's squared test error carried by the samples near the
  data set's boundary.
* :data:`BLEND`: what blending costs a model of normalized local maps (against its winner's local map alone
  and against maps fitted through the blend).
* :data:`BANDWIDTH`: what the study's bandwidth costs a locally weighted regression.

A model's entry in :mod:`torchik.study.registry` names the :class:`Diagnostic` that applies to it; this module
knows no model by name.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable
from dataclasses import dataclass

import torch
from torch import Tensor

from torchik import metrics
from torchik.study.records import ModelTest, Selection, Splits

__all__ = ["BOUNDARY_MARGIN", "Diagnostic", "BLEND", "BANDWIDTH", "boundary_shares", "finite_or_none", "format_e",
           "test_ms"]

#: Planar arm: test samples with θ2 < margin or θ2 > π − margin are "near the data set's boundary", where
#: dθ/dx is unbounded (θ2 → 0 outer reach, θ2 → π folded arm).
BOUNDARY_MARGIN = 0.2


@dataclass(frozen=True)
class Diagnostic:
    """One model-specific measurement and its wording in the report.

    Attributes:
        measure: ``measure(selection, splits) -> row``, the numbers stored in ``results["diagnostics"][name]``.
        causes: ``causes(name, row) -> sentences`` explaining a test error above the study's.
        summary: ``summary(name, row) -> line`` for the report's "Where the test error is" section.
    """

    measure: Callable[[Selection, Splits], dict]
    causes: Callable[[str, dict], list[str]]
    summary: Callable[[str, dict], str]


def finite_or_none(v) -> float | None:
    """``float(v)``, or ``None`` where it is not finite (JSON has no inf or NaN)."""
    return float(v) if math.isfinite(float(v)) else None


def test_ms(model, splits: Splits) -> float | None:
    """Test selection metric MS of a fitted model, ``None`` where it is not finite."""
    with torch.no_grad():
        return finite_or_none(metrics.selection_metric(metrics.joint_mse(model(splits.test_x), splits.test_theta)))


def boundary_shares(tests: dict[str, ModelTest], splits: Splits) -> dict:
    """Share of each model's squared test error carried by the planar arm's test samples near the boundary,
    θ2 < BOUNDARY_MARGIN (outer reach) or θ2 > π − BOUNDARY_MARGIN (folded).

    Shape:
        - splits.test_theta: ``[N_test, 2]``
        - tests[name].residuals: ``[N_test, 2]``
    """
    th2 = splits.test_theta[:, 1]
    near = (th2 < BOUNDARY_MARGIN) | (th2 > math.pi - BOUNDARY_MARGIN)
    shares = {}
    for name, tst in tests.items():
        sq = tst.residuals.pow(2).sum(-1)
        total = float(sq.sum())
        shares[name] = float(sq[near].sum()) / total if total > 0 else None
    return {"definition": f"theta2 < {BOUNDARY_MARGIN} or theta2 > pi - {BOUNDARY_MARGIN}",
            "sample_share": float(near.to(torch.float64).mean()), "error_share": shares}


def _refit_ms(model, x: Tensor, theta: Tensor, splits: Splits) -> float | None:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the grid sweep already recorded this cell's warnings
        try:
            model.fit(x, theta)
            return test_ms(model, splits)
        except (ValueError, RuntimeError):
            return None


# ------------------------------------------------------------------------------------------------ blending
def _blend_measure(sel: Selection, splits: Splits) -> dict:
    """The blended prediction against the winner's local map alone, the width γ against the median spacing
    of the centres, and the maps fitted jointly through the blend (``fitting="global"``)."""
    model = sel.model
    c, coef, x = model.centers_, model.coef_, splits.test_x
    row: dict = {"Q": int(c.shape[0]), "width": float(model.width_)}
    if c.shape[0] > 1:
        d = torch.cdist(c, c)
        d.fill_diagonal_(math.inf)
        row["centre_spacing"] = float(d.min(dim=-1).values.median())
    if coef.dim() == 3 and coef.shape[1] == c.shape[1] + 1:  # affine maps θ_i = [1; x − c_i]ᵀ coef_[i]
        win = torch.cdist(x, c).argmin(dim=-1)
        local = torch.cat([torch.ones_like(x[:, :1]), x - c[win]], dim=-1)
        pred = torch.einsum("kp,kpn->kn", local, coef[win])
        row["ms_winner_only"] = finite_or_none(metrics.selection_metric(metrics.joint_mse(pred, splits.test_theta)))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        row["ms_blended"] = test_ms(model, splits)
    glob = type(model)(**{**sel.point.kwargs, "fitting": "global"}, seed=sel.seed)
    row["ms_global_fit"] = _refit_ms(glob, splits.train_x[sel.i_star], splits.train_theta[sel.i_star], splits)
    return row


def _blend_causes(name: str, row: dict) -> list[str]:
    why = []
    if row.get("ms_winner_only") and row.get("ms_blended"):
        k = row["ms_blended"] / row["ms_winner_only"]
        if k > 2:
            spacing = row.get("centre_spacing")
            text = (f"the blended prediction (MS {row['ms_blended']:.2e}) is {k:.3g}× worse than the winner's local "
                    f"map alone ({row['ms_winner_only']:.2e}): the study's {name} fits each map on its hard Voronoi "
                    f"cell and blends them afterwards with width γ = {row['width']:.3g} m")
            if spacing is not None:
                text += (f"{' >' if row['width'] > spacing else ','} the median centre spacing {spacing:.3g} m, so "
                         "each prediction mixes neighbours' affine maps extrapolated outside their cells")
            why.append(text)
        if row.get("ms_global_fit") is not None:
            why.append(f"fitting all local maps jointly through the blend ({name}(fitting='global'), beyond the study) "
                       f"gives MS {row['ms_global_fit']:.2e}")
    return why


def _blend_summary(name: str, row: dict) -> str:
    parts = [f"Q = {row['Q']}, γ = {row['width']:.3g} m"]
    if "centre_spacing" in row:
        parts.append(f"median centre spacing {row['centre_spacing']:.3g} m")
    parts.append(f"test MS blended {format_e(row.get('ms_blended'))}")
    if "ms_winner_only" in row:
        parts.append(f"winner's map alone {format_e(row['ms_winner_only'])}")
    if "ms_global_fit" in row:
        parts.append(f"maps fitted through the blend (fitting='global') {format_e(row['ms_global_fit'])}")
    text = f"- {name} (selected): " + ", ".join(parts) + "."
    if row.get("ms_winner_only") and row.get("ms_blended") and row["ms_blended"] > 2 * row["ms_winner_only"]:
        text += (f" Blending the hard-cell maps costs a factor {row['ms_blended'] / row['ms_winner_only']:.3g}: "
                 "each prediction mixes neighbours' maps extrapolated outside their cells.")
    return text


#: A model of normalized local affine maps on hard Voronoi cells: what the blend costs.
BLEND = Diagnostic(measure=_blend_measure, causes=_blend_causes, summary=_blend_summary)


# ------------------------------------------------------------------------------------------------ bandwidth
def _bandwidth_measure(sel: Selection, splits: Splits) -> dict:
    """Test MS with the study's bandwidth σ_j = std of input j and with 0.1 σ_j, both without cutoff."""
    sigma = sel.model.bandwidth_.tolist()
    row: dict = {"bandwidth": sigma}
    x, theta = splits.train_x[sel.i_star], splits.train_theta[sel.i_star]
    for label, factor in (("ms_sigma", 1.0), ("ms_0.1sigma", 0.1)):
        model = type(sel.model)(**{**sel.point.kwargs, "bandwidth": [factor * v for v in sigma]}, seed=0)
        row[label] = _refit_ms(model, x, theta, splits)
    return row


def _narrower_is_better(row: dict) -> bool:
    return bool(row.get("ms_sigma") and row.get("ms_0.1sigma") and row["ms_0.1sigma"] < row["ms_sigma"] / 3)


def _bandwidth_causes(name: str, row: dict) -> list[str]:
    if not _narrower_is_better(row):
        return []
    return [f"the study's bandwidth σ_j = std of input j is wide: without cutoff the test MS is "
            f"{row['ms_sigma']:.2e} at σ_j and {row['ms_0.1sigma']:.2e} at 0.1 σ_j, and the grid varies "
            "only the cutoff, not the bandwidth"]


def _bandwidth_summary(name: str, row: dict) -> str:
    return (f"- {name} without cutoff: test MS {format_e(row.get('ms_sigma'))} at the study's bandwidth σ_j = std "
            f"of input j, {format_e(row.get('ms_0.1sigma'))} at 0.1 σ_j."
            + (" The study's bandwidth is too wide for this data set; its grid varies only the cutoff."
               if _narrower_is_better(row) else ""))


#: A locally weighted regression with a per-input bandwidth: what the study's bandwidth costs.
BANDWIDTH = Diagnostic(measure=_bandwidth_measure, causes=_bandwidth_causes, summary=_bandwidth_summary)


def format_e(v) -> str:
    """``v`` as ``1.2345e-06``, or "—" for ``None`` and non-finite values."""
    return "—" if v is None or (isinstance(v, float) and not math.isfinite(v)) else f"{v:.4e}"
