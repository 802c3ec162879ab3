"""The study's hybrid position IK: a fitted local model's estimate, refined by damped least squares.

An LMN fitted on the PUMA 560's data set (positions at the data set's fixed tool orientation) answers in
microseconds but only approximately; a few refinement steps from its estimate reach the target to about 1e-9 m,
because the estimate already lies in the basin of the right branch. A target far outside the training data is
reported with ``in_domain`` false instead of being silently answered.

Run:  python examples/hybrid_ik.py [--robot puma560]
"""

from __future__ import annotations

import argparse

import torch

from torchik.data import make_dataset, split
from torchik.ik import HybridIK
from torchik.models import LMN
from torchik.robots import load_robot


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--robot", default="puma560", help="puma560 or hp6 (default puma560)")
    args = parser.parse_args(argv)

    robot = load_robot(args.robot)
    train, val, test = split(make_dataset(robot), seed=0)
    model = LMN(100, seed=0, fitting="global", width_factor=3, ridge=1e-10).fit(train.x, train.theta)
    solver = HybridIK(model, robot)

    estimate_err = (robot.fk(model(test.x)) - test.x).norm(dim=-1)
    sol = solver.solve(test.x)                                   # test.x: [213, 3] positions
    print(f"model alone: median position error {estimate_err.median():.1e} m")
    print(f"refined: {int(sol.converged.sum())}/{len(test.x)} converged, max position error "
          f"{sol.pos_err.max():.1e} m")

    far = test.x[:1] + torch.tensor([[2.0, 0.0, 0.0]], dtype=test.x.dtype)   # 2 m outside the data
    print(f"a target 2 m outside the data: in_domain={bool(solver.solve(far).in_domain)}")
    assert bool(sol.converged.all()) and not bool(solver.solve(far).in_domain)


if __name__ == "__main__":
    main()
