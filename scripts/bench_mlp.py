"""Benchmark: the study's MLP baseline (full-batch L-BFGS) against the MLP class default (Adam, cosine
schedule, 6000 epochs), on run 0's split of the study's data sets, in the same run.

Per robot and optimizer: the test MS (rad², the study's fixed test set), the fit time (wall clock, torch at one
thread, as the study fits it) and the epoch kept by validation early stopping; then the ratios L-BFGS / Adam
of both. Wall times depend on the machine's load; the two optimizers are timed one after the other in the same
process, so their ratio is the figure to read.

    python scripts/bench_mlp.py [--robots planar2r,puma560,hp6]
"""

from __future__ import annotations

import argparse
import time

import torch

from torchik import metrics
from torchik.models import MLP
from torchik.robots import BUILTIN_ROBOTS, load_robot
from torchik.study.config import StudyConfig
from torchik.study.registry import BASELINES
from torchik.study.splits import make_dataset, make_splits


def _fit(settings: dict, splits) -> tuple[float, float, int]:
    model = MLP(**settings, seed=0)
    start = time.perf_counter()
    model.fit(splits.train_x[0], splits.train_theta[0], val=(splits.val_x[0], splits.val_theta[0]))
    seconds = time.perf_counter() - start
    with torch.no_grad():
        ms = float(metrics.selection_metric(metrics.joint_mse(model(splits.test_x), splits.test_theta)))
    return ms, seconds, int(model.best_epoch_)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--robots", default=",".join(BUILTIN_ROBOTS))
    args = parser.parse_args()
    torch.set_num_threads(1)
    study = BASELINES["MLP"].settings(quick=False)
    print(f"study MLP baseline: {study}; class default: Adam, {MLP().epochs} epochs")
    print("| robot | Adam test MS | L-BFGS test MS | MS L-BFGS / Adam | Adam fit (s) | L-BFGS fit (s) | "
          "time L-BFGS / Adam | kept epoch Adam, L-BFGS |")
    print("|---|---|---|---|---|---|---|---|")
    for name in args.robots.split(","):
        cfg = StudyConfig(robot=name)
        dataset, fingerprint = make_dataset(load_robot(name), cfg)
        splits = make_splits(dataset, cfg.runs, cfg.seed, fingerprint)
        adam = _fit({}, splits)
        lbfgs = _fit(study, splits)
        print(f"| {name} | {adam[0]:.3e} | {lbfgs[0]:.3e} | {lbfgs[0] / adam[0]:.2f} | {adam[1]:.1f} | "
              f"{lbfgs[1]:.1f} | {lbfgs[1] / adam[1]:.2f} | {adam[2]}, {lbfgs[2]} |", flush=True)


if __name__ == "__main__":
    main()
