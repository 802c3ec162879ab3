"""Benchmark: the constructor defaults against the study's settings, on the study's three data sets.

For each robot (planar2r, puma560, hp6) the study's data set and its splits ``split(data, seed=0, run=r)`` for
runs r = 0..RUNS-1 (the study's fixed test set; training and validation re-split per run), the test MS (mean
over joints of the per-joint test MSE, rad²) averaged over the runs, of:

* LMN with ``fitting="local"`` (the study's) and ``"global"`` at several Q, the width rule and no ridge;
* RBFN at several Q with ``width_factor`` 1 (the study's γ = dmax/√(2Q)) and wider, no ridge;
* LWR (``degree=1``, ``cutoff=0``) with ``bandwidth_factor`` 1 (the study's σ_j = std of input j) and narrower;
* the candidates for LMN and RBFN with small ridges, and how many fits warned (a rank-deficient solve).

A default is changed only where its value is better than the study's on every robot and every Q measured.
Prints a markdown table, writes JSON.

    python scripts/bench_defaults.py [--runs 3] [--json benchmarks/bench_defaults.json]
"""

from __future__ import annotations

import argparse
import json
import time
import warnings

import torch

from torchik.data import make_dataset, split
from torchik.metrics import joint_mse, selection_metric
from torchik.models import LMN, LWR, RBFN
from torchik.robots import load_robot

ROBOTS = ("planar2r", "puma560", "hp6")
LMN_Q = (10, 25, 50, 100)
RBFN_Q = (25, 50, 100)
RBFN_WIDTHS = (1.0, 1.5, 2.0, 3.0, 4.0)
LWR_FACTORS = (1.0, 0.5, 0.25, 0.125, 0.1)
RIDGES = (1e-12, 1e-10, 1e-8)


def _candidates():
    for q in LMN_Q:
        for fitting in ("local", "global"):
            yield f"LMN(Q={q}, fitting={fitting})", lambda seed, q=q, f=fitting: LMN(
                q, width_factor=1.0, ridge=0.0, fitting=f, seed=seed)
        for r in RIDGES:
            yield f"LMN(Q={q}, fitting=global, ridge={r:g})", lambda seed, q=q, r=r: LMN(
                q, width_factor=1.0, ridge=r, fitting="global", seed=seed)
    for q in RBFN_Q:
        for w in RBFN_WIDTHS:
            yield f"RBFN(Q={q}, width_factor={w:g})", lambda seed, q=q, w=w: RBFN(
                q, width_factor=w, ridge=0.0, seed=seed)
        for r in RIDGES:
            yield f"RBFN(Q={q}, width_factor=2, ridge={r:g})", lambda seed, q=q, r=r: RBFN(
                q, width_factor=2.0, ridge=r, seed=seed)
    for f in LWR_FACTORS:
        yield f"LWR(bandwidth_factor={f:g})", lambda seed, f=f: LWR(bandwidth_factor=f, degree=1, cutoff=0.0)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=3)
    parser.add_argument("--json", default=None)
    args = parser.parse_args()
    torch.set_default_dtype(torch.float64)
    start = time.perf_counter()
    results: dict[str, dict[str, float]] = {}
    fits_warned: dict[str, int] = {}  # fits (of runs x robots) that warned, e.g. of a rank-deficient solve
    for name in ROBOTS:
        data = make_dataset(load_robot(name))
        splits = [split(data, seed=0, run=r) for r in range(args.runs)]
        row = {}
        for label, build in _candidates():
            ms, warned = [], 0
            for r, (train, _, test) in enumerate(splits):
                with warnings.catch_warnings(record=True) as caught:
                    warnings.simplefilter("always")
                    model = build(r).fit(train.x, train.theta)
                    with torch.no_grad():
                        ms.append(float(selection_metric(joint_mse(model(test.x), test.theta))))
                warned += bool(caught)
            row[label] = sum(ms) / len(ms)
            fits_warned[label] = fits_warned.get(label, 0) + warned
        results[name] = row
    print("| setting | " + " | ".join(ROBOTS) + " | fits that warned |")
    print("|---|" + "---|" * (len(ROBOTS) + 1))
    for label in results[ROBOTS[0]]:
        print(f"| `{label}` | " + " | ".join(f"{results[r][label]:.3g}" for r in ROBOTS)
              + f" | {fits_warned[label]} of {args.runs * len(ROBOTS)} |")
    out = {"torch": torch.__version__, "runs": args.runs, "seed": 0, "wall_s": time.perf_counter() - start,
           "test_ms": results, "fits_warned": fits_warned}
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(out, fh, indent=2)


if __name__ == "__main__":
    main()
