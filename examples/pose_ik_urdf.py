"""Pose IK for your own arm: fit a solver on a URDF, solve a batch of 6-D targets, check, save and load it.

The targets are forward kinematics of random joint vectors within the limits, which the fit never saw.
Every answer is checked here, independently of the solver, by forward kinematics and the joint limits.

Run:  python examples/pose_ik_urdf.py [--urdf urdf/ur5.urdf] [--end-link tool0] [--targets 100]
      [--prototypes 2048] [--backend auto|compiled|torch] [--save ur5_ik.pt]

The first solve on the compiled backend (numba) compiles its kernels once (numba caches them on disk).
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import torch

from torchik.ik import PoseIK
from torchik.robots import load_robot


def rotation_error(r_reached: torch.Tensor, r_target: torch.Tensor) -> torch.Tensor:
    """Angle (rad) of the rotation between two rotation matrices [..., 3, 3]."""
    cos = ((r_target.transpose(-1, -2) @ r_reached).diagonal(dim1=-2, dim2=-1).sum(-1) - 1) / 2
    return torch.arccos(cos.clamp(-1.0, 1.0))


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--urdf", default="urdf/ur5.urdf", help="a serial-chain URDF (default urdf/ur5.urdf)")
    parser.add_argument("--end-link", default=None, help="the end-effector link (default: the chain's leaf)")
    parser.add_argument("--targets", type=int, default=100, help="random target poses (default 100)")
    parser.add_argument("--prototypes", type=int, default=None, help="seed-model size (default: the solver's)")
    parser.add_argument("--backend", default="auto", choices=("auto", "compiled", "torch"))
    parser.add_argument("--save", type=Path, default=None, help="where to save the fitted solver")
    args = parser.parse_args(argv)

    robot = load_robot(args.urdf, end_link=args.end_link)
    solver = PoseIK(robot, prototypes=args.prototypes, seed=0, backend=args.backend).fit()

    g = torch.Generator().manual_seed(1)
    lo, hi = robot.joint_limits.to(torch.float64).unbind(-1)
    q = lo + (hi - lo) * torch.rand(args.targets, lo.shape[0], generator=g, dtype=torch.float64)
    target = robot.fk_pose(q)                                    # [targets, 4, 4]

    sol = solver.solve(target)
    reached = robot.fk_pose(sol.theta)
    pos_err = (reached[..., :3, 3] - target[..., :3, 3]).norm(dim=-1)
    rot_err = rotation_error(reached[..., :3, :3], target[..., :3, :3])
    ok = (pos_err <= 1e-5) & (rot_err <= 1e-4) & robot.within_limits(sol.theta)
    print(f"{robot.name}: {int(ok.sum())}/{args.targets} targets solved (FK within 1e-5 m / 1e-4 rad, within limits); "
          f"solver says {int(sol.converged.sum())} converged")
    print(f"position error: median {pos_err.median():.1e} m, max {pos_err.max():.1e} m; "
          f"mean iterations {sol.iterations.double().mean():.1f}")

    every = solver.solve_all(target[:1], max_solutions=8)        # theta [1, 8, dof], converged [1, 8]
    print(f"target 0 has {int(every.converged.sum())} distinct solutions among the first 8")

    with tempfile.TemporaryDirectory() as tmp:
        path = args.save or Path(tmp) / "solver.pt"
        solver.save(path)
        again = PoseIK.load(path, robot, backend=args.backend).solve(target)
        assert torch.equal(again.theta, sol.theta), "a loaded solver must give the same answers"
        print(f"saved and reloaded from {path}: same answers")
    assert bool(ok.float().mean() >= 0.95), "fewer than 95 % of the targets were solved"


if __name__ == "__main__":
    main()
