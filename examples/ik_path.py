"""IK in motion: follow a Cartesian circle with a UR5, each waypoint solved near the previous answer.

Solving every waypoint on its own may pick another IK branch between two close poses (a jump of the arm);
``solve(T, near=q)`` seeds from the current joint angles and returns the solution nearest to them, so the
joint path stays smooth. ``solve_path(T, q0)`` does the same for a whole path in one call.

Run:  python examples/ik_path.py [--waypoints 50] [--radius 0.05] [--backend auto|compiled|torch]
"""

from __future__ import annotations

import argparse
import math

import torch

from torchik.ik import PoseIK
from torchik.robots import load_robot


def circle(start: torch.Tensor, radius: float, n: int) -> torch.Tensor:
    """Poses [n, 4, 4] on a horizontal circle through ``start``'s position, at ``start``'s orientation."""
    t = torch.linspace(0.0, 2 * math.pi, n, dtype=start.dtype)
    path = start.expand(n, 4, 4).clone()
    path[:, 0, 3] += radius * (torch.cos(t) - 1)
    path[:, 1, 3] += radius * torch.sin(t)
    return path


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--waypoints", type=int, default=50)
    parser.add_argument("--radius", type=float, default=0.05, help="circle radius in metres (default 0.05)")
    parser.add_argument("--prototypes", type=int, default=None, help="seed-model size (default: the solver's)")
    parser.add_argument("--backend", default="auto", choices=("auto", "compiled", "torch"))
    args = parser.parse_args(argv)

    robot = load_robot("urdf/ur5.urdf")
    solver = PoseIK(robot, prototypes=args.prototypes, seed=0, backend=args.backend).fit()
    q0 = torch.tensor([0.3, -1.2, 1.5, -0.4, 1.1, 0.2], dtype=torch.float64)
    path = circle(robot.fk_pose(q0), args.radius, args.waypoints)

    q, thetas, converged = q0, [], []
    for pose in path:                                            # a control loop: one target per tick
        sol = solver.solve(pose, near=q)
        q = sol.theta
        thetas.append(q)
        converged.append(bool(sol.converged))
    theta = torch.stack(thetas)                                  # [waypoints, 6]
    step = (theta[1:] - theta[:-1]).abs().amax().item()
    print(f"{sum(converged)}/{args.waypoints} waypoints converged; largest joint step between waypoints "
          f"{step:.3f} rad (circle of radius {args.radius} m)")

    if hasattr(solver, "solve_path"):
        whole = solver.solve_path(path, q0)                      # the same, in one call
        print(f"solve_path: {int(whole.converged.sum())}/{args.waypoints} converged, largest step "
              f"{(whole.theta[1:] - whole.theta[:-1]).abs().amax().item():.3f} rad")
    assert all(converged) and step < 0.5, "the path left its branch or did not converge"


if __name__ == "__main__":
    main()
