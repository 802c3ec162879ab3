"""Benchmark: torchik's serial-chain kernel against pytorch-kinematics, side by side in one run.

For each robot (default: the UR5, the PUMA 560 and a 4-joint chain with continuous, prismatic and fixed joints
and skewed axes) and batch size (default 1 and 1000) it times, on the same random joints within the limits:

- ``pk``: pytorch-kinematics' ``forward_kinematics_tensor`` then ``jacobian_tensor(all_transforms=...)``, the
  cached-transforms path that ``Robot.pose_and_jacobian`` used before the kernel;
- ``pk compiled``: the same under ``torch.compile`` (``--compile``; each batch size compiles for about a
  minute on this machine);
- ``torchik``: ``Robot.pose_and_jacobian(theta, check_finite=False)``, and ``torchik checked`` with the default
  finiteness check (one host synchronisation).

It also times ``fk_pose`` alone (pk's ``forward_kinematics_tensor`` against ``Robot.fk_pose``) and
``make_dataset(robot, sampling="joint", task="pose", n=--dataset-n)``. The calls are interleaved round by round
and the median over rounds is reported, with pk's time divided by torchik's. The machine is shared: absolute
times are the calling thread's CPU time (one torch thread by default), which other processes' load does
not inflate much; the ratios are the result.

Usage:
    python scripts/bench_fk.py [--batches 1 1000] [--rounds 15] [--threads 1] [--compile]
        [--dataset-n 1000000] [--out results/bench_fk.json]
"""

from __future__ import annotations

import argparse
import copy
import json
import statistics
import tempfile
import time
from pathlib import Path

import torch

from torchik.data import make_dataset
from torchik.robots import load_robot

ROOT = Path(__file__).resolve().parents[1]
MIXED = """<?xml version="1.0"?>
<robot name="mixed">
  <link name="base"/><link name="l1"/><link name="l2"/><link name="l3"/><link name="l4"/><link name="tip"/>
  <joint name="c1" type="continuous"><parent link="base"/><child link="l1"/>
    <origin xyz="0.1 -0.05 0.3" rpy="0.2 -0.3 0.4"/><axis xyz="0.3 0.5 0.8"/></joint>
  <joint name="p2" type="prismatic"><parent link="l1"/><child link="l2"/>
    <origin xyz="0.2 0 0.1" rpy="-0.5 0.1 1.2"/><axis xyz="0 0 1"/>
    <limit lower="-0.1" upper="0.3" effort="1" velocity="1"/></joint>
  <joint name="r3" type="revolute"><parent link="l2"/><child link="l3"/>
    <origin xyz="0.25 0.05 -0.02" rpy="0 1.1 0.3"/><axis xyz="-0.6 0.0 0.8"/>
    <limit lower="-2" upper="2.5" effort="1" velocity="1"/></joint>
  <joint name="r4" type="revolute"><parent link="l3"/><child link="l4"/>
    <origin xyz="0.3 0 0"/><axis xyz="0 1 0"/><limit lower="-2" upper="2" effort="1" velocity="1"/></joint>
  <joint name="tool" type="fixed"><parent link="l4"/><child link="tip"/><origin xyz="0 0 0.12"/></joint>
</robot>
"""


def per_call_us(fn, calls: int) -> float:
    # CPU time of this thread: with one torch thread it is the work done, whatever else loads the machine.
    t0 = time.thread_time()
    for _ in range(calls):
        fn()
    return (time.thread_time() - t0) / calls * 1e6


def interleaved(fns: dict, calls: int, rounds: int) -> dict:
    """Median microseconds per call of each function, timed round by round in turn."""
    for fn in fns.values():
        fn()
    samples = {name: [] for name in fns}
    for _ in range(rounds):
        for name, fn in fns.items():
            samples[name].append(per_call_us(fn, calls))
    return {name: statistics.median(s) for name, s in samples.items()}


def pk_functions(robot, theta, compile_pk: bool) -> dict:
    chain = copy.deepcopy(robot.chain).to(dtype=theta.dtype)
    end = chain.frame_to_idx[robot.end_link]

    def pose_and_jacobian(th):
        transforms = chain.forward_kinematics_tensor(th)
        return transforms[end], chain.jacobian_tensor(th, all_transforms=transforms)

    fns = {"pk": lambda: pose_and_jacobian(theta)}
    if compile_pk:
        compiled = torch.compile(pose_and_jacobian, dynamic=False)
        t0 = time.perf_counter()
        compiled(theta)
        print(f"  torch.compile of pk for batch {theta.shape[0]}: {time.perf_counter() - t0:.0f} s")
        fns["pk compiled"] = lambda: compiled(theta)
    fk = {"pk": lambda: chain.forward_kinematics_tensor(theta)[end]}
    return fns, fk


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--robots", nargs="+", default=[str(ROOT / "urdf" / "ur5.urdf"), "puma560", "mixed"])
    parser.add_argument("--batches", nargs="+", type=int, default=[1, 1000])
    parser.add_argument("--rounds", type=int, default=15)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--compile", action="store_true", help="also time pytorch-kinematics under torch.compile")
    parser.add_argument("--dataset-n", type=int, default=1_000_000)
    parser.add_argument("--out", default=str(ROOT / "results" / "bench_fk.json"))
    args = parser.parse_args()
    torch.set_num_threads(args.threads)

    rows, datasets = [], []
    with tempfile.TemporaryDirectory() as tmp:
        for spec in args.robots:
            if spec == "mixed":
                path = Path(tmp) / "mixed.urdf"
                path.write_text(MIXED)
                spec = str(path)
            robot = load_robot(spec)
            lim = robot.joint_limits
            for batch in args.batches:
                gen = torch.Generator().manual_seed(batch)
                theta = lim[:, 0] + torch.rand(batch, robot.dof, generator=gen, dtype=torch.float64) * (
                    lim[:, 1] - lim[:, 0])
                calls = max(1, 2000 // batch)
                pj, fk = pk_functions(robot, theta, args.compile)
                pj["torchik"] = lambda: robot.pose_and_jacobian(theta, check_finite=False)
                pj["torchik checked"] = lambda: robot.pose_and_jacobian(theta)
                fk["torchik"] = lambda: robot.fk_pose(theta, check_finite=False)
                for op, fns in (("pose_and_jacobian", pj), ("fk_pose", fk)):
                    times = interleaved(fns, calls, args.rounds)
                    for method, us in times.items():
                        rows.append({"robot": robot.name, "dof": robot.dof, "op": op, "batch": batch,
                                     "method": method, "us_per_call": us, "pk_over_this": times["pk"] / us})
            t0 = time.perf_counter()
            make_dataset(robot, sampling="joint", task="pose", n=args.dataset_n, seed=0)
            datasets.append({"robot": robot.name, "n": args.dataset_n, "seconds": time.perf_counter() - t0})

    print(f"\nthreads={args.threads}, float64, CPU µs per call, median of {args.rounds} interleaved rounds")
    print(f"{'robot':<10} {'op':<18} {'batch':>6} {'method':<16} {'us/call':>10} {'pk / this':>10}")
    for r in rows:
        print(f"{r['robot']:<10} {r['op']:<18} {r['batch']:>6} {r['method']:<16} {r['us_per_call']:>10.1f} "
              f"{r['pk_over_this']:>10.1f}")
    for d in datasets:
        print(f"make_dataset({d['robot']}, task='pose', n={d['n']}): {d['seconds']:.2f} s")
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"threads": args.threads, "rounds": args.rounds, "dtype": "float64",
                               "torch": torch.__version__, "rows": rows, "make_dataset": datasets}, indent=1))
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
