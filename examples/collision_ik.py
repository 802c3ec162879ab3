"""Collision-aware IK: a Panda with its own collision meshes, a floor and two boxes.

``CollisionModel.from_urdf`` covers each link's collision meshes by spheres (at most 1 cm larger), with the
self-collision pairs of the robot's SRDF; ``PoseIK(robot, collision=model)`` then answers ``solve(T, scene=...)``
with a configuration that clears the arm itself and the scene, where the seeds, the branches or the arm's null space
hold one. Plain ``solve`` answers the same targets without looking: some of its answers go through a box.

Run:  python examples/collision_ik.py [--targets 200] [--prototypes 1024]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import torch

from torchik.collision import CollisionModel, Scene
from torchik.ik import PoseIK
from torchik.robots import load_robot

DATA = Path(__file__).resolve().parents[1] / "tests" / "data" / "collision"
URDF = DATA / "example-robot-data/robots/panda_description/urdf/panda.urdf"
SRDF = DATA / "example-robot-data/robots/panda_description/srdf/panda.srdf"


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--targets", type=int, default=200)
    parser.add_argument("--prototypes", type=int, default=1024)
    args = parser.parse_args(argv)

    robot = load_robot(URDF, end_link="panda_hand_tcp")
    model = CollisionModel.from_urdf(robot, URDF, package_dirs=[DATA], srdf=SRDF)
    print(model)
    print(f"largest cover inflation: {max(model.inflation_.values()) * 1000:.1f} mm")

    box = torch.eye(4, dtype=torch.float64)
    box[:3, 3] = torch.tensor([0.5, 0.2, 0.2])
    scene = Scene().add_halfspace([0.0, 0.0, 1.0], -0.03).add_box([0.3, 0.3, 0.4], box)  # a floor, a box
    scene.add_box([0.2, 0.6, 0.1], torch.tensor([[0.8, -0.6, 0.0, -0.3], [0.6, 0.8, 0.0, -0.4], [0.0, 0.0, 1.0, 0.5],
                                                  [0.0, 0.0, 0.0, 1.0]], dtype=torch.float64))

    # Quick settings for the example (no sibling table; 64 ordinary seeds per branch search).
    options = {"prototypes": args.prototypes, "seed": 0, "sibling_sources": 0, "all_seeds": 64}
    plain = PoseIK(robot, **options).fit()
    solver = PoseIK(robot, collision=model, **options).fit()

    # Targets the arm can take: poses of random configurations that clear the scene.
    lower, upper = robot.joint_limits.unbind(-1)
    theta = lower + (upper - lower) * torch.rand(4 * args.targets, robot.dof, generator=torch.Generator().manual_seed(0),
                                                 dtype=torch.float64)
    theta = theta[~model.in_collision(theta, scene)][: args.targets]
    target = robot.fk_pose(theta)

    before = plain.solve(target)
    hits = int(model.in_collision(before.theta, scene).sum())
    sol = solver.solve(target, scene=scene)
    print(f"plain solve:            {int(before.converged.sum())}/{len(target)} reach the target, "
          f"{hits} of them in collision")
    print(f"solve(T, scene=scene):  {int(sol.converged.sum())}/{len(target)} reach the target collision-free, "
          f"least clearance {float(sol.clearance[sol.converged].min()) * 1000:.1f} mm")
    every = solver.solve_all(target[:1], scene=scene)
    print(f"solve_all of the first target: {int(every.converged.sum())} free solutions, clearances (mm) "
          f"{[round(c * 1000, 1) for c in every.clearance[0].tolist() if c == c]}")


if __name__ == "__main__":
    main()
