"""Benchmark: how fit time, predict time per query and peak memory of every model and quantizer grow with N.

Data: UR5 joint-space samples (``_bench_data.ur5_data``: one IK branch, wrist held fixed, as in the README's "Any
URDF" example), N = 1e3 .. 1e6 training samples and 10,000 queries. Each (model, N) cell runs in a fresh subprocess
after a warm-up fit on 2,000 samples (which compiles the SOM loop); the memory reported is the peak resident memory
of the timed fit and prediction minus the resident memory before it (Linux ``VmHWM``, reset through
``/proc/self/clear_refs``), so it is what the model needs above the data. The growth exponent of each curve
is the least-squares slope of log(cost) against log(N) over the measured sizes, and the slope between the two
largest sizes ("last", where fixed overheads no longer hide the growth); the table compares them with the
algorithm's order and flags a curve whose last slope exceeds the order + 0.25.

Fixed work per fit, so that the curves show the cost per step: K-means runs ``--kmeans-iter`` iterations
(``tol=0``), the SOMs ``--som-epochs`` epochs. A cell whose fit would take more than about two minutes at
1e6 is skipped there (``--skip``) and reported as such.

Also, in the same run: K-means with Q=1000 on 200,000 samples against scikit-learn's ``KMeans`` (Lloyd and
Elkan, one initialization, the same initial centres, the same number of iterations), as a ratio: the target
case of ``scripts/bench_kmeans.py``, which runs it.

Usage:
    PYTHONPATH=. python scripts/bench_scale.py [--sizes 1000 10000 100000 1000000] [--out results/bench_scale.json]

Absolute times depend on the machine's load (other processes share its cores); the ratios and exponents are
what to compare.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import torch
from _bench_data import ur5_data

# name -> (constructor source, order of the fit in N, order of a query in N).
MODELS = {
    "RBFN": ("RBFN(50, max_iter=ITER, tol=0.0, seed=0)", 1, 0),
    "LMN": ("LMN(50, fitting=\"local\", max_iter=ITER, tol=0.0, seed=0)", 1, 0),  # the study's fit, as measured
    "LLM": ("LLM((8, 8), schedule=SOMSchedule(epochs=EPOCHS), seed=0)", 1, 0),
    "KSOM": ("KSOM((8, 8), k=8, schedule=SOMSchedule(epochs=EPOCHS), seed=0)", 1, 0),
    "CP": ("CP((8, 8), schedule=SOMSchedule(epochs=EPOCHS), seed=0)", 1, 0),
    # LWR's bandwidth shrinks with N as a user would set it (see LWR_BANDWIDTH below); its neighbourhoods then
    # hold ~N·σ³ ∝ N^(4/7) samples, which is the order of a query once the k-d tree path takes over (N ≥ 2**14;
    # below that the dense path costs ∝ N per query). The fit stores the samples and builds k-d trees.
    "LWR": ("LWR(bandwidth_factor=LWR_FACTOR, cutoff=LWR_CUTOFF)", 1, 4 / 7),
    "KMeans": ("KMeans(50, max_iter=ITER, tol=0.0, seed=0)", 1, 0),
    "SOM": ("SOM((8, 8), schedule=SOMSchedule(epochs=EPOCHS), seed=0)", 1, 0),
}
QUANTIZERS = ("KMeans", "SOM")

# LWR at N samples: σ = LWR_FACTOR(N) × the per-input std and w_cut = LWR_CUTOFF. The tuned LWR grid (issue #11,
# notes in the README's "The models") selects factors 1/16 .. 1/4 at the study's ~700–1200 samples; the
# asymptotically MSE-optimal bandwidth of a local linear fit shrinks as N^(−1/(m+4)) (m = 3 inputs here), so
# the factor is 0.25 at N = 1000 and 0.25 × 1000^(−1/7) ≈ 0.093 at N = 1e6. The cutoff 1e-4 changed the tuned
# models' validation MS by under 3 % against 0, and bounds each query's neighbourhood to the radius
# √(−2 ln 1e-4) ≈ 4.3 σ (with cutoff 0 it is ≈ 9.1 σ, ten times the samples).
LWR_CUTOFF = 1e-4


def lwr_factor(n: int) -> float:
    """The bandwidth factor LWR is benchmarked with at N = n training samples (see LWR_CUTOFF)."""
    return 0.25 * (n / 1000) ** (-1 / 7)


def _status_bytes(field: str) -> int:
    with open("/proc/self/status") as f:
        line = next(line for line in f if line.startswith(field + ":"))
    return int(line.split()[1]) * 1024


def _reset_peak() -> None:
    # Linux: writing 5 to clear_refs resets the peak resident set size (VmHWM) to the current one.
    with open("/proc/self/clear_refs", "w") as f:
        f.write("5")


def run_cell(name: str, data_path: str, queries_path: str, iters: int, epochs: int) -> dict:
    """Fit one model on the saved data, time a 10,000-query prediction, report peak memory (in this process)."""
    from torchik.models import CP, KSOM, LLM, LMN, LWR, RBFN  # noqa: F401 - named by the MODELS sources
    from torchik.quantizers import SOM, KMeans, SOMSchedule  # noqa: F401

    x, theta = torch.load(data_path)
    q = torch.load(queries_path)
    source = MODELS[name][0].replace("ITER", str(iters)).replace("EPOCHS", str(epochs))
    source = source.replace("LWR_FACTOR", repr(lwr_factor(x.shape[0]))).replace("LWR_CUTOFF", repr(LWR_CUTOFF))
    # A warm-up on a slice compiles the SOM loop and fills the allocator's caches, so neither is timed.
    warm = eval(source)  # noqa: S307
    warm.fit(x[:2000]) if name in QUANTIZERS else warm.fit(x[:2000], theta[:2000])
    del warm
    # Large K-means runs (N·Q above 2**22 scores) take the compiled assignment when numba is installed: load it
    # (from numba's on-disk cache) before the timed fit too.
    big = (1 << 22) // 50 + 1000
    if x.shape[0] >= big and name in ("KMeans", "RBFN", "LMN"):
        KMeans(50, max_iter=1, tol=0.0, seed=0).fit(x[:big])
    _reset_peak()
    base = _status_bytes("VmRSS")
    model = eval(source)  # noqa: S307
    t0 = time.perf_counter()
    model.fit(x) if name in QUANTIZERS else model.fit(x, theta)
    fit_s = time.perf_counter() - t0
    predict = model.winner if name in QUANTIZERS else model
    # Best of up to three predictions (one when a prediction takes over 5 s): the machine is shared.
    times = []
    while len(times) < 3 and sum(times) < 5.0:
        t0 = time.perf_counter()
        predict(q)
        times.append(time.perf_counter() - t0)
    peak = _status_bytes("VmHWM")
    return {"fit_s": fit_s, "query_s": min(times) / q.shape[0], "peak_above_data_mb": max(0, peak - base) / 2**20}


def slope(ns: list[int], values: list[float]) -> float | None:
    pts = [(math.log(n), math.log(v)) for n, v in zip(ns, values) if v and v > 0]
    if len(pts) < 2:
        return None
    mx = sum(p[0] for p in pts) / len(pts)
    my = sum(p[1] for p in pts) / len(pts)
    return sum((a - mx) * (b - my) for a, b in pts) / sum((a - mx) ** 2 for a, _ in pts)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[1000, 10_000, 100_000, 1_000_000])
    parser.add_argument("--models", nargs="+", default=list(MODELS))
    parser.add_argument("--queries", type=int, default=10_000)
    parser.add_argument("--kmeans-iter", type=int, default=10)
    parser.add_argument("--som-epochs", type=int, default=1)
    parser.add_argument("--skip", nargs="*", default=[], help="MODEL:N cells not run (too slow), e.g. KSOM:1000000")
    parser.add_argument("--no-sklearn", action="store_true", help="skip the K-means comparison with scikit-learn")
    parser.add_argument("--out", default="results/bench_scale.json")
    parser.add_argument("--cell", nargs=5, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.cell:
        name, data_path, queries_path, iters, epochs = args.cell
        print(json.dumps(run_cell(name, data_path, queries_path, int(iters), int(epochs))))
        return 0

    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    rows: dict[str, dict[int, dict]] = {m: {} for m in args.models}
    with tempfile.TemporaryDirectory() as tmp:
        q = ur5_data(args.queries, seed=2)[0]
        queries_path = os.path.join(tmp, "queries.pt")
        torch.save(q, queries_path)
        for n in args.sizes:
            t0 = time.perf_counter()
            x, theta = ur5_data(n, seed=0)
            print(f"N={n}: data in {time.perf_counter() - t0:.1f} s", flush=True)
            data_path = os.path.join(tmp, f"data_{n}.pt")
            torch.save((x, theta), data_path)
            for name in args.models:
                if f"{name}:{n}" in args.skip:
                    rows[name][n] = {"skipped": True}
                    print(f"  {name:<7} skipped", flush=True)
                    continue
                cmd = [sys.executable, __file__, "--cell", name, data_path, queries_path, str(args.kmeans_iter),
                       str(args.som_epochs)]
                res = subprocess.run(cmd, capture_output=True, text=True, env={**os.environ, "PYTHONWARNINGS": "ignore"})
                if res.returncode != 0:
                    rows[name][n] = {"error": res.stderr.strip().splitlines()[-1:]}
                    print(f"  {name:<7} failed: {rows[name][n]['error']}", flush=True)
                    continue
                rows[name][n] = json.loads(res.stdout.strip().splitlines()[-1])
                r = rows[name][n]
                print(f"  {name:<7} fit {r['fit_s']:8.2f} s  query {r['query_s'] * 1e6:9.2f} us  "
                      f"peak +{r['peak_above_data_mb']:8.0f} MB", flush=True)

    summary = {}
    print(f"\n{'model':<8} {'fit exp':>8} {'last':>6} {'order':>6} {'query exp':>10} {'last':>6} {'order':>6} "
          f"{'memory exp':>11}  flag")
    for name in args.models:
        done = [n for n in args.sizes if "fit_s" in rows[name].get(n, {})]
        fit_e = slope(done, [rows[name][n]["fit_s"] for n in done])
        query_e = slope(done, [rows[name][n]["query_s"] for n in done])
        mem_e = slope(done, [rows[name][n]["peak_above_data_mb"] for n in done])
        # Between the two largest sizes fixed overheads no longer hide the growth: the flag uses that slope.
        last = done[-2:]
        fit_last = slope(last, [rows[name][n]["fit_s"] for n in last])
        query_last = slope(last, [rows[name][n]["query_s"] for n in last])
        _, fit_order, query_order = MODELS[name]
        flag = [w for w, e, o in (("fit", fit_last, fit_order), ("query", query_last, query_order))
                if e is not None and e > o + 0.25]
        summary[name] = {"fit_exponent": fit_e, "fit_exponent_last": fit_last, "fit_order": fit_order,
                         "query_exponent": query_e, "query_exponent_last": query_last, "query_order": query_order,
                         "memory_exponent": mem_e, "faster_than_order": flag}
        fmt = lambda v: f"{v:.2f}" if v is not None else "-"  # noqa: E731
        print(f"{name:<8} {fmt(fit_e):>8} {fmt(fit_last):>6} {fit_order:>6.3g} {fmt(query_e):>10} {fmt(query_last):>6} "
              f"{query_order:>6.3g} {fmt(mem_e):>11}  {', '.join(flag)}")

    sk = None
    if not args.no_sklearn:
        # The side-by-side comparison of scripts/bench_kmeans.py, on its target case only.
        from bench_kmeans import compare

        print()
        sk = compare(["ur5-200k-q1000"])["ur5-200k-q1000"]

    record = {"sizes": args.sizes, "queries": args.queries, "kmeans_iter": args.kmeans_iter,
              "som_epochs": args.som_epochs, "threads": torch.get_num_threads(), "cells": rows, "summary": summary,
              "lwr": {"cutoff": LWR_CUTOFF, "bandwidth_factor": {str(n): lwr_factor(n) for n in args.sizes},
                      "rule": "0.25 * (N / 1000) ** (-1 / 7) times the per-input std"},
              "kmeans_vs_sklearn": sk, "command": " ".join(sys.argv)}
    out.write_text(json.dumps(record, indent=1, default=str))
    _plot(rows, args.models, out.with_suffix(".png"))
    print(f"\nwrote {out} and {out.with_suffix('.png')}")
    return 0


def _plot(rows: dict, models: list[str], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(15, 4.5))
    for name in models:
        ns = sorted(n for n, r in rows[name].items() if "fit_s" in r)
        for ax, key, scale in zip(axes, ("fit_s", "query_s", "peak_above_data_mb"), (1.0, 1e6, 1.0)):
            ax.plot(ns, [rows[name][n][key] * scale for n in ns], marker="o", label=name)
    for ax, title in zip(axes, ("fit time (s)", "predict time per query (us)", "peak memory above data (MB)")):
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("training samples N")
        ax.set_title(title)
        ax.grid(True, which="both", alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.suptitle("torchik cost curves on UR5 joint-space data (scripts/bench_scale.py)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)


if __name__ == "__main__":
    sys.exit(main())
