"""The data the benchmarks share: UR5 joint-space samples (one IK branch, wrist held fixed, as in the README's
"Any URDF" example), for ``bench_scale.py`` and ``bench_kmeans.py``."""

from __future__ import annotations

import math

import torch

#: Joint ranges of the samples (rad): the shoulder, elbow and wrist-1 ranges of one IK branch, the rest fixed.
UR5_RANGES = ((-0.8, 0.8), (-1.3, -0.3), (0.5, 2.0), (-math.pi / 2, -math.pi / 2), (math.pi / 2, math.pi / 2),
              (0.0, 0.0))


def ur5_data(n: int, seed: int) -> tuple[torch.Tensor, torch.Tensor]:
    """``n`` UR5 samples drawn with ``seed``: end-effector positions ``x`` [n, 3] and joint angles ``theta`` [n, 6]."""
    from torchik.data import make_dataset
    from torchik.robots import load_robot

    ranges = torch.tensor(UR5_RANGES, dtype=torch.float64)
    data = make_dataset(load_robot("urdf/ur5.urdf"), sampling="joint", n=n, seed=seed, joint_ranges=ranges)
    return data.x, data.theta
