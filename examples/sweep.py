"""A small hyper-parameter sweep with the study's selection rule.

For each setting of an LMN (number of centres and width factor) the model is fitted on R re-splits of the
train/validation pool; the validation MSEs form the study's matrix ξ [settings, runs], and
``torchik.study.select`` picks the setting with the lowest mean (j*) and its best run (i*), which is then
measured once on the fixed test set.

Run:  python examples/sweep.py [--robot puma560] [--runs 3]
"""

from __future__ import annotations

import argparse
import itertools

import torch

from torchik.data import make_dataset, split
from torchik.metrics import joint_mse, mse, selection_metric
from torchik.models import LMN
from torchik.robots import load_robot
from torchik.study import select


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--robot", default="puma560", help="puma560 or hp6 (default puma560); on planar2r this grid's wider LMNs are rank deficient and warn")
    parser.add_argument("--runs", type=int, default=3, help="re-splits per setting (the study uses 10)")
    args = parser.parse_args(argv)

    robot = load_robot(args.robot)
    data = make_dataset(robot)
    grid = [dict(n_centers=q, width_factor=w) for q, w in itertools.product((25, 50), (1.0, 2.0, 3.0))]

    xi = torch.empty(len(grid), args.runs, dtype=torch.float64)
    fitted = {}
    for j, setting in enumerate(grid):
        for i in range(args.runs):
            train, val, _ = split(data, seed=0, run=i)         # the test set stays the same for every run
            model = LMN(**setting, fitting="global", ridge=1e-10, seed=i).fit(train.x, train.theta)
            xi[j, i] = mse(model(val.x), val.theta)
            fitted[j, i] = model

    j_star, i_star = select(xi)
    test = split(data, seed=0)[2]
    ms = selection_metric(joint_mse(fitted[j_star, i_star](test.x), test.theta))
    for j, setting in enumerate(grid):
        mark = "  <- selected" if j == j_star else ""
        print(f"{setting}: validation MSE {xi[j].mean():.3e} ± {xi[j].std():.1e}{mark}")
    print(f"selected {grid[j_star]} (run {i_star}): test MS {ms:.3e} rad²")


if __name__ == "__main__":
    main()
