"""Benchmark: the six local models, tuned, with and without a per-dimension input metric (ARD weights), against
the MLP and GP baselines, on the study's data sets and split, in one run.

Per robot and model, two variants on the study's split (``make_splits``: re-splits of train + validation
around one fixed test set; all selection on validation splits, never on the test set):

* ``tuned``: the tuned variant's selected settings (benchmarks/README.md, "Baselines and tuned variants").
* ``tuned+ARD``: the same model wrapped in ``torchik.models.metric.InputMetric`` (standardized inputs times
  per-coordinate weights). On validation data only: the weights by coordinate search
  (``select_input_scale``, factors 1/2 and 2, at most two rounds, one for the SOM models), then the width (RBFN,
  LMN, LWR) and ridge (RBFN, LMN) re-picked from a small grid around the tuned value at those weights, all scored
  by the mean validation MS of runs 0 and 1, and the prototype count (RBFN and LMN centres: ½, 1 and 2 times the
  tuned count, at most the training size; LLM and KSOM: the SOM's side one node smaller, as tuned, one larger)
  re-picked with them; the tuned model itself is kept ("kept tuned") unless the weighted one's validation MS is
  at most 0.9 times its own (for the SOM models, whose seeds move the error more than that, on each of the two
  validation splits, not only on their mean), so the variant is the tuned model or one that clearly beat it on
  validation, and then also over the validation splits of all the runs (the fits of the table; a SOM model on
  each of them).

Both variants, the MLP (the study's baseline settings: full-batch L-BFGS) and the GP (ARD kernel, one GP per
joint) are then fitted on each of ``--runs`` re-splits and scored on the fixed test set: the table shows the
mean test MS over the runs (rad²), the ratio to the MLP's mean, and the median CPU time of one fit (s, torch
at one thread: process time, which a loaded machine inflates less than the wall time; both, and the
selection's own time, are in the JSON). Also the test error by region: the "near-singular"
test points are the fifth with the smallest singular value of the position Jacobian's square block (the first
m joints, m = task dimension), where the inverse map's derivative is largest; the table shows the share of each
model's squared error there, the JSON the MS inside and outside that region.

    PYTHONPATH=. python scripts/bench_local_vs_mlp.py [--robots planar2r,puma560,hp6] [--runs 3]
        [--json benchmarks/bench_local_vs_mlp.json] [--figures docs/guides/img] [--from-config configs/tuned_ard.yaml]

``--replot FILE.json`` only redraws the figures from a saved JSON. ``--from-config`` skips the selection and
uses the weights and settings of that file (the shipped file holds what this script selected).
"""

from __future__ import annotations

import argparse
import io
import itertools
import json
import statistics
import sys
import time
import warnings
from pathlib import Path

import torch
import yaml

from torchik import metrics
from torchik._io import write_bytes, write_json
from torchik.models import CP, GP, KSOM, LLM, LMN, LWR, MLP, RBFN
from torchik.models.metric import InputMetric, select_input_scale
from torchik.robots import load_robot
from torchik.study.config import StudyConfig
from torchik.study.metric_variants import build_variant, near_singular
from torchik.study.registry import BASELINES
from torchik.study.splits import make_dataset, make_splits

CLASSES = {"RBFN": RBFN, "LMN": LMN, "LWR": LWR, "LLM": LLM, "KSOM": KSOM, "CP": CP}

#: The tuned variants' selections (benchmarks/README.md, 2026-12-17), per robot. LWR's bandwidth is the factor on
#: each coordinate's standard deviation, given as ``bandwidth`` on the standardized inputs of ``InputMetric``.
TUNED = {
    "planar2r": {
        "RBFN": {"n_centers": 640, "normalized": False, "trend": 2, "width_factor": 2.0, "ridge": 1e-10},
        "LMN": {"n_centers": 200, "fitting": "global", "width_factor": 1.0},
        "LWR": {"bandwidth": 1 / 16, "degree": 2, "cutoff": 0.0},
        "LLM": {"grid": [8, 8], "degree": 2},
        "KSOM": {"grid": [25, 25], "k": 12, "degree": 2, "schedule": {"epochs": 50, "mode": "batch", "sigma_f": 0.2}},
        "CP": {"grid": [28, 28], "schedule": {"epochs": 100}},
    },
    "puma560": {
        "RBFN": {"n_centers": 640, "normalized": False, "trend": 4, "width_factor": 8.0, "ridge": 1e-10},
        "LMN": {"n_centers": 100, "fitting": "global", "width_factor": 3.0},
        "LWR": {"bandwidth": 1 / 4, "degree": 2, "cutoff": 1e-4},
        "LLM": {"grid": [4, 4], "degree": 2},
        "KSOM": {"grid": [25, 25], "k": 20, "degree": 2, "schedule": {"epochs": 50, "mode": "batch", "sigma_f": 0.2}},
        "CP": {"grid": [20, 20], "schedule": {"epochs": 50}},
    },
    "hp6": {
        "RBFN": {"n_centers": 640, "normalized": False, "trend": 4, "width_factor": 4.0, "ridge": 1e-12},
        "LMN": {"n_centers": 200, "fitting": "global", "width_factor": 4.0},
        "LWR": {"bandwidth": 1 / 4, "degree": 2, "cutoff": 1e-4},
        "LLM": {"grid": [5, 5], "degree": 2},
        "KSOM": {"grid": [25, 25], "k": 20, "degree": 2, "schedule": {"epochs": 50, "mode": "batch", "sigma_f": 0.2}},
        "CP": {"grid": [24, 24], "schedule": {"epochs": 50}},
    },
}

#: The settings re-picked on validation after the weights, as (name, factors on the tuned value).
REPICK = {"RBFN": (("width_factor", (0.5, 1.0, 2.0)), ("ridge", (0.01, 1.0, 100.0)), ("n_centers", (0.5, 1.0, 2.0))),
          "LMN": (("width_factor", (0.5, 1.0, 2.0)), ("ridge", None), ("n_centers", (0.5, 1.0, 2.0))),
          "LWR": (("bandwidth", (0.5, 0.75, 1.0, 1.5)),),
          "LLM": (("grid", (-1, 0, 1)),),
          "KSOM": (("grid", (-1, 0, 1)),)}
LMN_RIDGES = (0.0, 1e-12, 1e-9)
#: The weighted variant replaces the tuned model only where its mean validation MS is at most this share of the
#: tuned model's: smaller gains are within the split-to-split spread and did not carry over to the test set.
ACCEPT = 0.9
#: Re-splits whose validation sets the selection scores on (the mean of their validation MS).
SELECT_RUNS = 2
#: Models trained by a SOM, whose fits cost seconds: one round of the weight search.
SOM_MODELS = ("LLM", "KSOM", "CP")
def build(name: str, settings: dict, seed: int):
    """The tuned model ``name`` with ``settings`` (as in :data:`TUNED`) and ``seed``, on the raw positions."""
    return build_variant(name, {"settings": settings, "scale": None, "standardize": False}, seed)


def test_ms(model, x, theta) -> tuple[float, torch.Tensor]:
    with torch.no_grad():
        err = (model(x) - theta).pow(2)
    return float(metrics.selection_metric(err.mean(0))), err


def val_ms(make, splits, runs) -> list[float]:
    """Validation MS on each of the first ``runs`` re-splits of a model ``make(run)`` (inf where it cannot be
    fitted)."""
    out = []
    for r in range(runs):
        try:
            model = make(r).fit(splits.train_x[r], splits.train_theta[r])
            out.append(test_ms(model, splits.val_x[r], splits.val_theta[r])[0])
        except ValueError:
            out.append(float("inf"))
    return out


def repick_values(key: str, factors, settings: dict, name: str, n_train: int) -> tuple:
    """The values of setting ``key`` re-picked around the tuned one: LMN's ridges; a SOM grid's side moved by
    ``factors`` nodes; centre counts times ``factors``, at most ``n_train``; else the tuned value times
    ``factors``."""
    if (key, name) == ("ridge", "LMN"):
        return LMN_RIDGES
    value = settings.get(key, 0.0)
    if key == "grid":
        return tuple(list(side) for side in dict.fromkeys(tuple(max(2, g + f) for g in value) for f in factors))
    if key == "n_centers":
        return tuple(dict.fromkeys(min(n_train, max(2, round(value * f))) for f in factors))
    return tuple(value * f for f in factors)


def select(name: str, settings: dict, splits) -> dict:
    """On the validation splits of runs 0..SELECT_RUNS-1 only: the weights, then the re-picked settings at those
    weights; the tuned model itself is kept where it validates better. Returns the choice."""
    runs = SELECT_RUNS
    start = time.perf_counter()
    # select_input_scale builds one model per split, in split order: split r gets seed r, as in evaluate().
    seeds = itertools.cycle(range(runs))
    sel = select_input_scale(lambda: build(name, settings, next(seeds)), splits.train_x[:runs],
                             splits.train_theta[:runs],
                             splits.val_x[:runs], splits.val_theta[:runs], factors=(0.5, 2.0),
                             rounds=1 if name in SOM_MODELS else 2)
    n_train = min(int(x.shape[0]) for x in splits.train_x[:runs])
    best = (sel.val_ms, dict(settings), None)
    fits = len(sel.trials) * runs
    combos = [{}]
    for key, factors in REPICK.get(name, ()):
        combos = [{**c, key: v} for c in combos for v in repick_values(key, factors, settings, name, n_train)]
    for combo in combos:
        trial = {**settings, **combo}
        if combo and trial != settings:
            per_run = val_ms(lambda r: InputMetric(build(name, trial, r), sel.scale), splits, runs)
            fits += runs
            if statistics.fmean(per_run) < best[0]:
                best = (statistics.fmean(per_run), trial, per_run)
    if best[2] is None:  # the searched weights at the tuned settings: their per-split scores
        best = (best[0], best[1], val_ms(lambda r: InputMetric(build(name, settings, r), sel.scale), splits, runs))
        fits += runs
    # LWR's tuned model is the unit-weight wrapper (its bandwidth reads in standardized units); the others' is the
    # model on the raw positions.
    tuned_runs = val_ms(lambda r: InputMetric(build(name, settings, r)) if name == "LWR" else build(name, settings, r),
                        splits, runs)
    tuned_val = statistics.fmean(tuned_runs)
    keep = best[0] > ACCEPT * tuned_val
    if name in SOM_MODELS and not keep:  # a SOM's seed spread can fake a mean gain: it must win on every split
        keep = not all(a < b for a, b in zip(best[2], tuned_runs))
    return {"scale": None if keep else list(sel.scale), "standardize": name == "LWR" or not keep,
            "settings": dict(settings) if keep else best[1], "val_ms": min(best[0], tuned_val),
            "ard_val_ms": best[0], "tuned_val_ms": tuned_val, "ard_val_runs": best[2], "tuned_val_runs": tuned_runs,
            "kept_tuned": keep, "searched_scale": list(sel.scale),
            "fits": fits + runs, "select_seconds": time.perf_counter() - start, "select_runs": runs}


def evaluate(make, splits, runs: int, near: torch.Tensor, val: bool = False) -> dict:
    """Fit ``make(run)`` on each run's split; test MS per run, fit seconds, per-joint MSE, and the MS in and
    the error share of the near-singular test points ``near [N_test]``."""
    out = {"test_ms": [], "val_ms": [], "fit_seconds": [], "fit_cpu_seconds": [], "joint_mse": [],
           "near_singular_share": [],
           "near_singular_ms": [], "other_ms": []}
    for r in range(runs):
        model = make(r)
        begin, cpu = time.perf_counter(), time.process_time()
        if val:
            model.fit(splits.train_x[r], splits.train_theta[r], val=(splits.val_x[r], splits.val_theta[r]))
        else:
            model.fit(splits.train_x[r], splits.train_theta[r])
        out["fit_cpu_seconds"].append(time.process_time() - cpu)
        out["fit_seconds"].append(time.perf_counter() - begin)
        out["val_ms"].append(test_ms(model, splits.val_x[r], splits.val_theta[r])[0])
        ms, err = test_ms(model, splits.test_x, splits.test_theta)
        out["test_ms"].append(ms)
        out["joint_mse"].append(err.mean(0).tolist())
        out["near_singular_share"].append(float(err[near].sum() / err.sum()))
        out["near_singular_ms"].append(float(err[near].mean()))
        out["other_ms"].append(float(err[~near].mean()))
    out["mean_test_ms"] = statistics.fmean(out["test_ms"])
    out["mean_val_ms"] = statistics.fmean(out["val_ms"])
    out["median_fit_seconds"] = statistics.median(out["fit_seconds"])
    out["median_fit_cpu_seconds"] = statistics.median(out["fit_cpu_seconds"])
    out["near_singular_points"] = int(near.sum())
    return out


def plot(robot: str, rows: dict, path: Path) -> None:
    """Test MS against the fit time of one fit, one point per model and baseline, and the 3 × MLP line."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.6))
    for name, row in rows.items():
        base = name.removesuffix("+ARD")
        if name != base and rows.get(base) == row:
            continue  # the selection kept the tuned model: one point
        label = f"{name} (ARD kept tuned)" if name == base and rows.get(name + "+ARD") == row else name
        marker = "o" if name in ("MLP", "GP") else ("s" if name != base else "^")
        ax.scatter(row["median_fit_cpu_seconds"], row["mean_test_ms"], marker=marker, s=36)
        ax.annotate(label, (row["median_fit_cpu_seconds"], row["mean_test_ms"]), fontsize=7, xytext=(3, 3),
                    textcoords="offset points")
    mlp = rows["MLP"]["mean_test_ms"]
    ax.axhline(3 * mlp, color="grey", ls="--", lw=0.8)
    ax.text(0.01, 3 * mlp, "3 × MLP", transform=ax.get_yaxis_transform(), fontsize=7, color="grey", va="bottom")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("CPU time of one fit (s, one thread, median of the runs)")
    ax.set_ylabel("test MS (rad², mean over the runs)")
    ax.set_title(f"{robot}: test MS against fit time (scripts/bench_local_vs_mlp.py)", fontsize=9)
    ax.grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    write_bytes(path, buf.getvalue())


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--robots", default="planar2r,puma560,hp6")
    parser.add_argument("--models", default=",".join(CLASSES))
    parser.add_argument("--runs", type=int, default=3)
    parser.add_argument("--json", default="benchmarks/bench_local_vs_mlp.json")
    parser.add_argument("--figures", default="docs/guides/img")
    parser.add_argument("--from-config", default=None)
    parser.add_argument("--replot", default=None, help="redraw the figures from this JSON and exit")
    args = parser.parse_args(argv)
    if args.replot:
        saved = json.loads(Path(args.replot).read_text())
        for robot, entry in saved["robots"].items():
            plot(robot, entry["rows"], Path(args.figures) / f"local_vs_mlp_{robot}.png")
        return 0
    torch.set_num_threads(1)
    warnings.simplefilter("ignore")  # rank-deficiency notes of wide units; the errors are what is measured
    shipped = yaml.safe_load(Path(args.from_config).read_text()) if args.from_config else None
    record = {"runs": args.runs, "command": " ".join(["scripts/bench_local_vs_mlp.py", *(argv or sys.argv[1:])]),
              "torch": torch.__version__, "robots": {}}
    print("| robot | model | tuned test MS | tuned+ARD test MS | ARD / tuned | tuned+ARD / MLP | ARD weights | "
          "fit CPU s tuned, ARD | near-singular share | / MLP off the near-singular fifth |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for robot in args.robots.split(","):
        cfg = StudyConfig(robot=robot)
        arm = load_robot(robot)
        dataset, fingerprint = make_dataset(arm, cfg)
        splits = make_splits(dataset, args.runs, cfg.seed, fingerprint)
        near = near_singular(arm, splits.test_theta, splits.test_x.shape[1])
        rows, choices = {}, {}
        mlp_settings = BASELINES["MLP"].settings(quick=False)
        rows["MLP"] = evaluate(lambda r: MLP(**mlp_settings, seed=r), splits, args.runs, near, val=True)
        rows["GP"] = evaluate(lambda r: GP(seed=r), splits, args.runs, near, val=True)
        mlp = rows["MLP"]["mean_test_ms"]
        for name in args.models.split(","):
            settings = TUNED[robot][name]
            # LWR's tuned bandwidth is in standardized units: its "tuned" row is the unit-weight wrapper.
            rows[name] = evaluate((lambda r: InputMetric(build(name, settings, r))) if name == "LWR"
                                  else (lambda r: build(name, settings, r)), splits, args.runs, near)
            choice = shipped[robot][name] if shipped else select(name, settings, splits)
            choices[name] = choice
            if choice["kept_tuned"]:
                rows[name + "+ARD"] = rows[name]  # the same model: not refitted
            else:
                scale = tuple(choice["scale"])
                candidate = evaluate(lambda r: InputMetric(build(name, choice["settings"], r), scale,
                                                           standardize=choice["standardize"]), splits, args.runs, near)
                worse = (candidate["mean_val_ms"] >= rows[name]["mean_val_ms"] or name in SOM_MODELS and any(
                    a >= b for a, b in zip(candidate["val_ms"], rows[name]["val_ms"])))
                if shipped is None and worse:
                    # Second check, still on validation only: over all the runs' validation splits the weighted
                    # model must beat the tuned one too, a SOM model on each of them (a SOM's seed-to-seed spread
                    # can fake a gain on two).
                    choice.update(kept_tuned=True, scale=None, standardize=name == "LWR", settings=dict(settings),
                                  rejected_candidate=candidate)
                    rows[name + "+ARD"] = rows[name]
                else:
                    rows[name + "+ARD"] = candidate
            a, b = rows[name], rows[name + "+ARD"]
            weights = "kept tuned" if choice["kept_tuned"] else ", ".join(f"{w:g}" for w in choice["scale"])
            print(f"| {robot} | {name} | {a['mean_test_ms']:.2e} | {b['mean_test_ms']:.2e} | "
                  f"{b['mean_test_ms'] / a['mean_test_ms']:.2f} | {b['mean_test_ms'] / mlp:.1f}× | {weights} | "
                  f"{a['median_fit_cpu_seconds']:.2f}, {b['median_fit_cpu_seconds']:.2f} | "
                  f"{statistics.fmean(b['near_singular_share']):.0%} | "
                  f"{statistics.fmean(b['other_ms']) / statistics.fmean(rows['MLP']['other_ms']):.1f}× |", flush=True)
        for name in ("MLP", "GP"):
            row = rows[name]
            print(f"| {robot} | {name} | {row['mean_test_ms']:.2e} | | | {row['mean_test_ms'] / mlp:.1f}× | | "
                  f"{row['median_fit_cpu_seconds']:.2f} | {statistics.fmean(row['near_singular_share']):.0%} | "
                  f"{statistics.fmean(row['other_ms']) / statistics.fmean(rows['MLP']['other_ms']):.1f}× |",
                  flush=True)
        local = {k: v["mean_test_ms"] for k, v in rows.items() if k.split("+")[0] in CLASSES}
        best_name = min(local, key=local.get)
        record["robots"][robot] = {"rows": rows, "selection": choices, "best_local": best_name,
                                   "best_local_over_mlp": local[best_name] / mlp}
        print(f"| {robot} | best local: {best_name} | | | | {local[best_name] / mlp:.2f}× | | | | |", flush=True)
        if args.figures:
            plot(robot, rows, Path(args.figures) / f"local_vs_mlp_{robot}.png")
    if args.json:
        write_json(args.json, record, indent=1)
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
