"""Benchmark: the full study (three robots, full grids, 10 runs, the baselines and the tuned variants, as
``torchik study --robot all`` runs it) from an empty cache.

Prints the wall time per robot and model (the models' fit time, summed over their grids; the tuned variants'
fit time summed over every tuned grid; the baselines' fit time; and each robot's total including testing,
figures and TensorBoard) and the three robots' best test MS next to the study's.
Writes the table as JSON. ``--backend ray`` fits the cells as Ray tasks (a local Ray instance, or the cluster
at ``--address``); its wall time includes starting Ray.

    python scripts/bench_study.py [--runs 10] [--quick] [--jobs 2] [--backend local|ray] [--address HEAD:6379]
        [--no-baselines] [--no-tuned] [--json results/bench_study.json] [--keep DIR]
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

from torchik.robots import BUILTIN_ROBOTS
from torchik.study import reference
from torchik.study.backends import BACKENDS, make_backend
from torchik.study.config import StudyConfig
from torchik.study.registry import MODEL_NAMES
from torchik.study.runner import run_study


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--runs", type=int, default=10)
    p.add_argument("--quick", action="store_true")
    p.add_argument("--jobs", type=int, default=max(1, min(os.cpu_count() or 1, 8)),
                   help="worker processes (default: the CPU count, at most 8, as torchik study)")
    p.add_argument("--backend", choices=BACKENDS, default="local", help="where the cells are fitted")
    p.add_argument("--address", default=None, help="--backend ray: a running cluster (default: a local instance)")
    p.add_argument("--robots", default=",".join(BUILTIN_ROBOTS))
    p.add_argument("--no-baselines", action="store_true", help="do not fit the GP and MLP baselines")
    p.add_argument("--no-tuned", action="store_true", help="do not run the tuned variants")
    p.add_argument("--json", type=Path, default=Path("results/bench_study.json"))
    p.add_argument("--keep", type=Path, default=None, help="write the study here instead of a deleted tmp dir")
    args = p.parse_args(argv)

    out = args.keep or Path(tempfile.mkdtemp(prefix="torchik-bench-"))
    rows, best = {}, {}
    t_all = time.perf_counter()
    backend = make_backend(args.backend, jobs=args.jobs, address=args.address)
    try:
        for robot in args.robots.split(","):
            cfg = StudyConfig(robot=robot, runs=args.runs, quick=args.quick, out=out, progress=False, jobs=args.jobs,
                              backend=args.backend, address=args.address, baselines=not args.no_baselines,
                              tuned=not args.no_tuned)
            t0 = time.perf_counter()
            study = run_study(cfg, backend)
            results, stats = study.summary, study.stats
            total = time.perf_counter() - t0
            rows[robot] = {"total_s": total, "cells_fitted": len(stats.fitted),
                           **{m: results["models"][m]["fit_seconds"] for m in MODEL_NAMES},
                           "tuned": sum(t["fit_seconds"] for t in results.get("tuned", {}).values()),
                           "baselines": sum(b.get("fit_seconds", 0.0) for b in results.get("baselines", {}).values())}
            name = results["ranking"][0]
            ref = reference.TEST_MS[robot]
            ref_best = min(ref, key=ref.get)
            best[robot] = {"ours": name, "ours_ms": results["models"][name]["test_ms"],
                           "study": ref_best, "study_ms": ref[ref_best],
                           "ranking": results["ranking"], "study_ranking": sorted(ref, key=ref.get)}
            print(f"{robot}: {total:.1f} s", file=sys.stderr)
    finally:
        backend.close()
        if args.keep is None:
            shutil.rmtree(out, ignore_errors=True)
    wall = time.perf_counter() - t_all

    where = f"as Ray tasks{f' on {args.address}' if args.address else ''}" if args.backend == "ray" else (
        f"in {args.jobs} worker processes" if args.jobs > 1 else "in this process")
    print(f"\nwall time per robot and model (s; model columns = fit time summed over the grid, {where})")
    extra = ("tuned", "baselines")
    print(f"{'robot':<10}" + "".join(f"{m:>8}" for m in MODEL_NAMES) + "".join(f"{m:>10}" for m in extra)
          + f"{'total':>9}")
    for robot, r in rows.items():
        print(f"{robot:<10}" + "".join(f"{r[m]:8.1f}" for m in MODEL_NAMES) + "".join(f"{r[m]:10.1f}" for m in extra)
              + f"{r['total_s']:9.1f}")
    print(f"{'all':<10}" + " " * (8 * len(MODEL_NAMES) + 10 * len(extra)) + f"{wall:9.1f}")
    print(f"load average at the end: {', '.join(f'{v:.1f}' for v in os.getloadavg())}")
    print("\nbest test MS (rad²), ours vs the study's")
    for robot, b in best.items():
        print(f"{robot:<10} ours {b['ours']:<5} {b['ours_ms']:.4e}   study {b['study']:<5} {b['study_ms']:.4e}   "
              f"ratio {b['ours_ms'] / b['study_ms']:.3g}")
        print(f"{'':<10} ranking ours {','.join(b['ranking'])}  study {','.join(b['study_ranking'])}")
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps({"runs": args.runs, "quick": args.quick, "backend": args.backend, "wall_s": wall,
                                     "baselines": not args.no_baselines, "tuned": not args.no_tuned,
                                     "load_average": os.getloadavg(), "robots": rows, "best": best}, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
