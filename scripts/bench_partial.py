"""Benchmark: partial pose targets (torchik.ik.spec, Error): success per arm and mask, and time against full poses.

For each arm and mask it draws ``--n`` targets from uniform joint samples within the limits, and the same targets
spun about their own tool z axis by a uniform angle in (−π, π] (which changes nothing these masks constrain, so every
target is reachable):

* SO-101 (5 joints, ``tests/data/so101``) and a UR5 with its last joint fixed (5 joints): ``[1, 1, 1, 1, 1, 0]``,
  the position and the direction of the tool z axis; solved when the position is within 1e-5 m and the angle
  between the tool z axes within 1e-5 rad (checked here from the answer's forward kinematics);
* a 4-joint SCARA (``tests/data/scara``): ``[1, 1, 1, 0, 0, 1]``, the position and the rotation about the tool axis;
  solved when the position is within 1e-5 m and the rotation between the poses within 1e-5 rad;
* the UR5 (6 joints): the full pose, the swing mask and position only, on the same arm and solver, for the time per
  query at batch ``--n`` (the best of three calls after a warm-up call), on both backends.

Every solver is ``PoseIK(robot, seed=0)`` with its default prototypes, fitted once. Run
``PYTHONPATH=. OMP_NUM_THREADS=1 python scripts/bench_partial.py`` (``--n 200`` for a quick look). It prints a table
and writes ``benchmarks/bench_partial.json``. Times depend on the machine: compare the ratios of one run.
"""

from __future__ import annotations

import argparse
import math
import re
import tempfile
import time
from pathlib import Path

import torch

from torchik._io import write_json, write_text
from torchik.data import make_dataset
from torchik.ik import PoseIK
from torchik.robots import load_robot

ROOT = Path(__file__).resolve().parents[1]
SWING = (1.0, 1.0, 1.0, 1.0, 1.0, 0.0)
TWIST = (1.0, 1.0, 1.0, 0.0, 0.0, 1.0)
POSITION = (1.0, 1.0, 1.0, 0.0, 0.0, 0.0)
FULL = (1.0,) * 6
TOL = 1e-5


def ur5_last_joint_fixed(folder: Path):
    """The UR5 with ``joint6`` made a fixed joint (its limits dropped)."""
    text = (ROOT / "urdf" / "ur5.urdf").read_text()
    text = re.sub(r'(<joint name="joint6" type=")revolute(">.*?)<limit[^>]*/>', r"\1fixed\2", text, count=1, flags=re.S)
    return load_robot(write_text(folder / "ur5_joint6_fixed.urdf", text, owner="bench_partial"))


def rot_z(angle: torch.Tensor) -> torch.Tensor:
    c, s = torch.cos(angle), torch.sin(angle)
    o, one = torch.zeros_like(angle), torch.ones_like(angle)
    return torch.stack([c, -s, o, s, c, o, o, o, one], -1).reshape(*angle.shape, 3, 3)


def targets(robot, n: int, seed: int) -> tuple[torch.Tensor, torch.Tensor]:
    """``(poses, spun poses)`` of ``n`` uniform in-limit joint vectors, ``[n, 4, 4]`` each."""
    q = make_dataset(robot, sampling="joint", n=n, seed=seed).theta
    pose = robot.fk_pose(q)
    gen = torch.Generator().manual_seed(seed + 1000)
    spun = pose.clone()
    spun[:, :3, :3] = pose[:, :3, :3] @ rot_z((torch.rand(n, dtype=torch.float64, generator=gen) * 2 - 1) * math.pi)
    return pose, spun


def solved(robot, theta: torch.Tensor, target: torch.Tensor, mask: tuple) -> torch.Tensor:
    """Whether each answer meets the target as ``mask`` says (from the answer's forward kinematics)."""
    pose = robot.fk_pose(theta)
    ok = (pose[:, :3, 3] - target[:, :3, 3]).norm(dim=-1) <= TOL
    if mask == SWING:
        z, zt = pose[:, :3, 2], target[:, :3, 2]
        angle = torch.atan2(torch.linalg.cross(z, zt, dim=-1).norm(dim=-1), (z * zt).sum(-1))
    elif mask == POSITION:
        return ok
    else:  # the rotation between the poses (the SCARA's tool axes agree)
        rel = target[:, :3, :3].transpose(-1, -2) @ pose[:, :3, :3]
        angle = torch.arccos(((rel.diagonal(dim1=-2, dim2=-1).sum(-1) - 1) / 2).clamp(-1, 1))
    return ok & (angle <= TOL)


def best_of_three(fn) -> float:
    """The least CPU time of the calling thread over three calls of ``fn`` after a warm-up call (every solver runs
    on this one thread; CPU time is steadier than wall time on a loaded machine)."""
    fn()
    times = []
    for _ in range(3):
        start = time.thread_time()
        fn()
        times.append(time.thread_time() - start)
    return min(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=1000, help="targets per arm and mask (default 1000)")
    parser.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "bench_partial.json")
    args = parser.parse_args()
    torch.set_num_threads(1)
    with tempfile.TemporaryDirectory() as tmp:
        arms = {
            "SO-101": (load_robot(ROOT / "tests/data/so101/so101.urdf", end_link="gripper_frame_link"), SWING),
            "UR5, joint 6 fixed": (ur5_last_joint_fixed(Path(tmp)), SWING),
            "SCARA (RRPR)": (load_robot(ROOT / "tests/data/scara/scara.urdf"), TWIST),
        }
        rows = []
        for i, (name, (robot, mask)) in enumerate(arms.items()):
            solver = PoseIK(robot, seed=0).fit()
            pose, spun = targets(robot, args.n, 50 + i)
            m = torch.tensor(mask, dtype=torch.float64)
            for backend in ("compiled", "torch"):
                solver.backend = backend
                for label, target in (("unspun", pose), ("spun", spun)):
                    sol = solver.solve(target, mask=m)
                    rate = float(solved(robot, sol.theta, target, mask).double().mean())
                    rows.append({"arm": name, "dof": robot.dof, "mask": list(mask), "targets": label,
                                 "backend": backend, "n": args.n, "solved": rate,
                                 "seeds": float(sol.seeds.double().mean())})
            # a 5-joint arm asked for the full pose: solves what it can and says so
            if robot.dof == 5:
                solver.backend = "compiled"
                sol = solver.solve(spun)
                rows.append({"arm": name, "dof": robot.dof, "mask": list(FULL), "targets": "spun",
                             "backend": "compiled", "n": args.n, "solved": float(sol.converged.double().mean()),
                             "seeds": float(sol.seeds.double().mean())})
    ur5 = load_robot("ur5")
    solver = PoseIK(ur5, seed=0).fit()
    pose, spun = targets(ur5, args.n, 60)
    timing = []
    for backend in ("compiled", "torch"):
        solver.backend = backend
        for label, mask in (("full pose", FULL), ("swing [1,1,1,1,1,0]", SWING), ("position", POSITION)):
            m = torch.tensor(mask, dtype=torch.float64)
            target = spun if mask != FULL else pose
            seconds = best_of_three(lambda: solver.solve(target, mask=None if mask == FULL else m))
            sol = solver.solve(target, mask=None if mask == FULL else m)
            rate = float(sol.converged.double().mean())
            timing.append({"arm": "UR5", "backend": backend, "target": label, "n": args.n,
                           "us_per_query": 1e6 * seconds / args.n, "converged": rate})
    full = {t["backend"]: t["us_per_query"] for t in timing if t["target"] == "full pose"}
    for t in timing:
        t["vs_full"] = t["us_per_query"] / full[t["backend"]]

    print(f"Success (n = {args.n} per row; 'spun': turned about the tool z axis by a uniform angle)")
    print(f"{'arm':20s} {'mask':22s} {'targets':8s} {'backend':9s} {'solved':>8s} {'seeds':>6s}")
    for r in rows:
        mask = "[" + ",".join(str(int(v)) for v in r["mask"]) + "]"
        print(f"{r['arm']:20s} {mask:22s} {r['targets']:8s} {r['backend']:9s} {100 * r['solved']:7.1f}% "
              f"{r['seeds']:6.2f}")
    print(f"\nUR5, CPU time per query at batch {args.n} (one thread, best of three)")
    print(f"{'backend':9s} {'target':22s} {'us/query':>9s} {'vs full':>8s} {'converged':>10s}")
    for t in timing:
        print(f"{t['backend']:9s} {t['target']:22s} {t['us_per_query']:9.1f} {t['vs_full']:7.2f}x "
              f"{100 * t['converged']:9.1f}%")
    write_json(args.out, {"success": rows, "timing": timing}, owner="bench_partial", indent=2)
    print(f"\nwrote {args.out}")


if __name__ == "__main__":
    main()
