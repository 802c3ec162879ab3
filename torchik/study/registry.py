"""The models the study runs, one :class:`ModelSpec` record each, in the study's order.

A record says everything the study needs to know about a model: its class, its grid (full and quick), the
variants evaluated on each fit without refitting, the seed family its runs draw from, the diagnostic the
report measures for it, and the report's notes. The runner, the report, the figures and the diagnostics
loop over :data:`REGISTRY`; adding a model to the study is one entry here (and, if the reference study
published figures for it, its rows in :mod:`torchik.study.reference`).

Grid choices where the study is silent or inconsistent:

* RBFN, LMN: Q = 2..100 step 1 (the study's grid); width by the γ = dmax/√(2Q) default rule.
* LLM, KSOM: square maps P×P, P = 4..11 (16..121 units). KSOM's K runs over a handful of values per map,
  from the smallest workable K (an affine local map in m inputs needs m + 1 prototypes) doubling up to the
  number of units, which is always included. One trained map serves every K.
* CP: the study's text says 2..50 units for the planar arm and the PUMA and square maps for the HP6, but it
  selects 121 (planar) and 256 (PUMA) units, outside 2..50. torchik uses square maps for all three robots,
  P = 2..16 (4..256 units), which covers both the stated range and the selected sizes.
* LWR: one fit (the stored training set), cutoffs w_cut = mean(W) + 0.1 K for K = −5..5, with W the weights
  of the validation queries; a cutoff at or below zero cuts nothing.

Every fit point passes the study's settings of its model explicitly (:data:`STUDY_SETTINGS`, and the SOM
schedule), never the constructor defaults: the defaults are the settings measured best for users
(``scripts/bench_defaults.py``), which are not the study's, and the protocol's cells, numbers and cache keys
must not move when a default does.

The quick grids keep a few points of each and train the SOMs for ``QUICK_EPOCHS`` epochs, for smoke runs.

:data:`TUNED` holds a second record of each model, ``<name>-tuned``: the same class and variant rule on the
extended grids of :mod:`torchik.study.tuned`, with fewer runs per column and seeds of its own family. The
runner runs them through the same protocol after the study's models and reports them apart (``results.json``
``tuned``); :func:`get` finds both kinds of record.
"""

from __future__ import annotations

import re
from collections.abc import Callable
from dataclasses import dataclass

from torch import Tensor

from torchik.models import CP, GP, KSOM, LLM, LMN, LWR, MLP, RBFN
from torchik.quantizers import SOMSchedule
from torchik.study.diagnostics import BANDWIDTH, BLEND, Diagnostic
from torchik.study import tuned as _tuned
from torchik.study.grids import (
    QUICK_EPOCHS,
    SAFE_NAME,
    FitPoint,
    cutoff_points,
    square_map_points,
    unit_points,
    winner_points,
)

__all__ = ["BaselineSpec", "BASELINES", "RATIO_BASELINE", "ModelSpec", "REGISTRY", "MODEL_NAMES", "STUDY_SETTINGS",
           "TUNED", "TUNED_OF", "get", "runs_of", "set_winners", "set_weight_cutoff"]


def set_winners(model, variant: dict, x_val: Tensor) -> dict:
    """Variant "K winners": set the number of winners ``k`` of a fitted model; return what the report shows."""
    model.k = int(variant["K"])
    return {"K": int(variant["K"])}


def set_weight_cutoff(model, variant: dict, x_val: Tensor) -> dict:
    """Variant "cutoff step K": the cutoff w_cut = mean(W) + 0.1 K with W the weights of the validation
    queries ``x_val [N_val, m]`` (a cutoff at or below zero cuts nothing, the study's "no cut")."""
    w_mean = float(model.mean_weight(x_val))
    w_cut = w_mean + 0.1 * variant["K"]
    # The model accepts cutoffs in [0, 1): below 0 nothing is cut, at 1 or above everything would be (it then
    # keeps each query's heaviest sample), so the rule's value is clamped into that range.
    model.cutoff = min(max(w_cut, 0.0), 1.0 - 1e-12)
    return {"K": int(variant["K"]), "w_cut": w_cut, "mean_W": w_mean}


@dataclass(frozen=True)
class ModelSpec:
    """One model of the study.

    Attributes:
        name: The study's name of the model (the key of the reference tables and of ``results.json``).
        cls: The model class; the study builds ``cls(**point.kwargs, seed=seed)``.
        grid: ``grid(task_dim, quick) -> fit points``: the model's grid for inputs of width m.
        variant: ``variant(model, hp, x_val [N_val, m]) -> shown``: applies a variant's hyper-parameters to a
            fitted model and returns what the report shows; ``None`` when the grid has no variants.
        seed_family: The first part of every run's seed (:func:`torchik.study.config.derive_seed`). Models of
            one family with the same fit point key and run draw the same seed.
        diagnostic: The measurement the report's discussion of gaps takes on the selected model, or ``None``.
        note_when_lower: A sentence the report adds where the model's test error is below the study's.
        robot_notes: Robot name -> a sentence the report adds to the model's gap on that robot.
        runs: The most runs per grid column (``None``: the study's ``--runs``); a tuned grid runs fewer.
        base: The study model a tuned record varies (``None`` for the study's own records).
    """

    name: str
    cls: type
    grid: Callable[[int, bool], list[FitPoint]]
    variant: Callable[[object, dict, Tensor], dict] | None = None
    seed_family: str = ""
    diagnostic: Diagnostic | None = None
    note_when_lower: str | None = None
    robot_notes: tuple[tuple[str, str], ...] = ()
    runs: int | None = None
    base: str | None = None

    def __post_init__(self) -> None:
        # The name becomes cache folder and figure file names: it must not be able to name a path.
        if not isinstance(self.name, str) or not re.fullmatch(SAFE_NAME, self.name):
            raise ValueError(f"ModelSpec: name must be a file-name-safe identifier (letters, digits, _ . -), "
                             f"got {self.name!r}")
        if not isinstance(self.cls, type):
            raise TypeError(f"ModelSpec({self.name}): cls must be a model class, got {type(self.cls).__name__}")

    def build(self, kwargs: dict, seed: int):
        """A fresh, unfitted model ``cls(**kwargs, seed=seed)``."""
        return self.cls(**kwargs, seed=seed)

    def apply_variant(self, model, variant: dict, x_val: Tensor) -> dict:
        """Apply ``variant`` to a fitted ``model`` (nothing for an empty variant); return what the report shows."""
        if not variant or self.variant is None:
            return {}
        return self.variant(model, variant, x_val)

    def robot_note(self, robot: str) -> str | None:
        """The report's note on this model for ``robot``, if any."""
        return dict(self.robot_notes).get(robot)


#: The study's settings of each model besides its grid's hyper-parameters (study.md §4–§6), passed to every
#: protocol fit point. RBFN: normalized Gaussian units, width γ = dmax/√(2Q), θ = M [1; z] by OLS. LMN: the
#: same units, each local map fitted by least squares on its own cell. LWR: D = diag(1/σ_j²) with σ_j the
#: standard deviation of input j, a local affine fit (the cutoff is the variant). LLM, KSOM: local linear maps.
#: Where the study's text and torchik differ by a documented known issue (study.md §5), the protocol keeps
#: torchik's form: affine local maps (``bias=True``) and the weighted LWR fit (``weighted=True``).
STUDY_SETTINGS: dict[str, dict] = {
    "RBFN": {"width": None, "width_factor": 1.0, "ridge": 0.0, "normalized": True, "trend": None,
             "max_iter": 100, "tol": 1e-4},
    "LMN": {"width": None, "width_factor": 1.0, "ridge": 0.0, "bias": True, "fitting": "local",
            "max_iter": 100, "tol": 1e-4},
    "LWR": {"bandwidth": None, "bandwidth_factor": 1.0, "degree": 1, "cutoff": 0.0, "weighted": True},
    "LLM": {"bias": True, "degree": 1},
    "CP": {},
    "KSOM": {"bias": True, "degree": 1},
}


def _som_extra(name: str, quick: bool) -> dict:
    return {**STUDY_SETTINGS[name], "schedule": SOMSchedule(epochs=QUICK_EPOCHS) if quick else SOMSchedule()}


_AFFINE_NOTE = ("our local maps are affine [1; x] where the study's have no constant term (study.md §5 known issue), "
                "a difference that can lower the error; not measured here")

#: The study's models, in its order.
REGISTRY: dict[str, ModelSpec] = {spec.name: spec for spec in (
    ModelSpec(name="RBFN", cls=RBFN, seed_family="KMEANS",
              grid=lambda m, quick: unit_points([4, 12, 25, 40] if quick else range(2, 101),
                                                STUDY_SETTINGS["RBFN"])),
    # Same seed family as RBFN: the same Q and run draw the same K-means centres, so the two models' comparison
    # is about the output layer alone.
    ModelSpec(name="LMN", cls=LMN, seed_family="KMEANS", diagnostic=BLEND, note_when_lower=_AFFINE_NOTE,
              grid=lambda m, quick: unit_points([4, 12, 25, 40] if quick else range(2, 101), STUDY_SETTINGS["LMN"])),
    ModelSpec(name="LWR", cls=LWR, seed_family="LWR", variant=set_weight_cutoff, diagnostic=BANDWIDTH,
              grid=lambda m, quick: cutoff_points("lwr", range(-5, 6), STUDY_SETTINGS["LWR"])),
    ModelSpec(name="LLM", cls=LLM, seed_family="LLM", note_when_lower=_AFFINE_NOTE,
              grid=lambda m, quick: square_map_points([4, 7] if quick else range(4, 12), _som_extra("LLM", quick))),
    ModelSpec(name="CP", cls=CP, seed_family="CP",
              grid=lambda m, quick: square_map_points([4, 8] if quick else range(2, 17), _som_extra("CP", quick))),
    ModelSpec(name="KSOM", cls=KSOM, seed_family="KSOM", variant=set_winners,
              grid=lambda m, quick: winner_points([4, 7] if quick else range(4, 12), m, quick=quick,
                                                  extra=_som_extra("KSOM", quick)),
              robot_notes=(("planar2r", "the study's planar KSOM selection (23×23 units) lies outside its stated "
                                        "16..121 grid, which torchik keeps, so the selected maps differ"),)),
)}

#: The study's model names, in its order.
MODEL_NAMES: tuple[str, ...] = tuple(REGISTRY)

# Study model -> (tuned grid, tuned variant rule; None keeps the study record's rule).
_TUNED_GRIDS = {"RBFN": (_tuned.rbfn_points, None), "LMN": (_tuned.lmn_points, None),
                "LWR": (_tuned.lwr_points, _tuned.set_local_fit), "LLM": (_tuned.llm_points, None),
                "CP": (_tuned.cp_points, None), "KSOM": (_tuned.ksom_points, _tuned.set_degree_winners)}


def _tuned_spec(base: ModelSpec) -> ModelSpec:
    # The tuned record keeps the class of the study's record (and its variant rule unless the tuned grid's
    # variants are others), and draws its seeds from a family of its own (RBFN and LMN share one, as in the
    # protocol), so no tuned cell reuses a protocol seed.
    grid, variant = _TUNED_GRIDS[base.name]
    return ModelSpec(name=base.name + _tuned.SUFFIX, cls=base.cls, grid=grid, variant=variant or base.variant,
                     seed_family=base.seed_family + _tuned.SUFFIX, runs=_tuned.TUNED_RUNS, base=base.name)


#: The tuned variants of the study's models (``"RBFN-tuned"``, ...), in the study's order: the same protocol on
#: extended grids (:mod:`torchik.study.tuned`), reported beside the study's models, never among them.
TUNED: dict[str, ModelSpec] = {spec.name: spec for spec in (_tuned_spec(REGISTRY[n]) for n in MODEL_NAMES)}

#: Study model name -> the name of its tuned record.
TUNED_OF: dict[str, str] = {spec.base: name for name, spec in TUNED.items()}


def get(name: str) -> ModelSpec:
    """The registry record of the model ``name``: a study model or a tuned variant.

    Raises:
        ValueError: For a name in neither :data:`REGISTRY` nor :data:`TUNED`.
    """
    spec = REGISTRY.get(name) or TUNED.get(name)
    if spec is None:
        raise ValueError(f"study registry: unknown model {name!r}; expected one of {list(MODEL_NAMES)} or "
                         f"{list(TUNED)}")
    return spec


def runs_of(name: str, runs: int) -> int:
    """The runs per grid column of the model ``name`` in a study of ``runs`` runs: ``runs``, or the record's
    own smaller number (a tuned grid's)."""
    spec = get(name)
    return runs if spec.runs is None else min(runs, spec.runs)


@dataclass(frozen=True)
class BaselineSpec:
    """A reference model fitted once beside the study's models, outside its protocol (no grid, no runs).

    Attributes:
        name: The key in ``results.json``'s ``baselines``.
        cls: The model class; ``fit(x, theta, val=(x_val, theta_val))`` must accept a validation pair.
        kwargs: Its hyper-parameters for a full study (the class defaults where empty).
        quick_kwargs: Its hyper-parameters for ``--quick`` smoke runs.
    """

    name: str
    cls: type
    kwargs: tuple[tuple[str, object], ...] = ()
    quick_kwargs: tuple[tuple[str, object], ...] = ()

    def settings(self, quick: bool) -> dict:
        """The hyper-parameters used (``quick`` or full)."""
        return dict(self.quick_kwargs if quick else self.kwargs)

    def build(self, quick: bool, seed: int):
        """A fresh, unfitted model."""
        return self.cls(**self.settings(quick), seed=seed)


#: The baselines ``torchik study`` reports beside the study's models (accuracy issue #11).
BASELINES: dict[str, BaselineSpec] = {spec.name: spec for spec in (
    BaselineSpec(name="GP", cls=GP, quick_kwargs=(("hyper_samples", 100), ("hyper_iter", 10))),
    # Full-batch L-BFGS, 1000 iterations: on run 0's split of the three robots (2026-12-18) test MS 3.9e-5 /
    # 1.1e-6 / 1.7e-6 rad² (planar2r / puma560 / hp6), against 4.2e-5 / 2.7e-6 / 3.0e-6 for the class default
    # (Adam, 6000 epochs), at about a fifth of its loss evaluations.
    BaselineSpec(name="MLP", cls=MLP, kwargs=(("optimizer", "lbfgs"), ("epochs", 1000), ("patience", 300)),
                 quick_kwargs=(("hidden", (32, 32)), ("epochs", 200))),
)}

#: The baseline the report's ratios divide by (the most accurate of the two in the accuracy issue's measurements).
RATIO_BASELINE = "MLP"
