"""Benchmark: the nearest posture of ``PoseIK.solve(T, near=q)`` on redundant targets, before and after.

For each case (a 7-joint arm with full poses and with a free spin about the tool axis, a 6-joint arm with
position-only targets and with a free spin) it draws ``--n`` joint vectors ``θ*`` uniformly within the limits, their
poses ``T``, and ``q = θ* + u`` clipped to the limits with ``u`` uniform in ``±--spread`` rad per joint, and
reports, against the known solution's distance ``|θ* − q|``:

* the ratio ``|θ − q| / |θ* − q|`` of the answers: mean and 99th percentile;
* the share of targets whose answer is never farther from ``q`` than ``θ*`` (within 1e-9);
* the share of answers at a stationary point: the null-space gradient ``|(I − J⁺J)(θ − q)|`` (the joints that a limit
  holds left out, :func:`torchik.ik.motion.null_step`) at most ``10 · posture_tol``;
* milliseconds per query at batch ``--n`` (the best of ``--repeat`` calls).

"before" runs ``torchik/ik/motion.py`` as it is at the git revision ``--before`` (the fixed three null-space steps)
on the same fitted solver in the same run; "after" the working tree's. Convergence and answers count the constrained
components only. Run ``OMP_NUM_THREADS=1 PYTHONPATH=. python scripts/bench_posture.py`` (``--n 100`` for a quick
look). It prints a table and writes ``benchmarks/bench_posture.json``.
"""

from __future__ import annotations

import argparse
import importlib.util
import math
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import torch

from torchik.data import make_dataset
from torchik.ik import PoseIK, motion
from torchik.robots import load_robot

ROOT = Path(__file__).resolve().parents[1]
CASES = (
    ("iiwa14", "full pose", None),
    ("iiwa14", "free spin", (1, 1, 1, 1, 1, 0)),
    ("ur5", "position", (1, 1, 1, 0, 0, 0)),
    ("ur5", "free spin", (1, 1, 1, 1, 1, 0)),
)


def module_at(revision: str):
    """``torchik/ik/motion.py`` at a git revision, imported as a module of its own (None without git or the file)."""
    try:
        text = subprocess.run(["git", "show", f"{revision}:torchik/ik/motion.py"], cwd=ROOT, check=True,
                              capture_output=True, text=True).stdout
    except (OSError, subprocess.CalledProcessError):
        return None
    folder = Path(tempfile.mkdtemp(prefix="bench_posture_"))
    from torchik._io import write_text

    path = write_text(folder / "motion_before.py", text)
    spec = importlib.util.spec_from_file_location("motion_before", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def measure(solve_near, robot, solver, target, mask, q, known, repeat: int) -> dict:
    """The ratio statistics, the stationary share and the best time per query of one ``solve_near``."""
    best = math.inf
    for _ in range(repeat):
        start = time.perf_counter()
        sol = solve_near(solver, target, mask, q, "PoseIK.solve")
        best = min(best, time.perf_counter() - start)
    n = target.shape[0]
    dist = (sol.theta - q).norm(dim=-1)
    ratio = dist / known
    m = torch.ones(n, 6, dtype=target.dtype) if mask is None else mask.expand(n, 6)
    grad = motion.null_step(robot, sol.theta, q, target, m).norm(dim=-1)
    return {
        "converged": sol.converged.double().mean().item(),
        "ratio_mean": ratio.mean().item(),
        "ratio_p99": ratio.quantile(0.99).item(),
        "never_farther": (dist <= known + 1e-9).double().mean().item(),
        "stationary": (grad <= 10 * solver.settings.posture_tol).double().mean().item(),
        "ms_per_query": best / n * 1e3,
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=500, help="targets per case")
    parser.add_argument("--spread", type=float, default=0.3, help="q = θ* + uniform(±spread) per joint (rad)")
    parser.add_argument("--prototypes", type=int, default=1024, help="prototypes of each fitted solver")
    parser.add_argument("--repeat", type=int, default=3, help="timed calls per variant (the best is kept)")
    parser.add_argument("--before", default="HEAD", help="git revision of the 'before' motion.py")
    parser.add_argument("--posture-steps", type=int, default=None,
                        help="the descent's cap on iterations (default: the solver's posture_steps setting)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default=str(ROOT / "benchmarks" / "bench_posture.json"))
    args = parser.parse_args(argv)
    from torchik._io import write_json

    torch.set_num_threads(1)
    before = module_at(args.before)
    if before is None:
        print(f"no 'before' column: cannot read torchik/ik/motion.py at {args.before!r} with git", file=sys.stderr)
    rows, solvers = [], {}
    for arm, label, mask_list in CASES:
        robot = load_robot(arm)
        if arm not in solvers:
            options = {} if args.posture_steps is None else {"posture_steps": args.posture_steps}
            solvers[arm] = PoseIK(robot, prototypes=args.prototypes, seed=args.seed, **options).fit()
        solver = solvers[arm]
        theta = make_dataset(robot, sampling="joint", n=args.n, seed=args.seed + 1).theta
        gen = torch.Generator().manual_seed(args.seed + 2)
        lo, hi = robot.joint_limits.unbind(-1)
        u = (2 * torch.rand(args.n, robot.dof, generator=gen, dtype=torch.float64) - 1) * args.spread
        q = torch.maximum(torch.minimum(theta + u, hi), lo)
        target = robot.fk_pose(theta)
        mask = None if mask_list is None else torch.tensor(mask_list, dtype=torch.float64)
        known = (theta - q).norm(dim=-1)
        solver.solve(target[:4], mask=mask, near=q[:4])  # warm-up: the sibling table, compilation
        row = {"arm": arm, "dof": robot.dof, "target": label, "mask": mask_list}
        if before is not None:
            row["before"] = measure(before.solve_near, robot, solver, target, mask, q, known, args.repeat)
        row["after"] = measure(motion.solve_near, robot, solver, target, mask, q, known, args.repeat)
        rows.append(row)
    head = (f"{'arm':8} {'target':10} {'':7} {'conv':>6} {'mean':>7} {'p99':>7} {'never farther':>14} "
            f"{'stationary':>11} {'ms/query':>9}")
    print(head)
    for row in rows:
        for which in ("before", "after"):
            if which in row:
                r = row[which]
                print(f"{row['arm']:8} {row['target']:10} {which:7} {r['converged']:6.3f} {r['ratio_mean']:7.4f} "
                      f"{r['ratio_p99']:7.4f} {r['never_farther']:14.3f} {r['stationary']:11.3f} "
                      f"{r['ms_per_query']:9.2f}")
    settings = solvers["iiwa14"].settings
    write_json(args.out, {
        "torch": torch.__version__, "threads": 1, "n": args.n, "spread": args.spread, "prototypes": args.prototypes,
        "before_revision": args.before if before is not None else None,
        "posture_steps": settings.posture_steps, "posture_tol": settings.posture_tol, "cases": rows,
    })
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
