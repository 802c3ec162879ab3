"""Benchmark: LWR on duplicate-heavy data, and LMN/LLM training error across input units.

LWR (default settings: σ from the data, cutoff 0, ``search="auto"``), fit time and the time to predict 2,000
queries, on three kinds of data of N samples in 3-D: ``distinct`` (N uniform random points, the peer every
ratio is taken against), ``10 repeated`` (10 random points, each repeated N/10 times) and ``identical`` (N
copies of one point); outputs are random, so duplicates carry different θ. The ratio column is the
duplicate-heavy time over the distinct time at the same N, in the same run.

Units: LMN (local and global fit), LLM (degree 1 and 2) on 2,000 PUMA 560 positions (joints 1-3 uniform in
their limits, wrist at zero), inputs multiplied by a unit k, outputs unchanged; the table gives the training
MSE at k divided by the training MSE at k = 1.

Usage:
    PYTHONPATH=. python scripts/bench_hardening.py [--sizes 20000 80000] [--out benchmarks/bench_hardening.json]

Absolute times depend on the machine's load; compare the ratios.
"""

from __future__ import annotations

import argparse
import json
import platform
import time
import warnings
from pathlib import Path

import torch

from torchik.models import LLM, LMN, LWR
from torchik.quantizers import SOMSchedule
from torchik.robots import load_robot

UNITS = (1e-8, 1e-6, 1e-4, 1e-2, 1.0, 1e2, 1e4, 1e6, 1e8, 1e10)


def lwr_case(kind: str, n: int, g: torch.Generator) -> dict:
    if kind == "distinct":
        x = torch.rand(n, 3, generator=g, dtype=torch.float64)
    elif kind == "10 repeated":
        x = torch.rand(10, 3, generator=g, dtype=torch.float64).repeat(n // 10, 1)
    else:
        x = torch.rand(1, 3, generator=g, dtype=torch.float64).expand(n, 3).clone()
    theta = torch.rand(n, 2, generator=g, dtype=torch.float64)
    t0 = time.perf_counter()
    model = LWR(bandwidth_factor=1.0).fit(x, theta)
    fit = time.perf_counter() - t0
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # identical points: every local fit is rank deficient, by construction
        t0 = time.perf_counter()
        model(x[:2000])
        predict = time.perf_counter() - t0
    return {"kind": kind, "n": n, "fit_s": fit, "predict_2000_s": predict}


def unit_rows() -> list[dict]:
    robot = load_robot("puma560")
    g = torch.Generator().manual_seed(0)
    lim = robot.joint_limits[:3]
    theta = lim[:, 0] + (lim[:, 1] - lim[:, 0]) * torch.rand(2000, 3, generator=g, dtype=torch.float64)
    x = robot.fk(torch.cat([theta, torch.zeros(2000, 3, dtype=torch.float64)], dim=1))
    makers = {
        "LMN local (Q=20)": lambda: LMN(20, seed=0, fitting="local"),
        "LMN global (Q=20)": lambda: LMN(20, seed=0, fitting="global"),
        "LLM 4x4": lambda: LLM((4, 4), schedule=SOMSchedule(epochs=5), seed=0),
        "LLM 3x3 degree 2": lambda: LLM((3, 3), degree=2, schedule=SOMSchedule(epochs=5), seed=0),
    }
    rows = []
    for name, make in makers.items():
        mse = {}
        for unit in UNITS:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                model = make().fit(x * unit, theta)
            mse[unit] = float((model(x * unit) - theta).square().mean())
        rows.append({"model": name, "ratio": {f"{u:g}": mse[u] / mse[1.0] for u in UNITS}})
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[20000, 80000])
    parser.add_argument("--identical", type=int, default=100000, help="N of the identical-points case")
    parser.add_argument("--out", type=Path, default=Path("benchmarks/bench_hardening.json"))
    args = parser.parse_args()
    torch.set_num_threads(1)
    g = torch.Generator().manual_seed(0)
    lwr = []
    for n in args.sizes:
        for kind in ("distinct", "10 repeated"):
            lwr.append(lwr_case(kind, n, g))
    lwr.append(lwr_case("distinct", args.identical, g))
    lwr.append(lwr_case("identical", args.identical, g))
    peer = {r["n"]: r for r in lwr if r["kind"] == "distinct"}
    print(f"{'LWR data':>12} {'N':>7} {'fit s':>8} {'predict s':>10} {'fit / distinct':>15}")
    for r in lwr:
        r["fit_ratio_to_distinct"] = r["fit_s"] / peer[r["n"]]["fit_s"]
        print(f"{r['kind']:>12} {r['n']:>7} {r['fit_s']:>8.3f} {r['predict_2000_s']:>10.3f} "
              f"{r['fit_ratio_to_distinct']:>15.2f}")
    units = unit_rows()
    print("\ntraining MSE at unit k / at k = 1")
    print(f"{'model':>20} " + " ".join(f"{u:>7g}" for u in UNITS))
    for row in units:
        print(f"{row['model']:>20} " + " ".join(f"{row['ratio'][f'{u:g}']:>7.4f}" for u in UNITS))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({"lwr": lwr, "units": units, "threads": 1, "torch": torch.__version__,
                                    "machine": platform.processor() or platform.machine(),
                                    "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())}, indent=1))
    print(f"\nwrote {args.out}")


if __name__ == "__main__":
    main()
