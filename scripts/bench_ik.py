"""Benchmark: torchik's learned seed + refinement IK against pytorch-kinematics' PseudoInverseIK.

Both solvers get the same in-grid targets of the PUMA 560 and the Motoman HP6 (uniform random positions
inside the data set's Cartesian grid box, reachable at the data set's fixed orientation, not training
samples) and solve the same problem: reach the position with the end effector at the fixed orientation.
pytorch-kinematics starts from random restarts (``num_retries`` uniform configurations within the joint
limits); torchik from a local model fitted on the training split, refined by damped least squares. torchik
is timed at the peer's tolerances (1e-5 m, 1e-4 rad: the like-for-like comparison) and at its own default
(1e-9 m, 1e-7 rad).

Reported per solver and robot: share of targets within 0.1 mm and within 1e-5 m, median and p95 position
error, and microseconds per query at batch sizes 1 and 1000 (best of ``--repeats``). TRAC-IK's published
figures (0.2-0.7 ms per query on a single core, C++, from its authors' paper) are printed beside the table
for reference; TRAC-IK is not run here.

Usage:
    python scripts/bench_ik.py [--targets 1000] [--model LMN-global] [--centers 60] [--out results/bench_ik.json]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import pytorch_kinematics as pk
import torch

from torchik import models
from torchik.data import make_dataset, split
from torchik.ik import HybridIK
from torchik.robots import load_robot

GRID_BOX = {"puma560": ((0.25, 0.75), (-0.25, 0.25), (0.25, 0.75)), "hp6": ((0.5, 1.25), (-0.25, 0.25), (0.5, 1.25))}
TRAC_IK_PUBLISHED_MS = (0.2, 0.7)


def in_grid_targets(robot, n: int, seed: int) -> torch.Tensor:
    """Uniform random positions in the grid box that the closed-form IK can reach."""
    gen = torch.Generator().manual_seed(seed)
    box = torch.tensor(GRID_BOX[robot.name], dtype=torch.float64)
    kept = []
    while sum(len(k) for k in kept) < n:
        x = box[:, 0] + torch.rand(4 * n, 3, generator=gen, dtype=torch.float64) * (box[:, 1] - box[:, 0])
        _, reachable = robot.ik(x)
        kept.append(x[reachable])
    return torch.cat(kept)[:n]


def best_time(fn, repeats: int) -> float:
    fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def error_stats(robot, theta: torch.Tensor, targets: torch.Tensor) -> dict:
    err = (robot.fk(theta) - targets).norm(dim=-1)
    err = torch.where(torch.isfinite(err), err, torch.full_like(err, float("inf")))
    return {
        "within_0.1mm": float((err <= 1e-4).double().mean()),
        "within_1e-5m": float((err <= 1e-5).double().mean()),
        "median_error_m": float(err.median()),
        "p95_error_m": float(err.quantile(0.95)) if torch.isfinite(err).all() else float("inf"),
    }


SEED_MODELS = {
    "LMN-global": lambda q, seed: models.LMN(q, seed=seed, fitting="global"),
    "LMN": lambda q, seed: models.LMN(q, seed=seed, fitting="local"),
    "RBFN": lambda q, seed: models.RBFN(q, seed=seed, width_factor=1.0),
}


def torchik_solver(robot, model_name: str, centers: int, seed: int, **tolerances):
    train, _, _ = split(make_dataset(robot), seed=seed)
    model = SEED_MODELS[model_name](centers, seed).fit(train.x, train.theta)
    return HybridIK(model, robot, **tolerances)


# The peer's tolerances; torchik is timed at the same ones (the like-for-like row) and at its defaults.
POS_TOL, ROT_TOL = 1e-5, 1e-4


def pk_solver(robot, retries: int, max_iterations: int):
    chain = pk.build_serial_chain_from_urdf(Path(robot.urdf_path).read_text(), robot.end_link).to(dtype=torch.float64)
    return pk.PseudoInverseIK(
        chain,
        pos_tolerance=POS_TOL,
        rot_tolerance=ROT_TOL,
        num_retries=retries,
        max_iterations=max_iterations,
        joint_limits=robot.joint_limits,
        # The study's data sets ignore joint limits (half of the PUMA set is outside the manufacturer's
        # ranges), so the peer may leave them too; limits only seed the restarts.
        enforce_joint_limits=False,
        early_stopping_any_converged=True,
    )


def pk_solve(solver, robot, targets: torch.Tensor) -> torch.Tensor:
    rot = robot.orientation.expand(targets.shape[0], 3, 3)
    sol = solver.solve(pk.Transform3d(pos=targets, rot=rot, dtype=torch.float64))
    # The best retry per target: converged if any, else the smallest position error.
    score = sol.err_pos + 1e3 * (~sol.converged).double()
    best = score.argmin(dim=1)
    return sol.solutions[torch.arange(targets.shape[0]), best]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--targets", type=int, default=1000)
    parser.add_argument("--single", type=int, default=50, help="targets timed one at a time (batch size 1)")
    parser.add_argument("--model", default="LMN-global", choices=list(SEED_MODELS), help="the seed model")
    parser.add_argument("--centers", type=int, default=60)
    parser.add_argument("--retries", type=int, default=10, help="pytorch-kinematics random restarts")
    parser.add_argument("--max-iterations", type=int, default=100)
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default="results/bench_ik.json")
    args = parser.parse_args()

    rows = []
    for name in ("puma560", "hp6"):
        robot = load_robot(name)
        targets = in_grid_targets(robot, args.targets, args.seed)
        same_tol = torchik_solver(robot, args.model, args.centers, args.seed, tol=POS_TOL, rot_tol=ROT_TOL)
        default_tol = torchik_solver(robot, args.model, args.centers, args.seed)
        peer = pk_solver(robot, args.retries, args.max_iterations)
        solvers = {
            f"torchik HybridIK ({args.model} Q={args.centers}), tol 1e-5 m": lambda x: same_tol.solve(x).theta,
            f"torchik HybridIK ({args.model} Q={args.centers}), tol 1e-9 m": lambda x: default_tol.solve(x).theta,
            f"pytorch-kinematics PseudoInverseIK ({args.retries} restarts), tol 1e-5 m": lambda x: pk_solve(peer, robot, x),
        }
        for label, solve in solvers.items():
            theta = solve(targets)
            stats = error_stats(robot, theta, targets)
            t_batch = best_time(lambda: solve(targets), args.repeats)
            single = targets[: args.single]
            t_single = best_time(lambda: [solve(single[i : i + 1]) for i in range(single.shape[0])], 1)
            rows.append(
                {
                    "robot": name,
                    "solver": label,
                    **stats,
                    "us_per_query_batch1": 1e6 * t_single / single.shape[0],
                    "us_per_query_batch1000": 1e6 * t_batch / targets.shape[0],
                }
            )
            print(f"  {name}: {label} done", flush=True)

    header = f"{'robot':8s} {'solver':62s} {'<=0.1mm':>8s} {'<=1e-5m':>8s} {'median m':>9s} {'p95 m':>9s} {'us/q b1':>9s} {'us/q b1000':>10s}"
    print(header)
    print("-" * len(header))
    for r in rows:
        print(
            f"{r['robot']:8s} {r['solver']:62s} {r['within_0.1mm']:8.2%} {r['within_1e-5m']:8.2%} "
            f"{r['median_error_m']:9.1e} {r['p95_error_m']:9.1e} {r['us_per_query_batch1']:9.0f} "
            f"{r['us_per_query_batch1000']:10.1f}"
        )
    speedups = {}
    for name in ("puma560", "hp6"):
        ours, ours_tight, peer = [r for r in rows if r["robot"] == name]
        speedups[name] = {
            "batch1000": peer["us_per_query_batch1000"] / ours["us_per_query_batch1000"],
            "batch1": peer["us_per_query_batch1"] / ours["us_per_query_batch1"],
            "batch1000_tol_1e-9": peer["us_per_query_batch1000"] / ours_tight["us_per_query_batch1000"],
        }
        print(
            f"{name}: at the same tolerance torchik is {speedups[name]['batch1000']:.1f}x faster per query at "
            f"batch 1000 (target >= 20x), {speedups[name]['batch1']:.1f}x at batch 1; at tol 1e-9 m "
            f"{speedups[name]['batch1000_tol_1e-9']:.1f}x at batch 1000"
        )
    lo, hi = TRAC_IK_PUBLISHED_MS
    print(f"TRAC-IK (published, C++, single query): {lo}-{hi} ms per query = {1e3 * lo:.0f}-{1e3 * hi:.0f} us")
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(
        json.dumps(
            {
                "config": vars(args),
                "rows": rows,
                "speedup_vs_pytorch_kinematics": speedups,
                "trac_ik_published_ms_per_query": list(TRAC_IK_PUBLISHED_MS),
                "threads": torch.get_num_threads(),
            },
            indent=2,
        )
    )
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
