"""Benchmark: online SOM updates per second, torchik.quantizers.SOM against MiniSom, measured in one run.

Same grid, same data size and the same number of online updates (epochs x N per map); torchik also trains
R independent maps at once (one sample per map per update, as the study's repeated runs are trained), and
its updates per second count all R maps. MiniSom keeps its own ``asymptotic_decay`` of eta and sigma (the study's
exponential decay is not among its options); an update costs the same either way. A warm-up round first, then
every configuration runs once per round and keeps its best time. Prints the ratios; nothing is asserted.
``scripts/bench_models.py`` measures the same at the study's data sets.

    python scripts/bench_som.py [--grid 10 10] [--n 1200] [--epochs 2] [--dims 4 5 9] [--maps 1 10]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch
from minisom import MiniSom

from torchik.quantizers import SOM, SOMSchedule


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--grid", type=int, nargs=2, default=(10, 10))
    parser.add_argument("--n", type=int, default=1200)
    parser.add_argument("--epochs", type=int, default=2)
    parser.add_argument("--dims", type=int, nargs="+", default=(4, 5, 9))
    parser.add_argument("--maps", type=int, nargs="+", default=(1, 10))
    parser.add_argument("--repeats", type=int, default=10)
    args = parser.parse_args()
    p1, p2 = args.grid
    updates = args.epochs * args.n
    print(f"grid {p1}x{p2}, N={args.n}, {args.epochs} epochs = {updates} online updates per map, "
          f"torch {torch.__version__}, {torch.get_num_threads()} threads")
    SOM((p1, p2), schedule=SOMSchedule(epochs=1), seed=0).fit(torch.rand(args.n, 2, dtype=torch.float64))  # compile the loop once
    # Every configuration runs once per round and keeps its best time: on a shared machine, the rounds
    # spread each one's samples over time, so a burst of load elsewhere does not favour either side.
    jobs = {}
    for d in args.dims:
        data = np.random.default_rng(0).random((args.n, d))
        jobs[(d, "MiniSom", 1)] = lambda data=data, d=d: MiniSom(
            p1, p2, d, sigma=max(p1, p2) / 2, learning_rate=0.5, random_seed=0
        ).train_random(data, updates)
        for r in args.maps:
            for dtype in (torch.float64, torch.float32):
                x = torch.from_numpy(np.random.default_rng(1).random((r, args.n, d))).to(dtype)
                x = x[0] if r == 1 else x
                jobs[(d, f"torchik {str(dtype)[6:]}", r)] = lambda x=x: SOM((p1, p2), schedule=SOMSchedule(epochs=args.epochs), seed=0).fit(x)
    best = dict.fromkeys(jobs, float("inf"))
    for round_ in range(args.repeats + 1):
        for key, job in jobs.items():
            t0 = time.perf_counter()
            job()
            if round_:  # round 0 is the warm-up
                best[key] = min(best[key], time.perf_counter() - t0)
    for d in args.dims:
        peer = updates / best[(d, "MiniSom", 1)]
        print(f"d={d}: MiniSom {peer:,.0f} updates/s")
        for (dd, name, r), t in best.items():
            if dd == d and name != "MiniSom":
                ups = r * updates / t
                print(f"    {name} R={r:>2}: {ups:>11,.0f} updates/s  ({ups / peer:.1f}x MiniSom)")


if __name__ == "__main__":
    main()
