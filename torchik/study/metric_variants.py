"""The local models with a per-dimension input metric (ARD weights), as selected on validation data by
``scripts/bench_local_vs_mlp.py``, fitted once on run 0's split beside the baselines.

The selection file (``torchik/study/tuned_ard.yaml``, also ``configs/tuned_ard.yaml``) holds, per robot and
model, the tuned settings, the weights ``scale`` (``null`` where the weighted model did not beat the tuned one on
validation: ``kept_tuned``), and whether the inputs are standardized. Each entry is the model
``InputMetric(<class>(**settings, seed=s), scale, standardize=standardize)``, or the tuned model itself on the raw
positions where it was kept and is not standardized. Like a baseline, a variant is outside the study's protocol:
no grid, no repeated runs; it is fitted on run 0's training split and scored on the fixed test set, so its test MS
compares directly with the six models' and the baselines'. The weights were chosen on validation splits of the
study's own data sets, so the file applies to the built-in robots it names and to no other data.
"""

from __future__ import annotations

import time
import warnings
from collections.abc import Callable
from pathlib import Path

import torch

from torchik import metrics
from torchik.study.backends import FIT_THREADS
from torchik.study.records import Splits

__all__ = ["SELECTION", "build_variant", "fit_metric_variants", "load_selection", "near_singular"]

SELECTION = Path(__file__).with_name("tuned_ard.yaml")
"""The shipped selection (``scripts/bench_local_vs_mlp.py``, on the study's validation splits)."""

#: The share of the test points, those nearest a singular configuration, that make the "near-singular" region.
NEAR_SINGULAR = 0.2
_KEYS = {"settings", "scale", "standardize", "kept_tuned"}


def load_selection(path: str | Path | None = None) -> dict[str, dict[str, dict]]:
    """The selection file ``path`` (default :data:`SELECTION`) as ``{robot: {model: entry}}``, checked.

    Raises:
        ValueError: The file is missing, is not YAML of that shape, names an unknown model, or an entry lacks
            one of ``settings``, ``scale``, ``standardize``, ``kept_tuned``, or has a ``scale`` that is not
            ``null`` or a list of positive numbers.
    """
    import yaml

    from torchik.study.registry import REGISTRY

    path = Path(SELECTION if path is None else path)
    try:
        data = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError) as exc:
        raise ValueError(f"ARD selection {path}: cannot read it ({' '.join(str(exc).split())})") from None
    if not isinstance(data, dict) or not data:
        raise ValueError(f"ARD selection {path}: expected a mapping robot -> model -> entry, got {type(data).__name__}")
    for robot, models in data.items():
        if not isinstance(models, dict):
            raise ValueError(f"ARD selection {path}: {robot!r} should map model names to entries")
        for name, entry in models.items():
            where = f"ARD selection {path}: {robot}/{name}"
            if name not in REGISTRY:
                raise ValueError(f"{where}: unknown model; expected one of {sorted(REGISTRY)}")
            if not isinstance(entry, dict) or set(entry) < _KEYS:
                raise ValueError(f"{where}: expected the keys {sorted(_KEYS)}, got "
                                 f"{sorted(entry) if isinstance(entry, dict) else type(entry).__name__}")
            scale = entry["scale"]
            if scale is not None and not (isinstance(scale, list) and scale and all(
                    isinstance(v, (int, float)) and not isinstance(v, bool) and v > 0 for v in scale)):
                raise ValueError(f"{where}: scale should be null or a list of positive numbers, got {scale!r}")
            if not isinstance(entry["settings"], dict):
                raise ValueError(f"{where}: settings should be a mapping, got {type(entry['settings']).__name__}")
    return data


def build_variant(name: str, entry: dict, seed: int):
    """The unfitted model of one selection entry (model ``name``), with ``seed``."""
    from torchik.models.metric import InputMetric
    from torchik.quantizers import SOMSchedule
    from torchik.study.registry import REGISTRY

    kwargs = dict(entry["settings"])
    if "schedule" in kwargs:
        kwargs["schedule"] = SOMSchedule(**kwargs["schedule"])
    if "grid" in kwargs:
        kwargs["grid"] = tuple(kwargs["grid"])
    model = REGISTRY[name].cls(**kwargs, seed=seed)
    if entry["scale"] is None and not entry["standardize"]:
        return model
    scale = None if entry["scale"] is None else tuple(float(v) for v in entry["scale"])
    return InputMetric(model, scale, standardize=bool(entry["standardize"]))


def near_singular(robot, theta: torch.Tensor, m: int) -> torch.Tensor:
    """Points ``theta [N, n]`` whose position Jacobian's square block ``[m, m]`` (the first ``m`` joints, ``m`` the
    task dimension) has its least singular value in the lowest :data:`NEAR_SINGULAR` quantile: where the inverse
    map's derivative is largest. A boolean mask ``[N]``."""
    sigma = torch.linalg.svdvals(robot.position_jacobian(theta)[:, :m, :m])[:, -1]
    return sigma <= torch.quantile(sigma, torch.tensor(NEAR_SINGULAR, dtype=sigma.dtype))


def fit_metric_variants(robot, robot_name: str, splits: Splits, models, *, seed: int, path: str | Path | None = None,
                        status: Callable[[str], None] | None = None) -> dict:
    """Fit the selection's variants of ``models`` for ``robot_name`` on run 0's split and score them.

    Returns:
        ``{"source": path, "variants": {model: {settings, scale, standardize, kept_tuned, test_ms,
        test_joint_mse, val_ms, fit_seconds, near_singular_share, warnings}}}``; ``variants`` is empty, with a ``note``,
        where the file has no entry for the robot.
    """
    say = status or (lambda line: None)
    selection = load_selection(path)
    source = "configs/tuned_ard.yaml (shipped)" if path is None else str(path)
    entries = selection.get(robot_name)
    if not entries:
        return {"source": source, "variants": {},
                "note": f"the selection has no entry for {robot_name} (it covers {', '.join(selection)})"}
    near = near_singular(robot, splits.test_theta, splits.test_x.shape[1])
    out = {}
    for name in models:
        if name not in entries:
            continue
        entry = entries[name]
        model = build_variant(name, entry, seed)
        say(f"ARD variant {name}: fitting on {splits.train_x[0].shape[0]} samples")
        threads = torch.get_num_threads()
        torch.set_num_threads(FIT_THREADS)
        start = time.perf_counter()
        # The selection's own fits warned the same (e.g. an RBFN with a centre per sample is rank deficient and
        # takes the minimum-norm solution): kept with the variant instead of printed.
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            try:
                model.fit(splits.train_x[0], splits.train_theta[0])
            finally:
                torch.set_num_threads(threads)
        seconds = time.perf_counter() - start
        with torch.no_grad():
            err = (model(splits.test_x) - splits.test_theta).pow(2)
            val = metrics.joint_mse(model(splits.val_x[0]), splits.val_theta[0])
        per_joint = err.mean(0)
        out[name] = {"settings": entry["settings"], "scale": entry["scale"], "standardize": entry["standardize"],
                     "kept_tuned": bool(entry["kept_tuned"]), "test_ms": float(metrics.selection_metric(per_joint)),
                     "test_joint_mse": [float(v) for v in per_joint], "val_ms": float(metrics.selection_metric(val)),
                     "fit_seconds": seconds, "near_singular_share": float(err[near].sum() / err.sum()),
                     "warnings": sorted({" ".join(str(w.message).split()) for w in caught})}
        say(f"ARD variant {name}: test MS {out[name]['test_ms']:.2e} rad² in {seconds:.1f} s")
    return {"source": source, "variants": out}
