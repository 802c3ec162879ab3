"""The measurements behind the report's discussion of gaps (``results["diagnostics"]``), taken on the test
set with the selected models: the share of the planar arm's squared test error carried by the samples near
the data set's boundary, what blending costs the LMN (against its winner's local map alone and against maps
fitted through the blend) and what the study's bandwidth costs the LWR.
"""

from __future__ import annotations

import math
import warnings

import torch

from torchik import metrics
from torchik.study.runner import (
    BOUNDARY_MARGIN,
    StudyConfig,
    _clean,
    _model_class,
    _test_ms,
    build_model,
)
from torchik.study.splits import Splits, has_study_grid

__all__ = ["diagnostics"]


def diagnostics(robot, selections: dict, tests: dict, splits: Splits, cfg: StudyConfig) -> dict:
    """Measurements behind the report's discussion of gaps (test set, selected models).

    * ``boundary`` (planar arm only): the share of each model's squared test error carried by the test samples
      near the data set's boundary, θ2 < BOUNDARY_MARGIN (outer reach) or θ2 > π − BOUNDARY_MARGIN (folded),
      where the inverse map's derivative is unbounded.
    * ``LMN``: the study's blended prediction against the winner's local map alone, the width γ against the
      median spacing of the centres and, where torchik's LMN offers it, the maps fitted jointly through the
      blend (``fitting="global"``).
    * ``LWR``: test MS with the study's bandwidth σ_j = std of input j and with 0.1 σ_j, both without cutoff.
    """
    out: dict = {}
    if robot.name == "planar2r" and has_study_grid(robot):
        th2 = splits.test_theta[:, 1]
        near = (th2 < BOUNDARY_MARGIN) | (th2 > math.pi - BOUNDARY_MARGIN)
        shares = {}
        for name, tst in tests.items():
            sq = tst["residuals"].pow(2).sum(-1)
            total = float(sq.sum())
            shares[name] = float(sq[near].sum()) / total if total > 0 else None
        out["boundary"] = {"definition": f"theta2 < {BOUNDARY_MARGIN} or theta2 > pi - {BOUNDARY_MARGIN}",
                           "sample_share": float(near.to(torch.float64).mean()), "error_share": shares}
    i = {n: sel["i_star"] for n, sel in selections.items()}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        if "LMN" in selections:
            out["LMN"] = _lmn_diagnostics(selections["LMN"], splits)
        if "LWR" in selections:
            sel = selections["LWR"]
            model = sel["model"]
            sigma = model.bandwidth_.tolist()
            row = {"bandwidth": sigma}
            for label, factor in (("ms_sigma", 1.0), ("ms_0.1sigma", 0.1)):
                lwr = build_model("LWR", {**sel["point"].kwargs, "bandwidth": [factor * v for v in sigma]}, 0)
                try:
                    lwr.fit(splits.train_x[i["LWR"]], splits.train_theta[i["LWR"]])
                    row[label] = _test_ms(lwr, splits)
                except (ValueError, RuntimeError):
                    row[label] = None
            out["LWR"] = row
    return out


def _lmn_diagnostics(sel: dict, splits: Splits) -> dict:
    import inspect

    model = sel["model"]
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
        row["ms_winner_only"] = _clean(metrics.selection_metric(metrics.joint_mse(pred, splits.test_theta)))
    row["ms_blended"] = _test_ms(model, splits)
    cls = _model_class("LMN")
    if "fitting" in inspect.signature(cls.__init__).parameters:
        glob = build_model("LMN", {**sel["point"].kwargs, "fitting": "global"}, sel["seed"])
        try:
            glob.fit(splits.train_x[sel["i_star"]], splits.train_theta[sel["i_star"]])
            row["ms_global_fit"] = _test_ms(glob, splits)
        except (ValueError, RuntimeError):
            row["ms_global_fit"] = None
    return row
