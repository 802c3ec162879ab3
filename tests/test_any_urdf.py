"""Robots without a closed form: joint-space data sets and trajectories for any serial-chain URDF (UR5)."""

import math
from pathlib import Path

import pytest
import torch

from torchik.data import JOINT_PATH, make_dataset, trajectory, trajectory_kinds
from torchik.robots import load_robot

UR5 = Path(__file__).resolve().parents[1] / "urdf" / "ur5.urdf"
# One branch: shoulder facing -x, elbow bent one way (theta3 > 0), wrist joints fixed.
RANGES = torch.tensor(
    [[-0.8, 0.8], [-1.3, -0.3], [0.5, 2.0], [-math.pi / 2, -math.pi / 2], [math.pi / 2, math.pi / 2], [0.0, 0.0]],
    dtype=torch.float64,
)
# Published standard DH of the UR5: (d, a, alpha) per link.
DH = ((0.089159, 0, math.pi / 2), (0, -0.425, 0), (0, -0.39225, 0), (0.10915, 0, math.pi / 2),
      (0.09465, 0, -math.pi / 2), (0.0823, 0, 0))


def dh_position(theta):
    t = torch.eye(4, dtype=torch.float64)
    for q, (d, a, alpha) in zip(theta.tolist(), DH):
        ct, st, ca, sa = math.cos(q), math.sin(q), math.cos(alpha), math.sin(alpha)
        t = t @ torch.tensor([[ct, -st * ca, st * sa, a * ct], [st, ct * ca, -ct * sa, a * st],
                              [0, sa, ca, d], [0, 0, 0, 1]], dtype=torch.float64)
    return t[:3, 3]


@pytest.fixture(scope="module")
def ur5():
    return load_robot(UR5)


def test_ur5_fk_matches_standard_dh(ur5):
    gen = torch.Generator().manual_seed(1)
    theta = (torch.rand(20, 6, generator=gen, dtype=torch.float64) - 0.5) * 2 * math.pi
    expected = torch.stack([dh_position(t) for t in theta])
    assert torch.allclose(ur5.fk(theta), expected, atol=1e-12)


def test_joint_dataset_respects_ranges_and_limits(ur5):
    data = make_dataset(ur5, n=500, seed=3, joint_ranges=RANGES)
    assert data.x.shape == (500, 3) and data.theta.shape == (500, 6)
    assert (data.theta >= RANGES[:, 0]).all() and (data.theta <= RANGES[:, 1]).all()
    assert torch.allclose(ur5.fk(data.theta), data.x)
    full = make_dataset(ur5, n=500, seed=3)
    assert (full.theta >= ur5.joint_limits[:, 0]).all() and (full.theta <= ur5.joint_limits[:, 1]).all()
    assert torch.equal(make_dataset(ur5, n=50, seed=3).theta, make_dataset(ur5, n=50, seed=3).theta)


def test_joint_path_lies_inside_ranges(ur5):
    assert trajectory_kinds(ur5) == (JOINT_PATH,)
    path = trajectory(ur5, JOINT_PATH, joint_ranges=RANGES, n=80)
    assert path.x.shape == (80, 3)
    assert (path.theta >= RANGES[:, 0] - 1e-12).all() and (path.theta <= RANGES[:, 1] + 1e-12).all()
    assert torch.allclose(path.theta[0], path.theta[-1])
    assert torch.allclose(ur5.fk(path.theta), path.x)


def test_bad_joint_ranges(ur5):
    with pytest.raises(ValueError, match=r"\[6, 2\]"):
        make_dataset(ur5, n=10, seed=0, joint_ranges=RANGES[:3])
    with pytest.raises(ValueError, match="lower <= upper"):
        trajectory(ur5, JOINT_PATH, joint_ranges=RANGES.flip(-1))
    with pytest.raises(ValueError, match="joint_path"):
        trajectory(ur5, "helix")
