"""Benchmark: how close the local models come to the MLP, three robots (accuracy issue #11).

Runs ``torchik study`` for planar2r, puma560 and hp6 with the baselines and the tuned variants (the study's
protocol, its data sets and splits; nothing outside it) and tabulates, per robot:

* the best of the six models under the study's rules (protocol, 10 runs per column);
* the best tuned variant of each model (extended grids, same selection rule, 3 runs per column);
* the GP and MLP baselines (fitted once on run 0's training split, selected on its validation split);
* the best local model, protocol or tuned, and its ratio to the MLP, against the issue's target (10×) and
  goal (3×).

Test MS is the mean over joints of the per-joint test MSE (rad²) on the study's fixed test set. The issue's
GP and MLP reference figures were measured on ``split(make_dataset(robot), seed=0)``, another random split of
the same data set, so the "issue" columns compare approximately. Fit times are wall-clock on this machine,
under whatever load it carries. ``--out DIR`` keeps the study folders (and their cache, so a second run, or a
``bench_study.py --keep DIR`` folder, only refits the baselines). Prints a markdown table, writes JSON.

    python scripts/bench_accuracy.py [--robots planar2r,puma560,hp6] [--out DIR] [--jobs 2]
        [--json results/bench_accuracy.json]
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

import torch

from torchik.robots import BUILTIN_ROBOTS
from torchik.study.backends import make_backend
from torchik.study.config import StudyConfig
from torchik.study.registry import MODEL_NAMES
from torchik.study.runner import run_study

ROBOTS = ("planar2r", "puma560", "hp6")
#: Issue #11's baseline figures (test MS, rad², on split(make_dataset(robot), seed=0)).
ISSUE = {"GP": {"planar2r": 5.7e-5, "puma560": 3.2e-5, "hp6": 1.5e-5},
         "MLP": {"planar2r": 3.6e-5, "puma560": 1.2e-6, "hp6": 1.8e-6}}
TARGET, GOAL = 10.0, 3.0


def robot_row(results: dict) -> dict:
    """One robot's row from its ``results.json``."""
    models, tuned, base = results["models"], results.get("tuned", {}), results.get("baselines", {})
    best_p = min(models, key=lambda n: models[n]["test_ms"] if models[n]["test_ms"] is not None else float("inf"))
    row = {"robot": results["robot"], "train": results["split"]["train"],
           "protocol_best": {"model": best_p, "test_ms": models[best_p]["test_ms"],
                             "selected": models[best_p]["selected"]},
           "protocol": {n: m["test_ms"] for n, m in models.items()},
           "tuned": {n: {"test_ms": t["test_ms"], "selected": t["selected"], "fit_seconds": t["fit_seconds"],
                         "selected_fit_seconds": t["selected_fit_seconds"], "grid_size": t["grid_size"]}
                     for n, t in tuned.items()},
           "baselines": {n: {k: b.get(k) for k in ("test_ms", "fit_seconds", "error")} for n, b in base.items()}}
    local = [(f"{n} protocol", m["test_ms"]) for n, m in models.items() if m["test_ms"] is not None]
    local += [(f"{n} tuned", t["test_ms"]) for n, t in tuned.items() if t["test_ms"] is not None]
    name, ms = min(local, key=lambda p: p[1])
    row["best_local"] = {"model": name, "test_ms": ms}
    mlp = base.get("MLP", {}).get("test_ms")
    row["ratio_best_local_to_mlp"] = ms / mlp if mlp else None
    if row["ratio_best_local_to_mlp"] is not None:
        row["target_met"] = row["ratio_best_local_to_mlp"] <= TARGET
        row["goal_met"] = row["ratio_best_local_to_mlp"] <= GOAL
    return row


def _e(v) -> str:
    return "—" if v is None else f"{v:.2e}"


def markdown(rows: list[dict]) -> str:
    head = ("| robot | protocol best | " + " | ".join(f"{m} tuned" for m in MODEL_NAMES)
            + " | GP | MLP | best local | best local / MLP | ≤10× | ≤3× |")
    lines = [head, "|" + "---|" * (head.count("|") - 1)]
    for r in rows:
        pb = r["protocol_best"]
        tuned = " | ".join(_e(r["tuned"].get(m, {}).get("test_ms")) for m in MODEL_NAMES)
        gp, mlp = (r["baselines"].get(n, {}).get("test_ms") for n in ("GP", "MLP"))
        ratio = r["ratio_best_local_to_mlp"]
        lines.append(f"| {r['robot']} | {pb['model']} {_e(pb['test_ms'])} | {tuned} | {_e(gp)} | {_e(mlp)} | "
                     f"{r['best_local']['model']} {_e(r['best_local']['test_ms'])} | "
                     f"{'—' if ratio is None else f'{ratio:.3g}×'} | "
                     f"{'—' if ratio is None else ('met' if r['target_met'] else 'missed')} | "
                     f"{'—' if ratio is None else ('met' if r['goal_met'] else 'missed')} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--robots", default=",".join(ROBOTS))
    p.add_argument("--out", type=Path, default=None, help="keep the study folders here (default: a deleted tmp dir)")
    p.add_argument("--jobs", type=int, default=max(1, min(os.cpu_count() or 1, 8)))
    p.add_argument("--runs", type=int, default=10)
    p.add_argument("--json", type=Path, default=Path("results/bench_accuracy.json"))
    args = p.parse_args(argv)
    robots = args.robots.split(",")
    unknown = [r for r in robots if r not in BUILTIN_ROBOTS]
    if unknown:
        p.error(f"--robots: unknown robot(s) {', '.join(unknown)}; expected {', '.join(BUILTIN_ROBOTS)}")
    out = args.out or Path(tempfile.mkdtemp(prefix="torchik-accuracy-"))
    rows, t_all = [], time.perf_counter()
    backend = make_backend("local", jobs=args.jobs)
    try:
        for robot in robots:
            t0 = time.perf_counter()
            cfg = StudyConfig(robot=robot, runs=args.runs, out=out, progress=False, jobs=args.jobs, baselines=True,
                              tuned=True, figures=False, tensorboard=False)
            row = robot_row(run_study(cfg, backend).summary)
            row["wall_s"] = time.perf_counter() - t0
            for name, ref in ISSUE.items():
                ms = row["baselines"].get(name, {}).get("test_ms")
                row["baselines"].setdefault(name, {})["issue_ms"] = ref[robot]
                row["baselines"][name]["ratio_to_issue"] = ms / ref[robot] if ms else None
            rows.append(row)
            r = row["ratio_best_local_to_mlp"]
            print(f"{robot}: best local {row['best_local']['model']} {row['best_local']['test_ms']:.2e}, MLP "
                  f"{_e(row['baselines'].get('MLP', {}).get('test_ms'))}, ratio {'—' if r is None else f'{r:.3g}'} "
                  f"({row['wall_s']:.0f} s)", file=sys.stderr, flush=True)
    finally:
        backend.close()
        if args.out is None:
            shutil.rmtree(out, ignore_errors=True)
    wall = time.perf_counter() - t_all
    print(markdown(rows))
    print()
    for r in rows:
        base = ", ".join(f"{n} {_e(b.get('test_ms'))} (issue {_e(b.get('issue_ms'))})" for n, b in r["baselines"].items())
        print(f"{r['robot']}: {base}")
    load = os.getloadavg()
    print(f"wall {wall:.0f} s for {len(rows)} robot(s), {args.jobs} worker(s); load average {load[0]:.1f}")
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps({"torch": torch.__version__, "runs": args.runs, "jobs": args.jobs, "wall_s": wall,
                                     "load_average": load, "target": TARGET, "goal": GOAL, "rows": rows},
                                    indent=2) + "\n")
    print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
