"""Tests of torchik.metrics against SciPy and formulas written here from the definitions."""

import math

import numpy as np
import pytest
import torch
from scipy.stats import ks_2samp

from torchik import metrics


def test_joint_mse_and_ms():
    g = torch.Generator().manual_seed(0)
    pred = torch.randn(50, 3, generator=g, dtype=torch.float64)
    true = torch.randn(50, 3, generator=g, dtype=torch.float64)
    expected = [sum((pred[t, k] - true[t, k]) ** 2 for t in range(50)) / 50 for k in range(3)]
    got = metrics.joint_mse(pred, true)
    assert got.dtype == torch.float64 and got.shape == (3,)
    assert torch.allclose(got, torch.tensor(expected, dtype=torch.float64))
    assert math.isclose(float(metrics.selection_metric(got)), sum(expected) / 3, rel_tol=1e-12)
    assert math.isclose(float(metrics.mse(pred, true)), sum(expected), rel_tol=1e-12)


def test_joint_mse_batched():
    pred, true = torch.randn(4, 20, 2), torch.randn(4, 20, 2)
    got = metrics.joint_mse(pred, true)
    assert got.shape == (4, 2)
    assert torch.allclose(got[2], metrics.joint_mse(pred[2], true[2]))


def test_joint_mse_shape_error():
    with pytest.raises(ValueError, match="equal shape"):
        metrics.joint_mse(torch.zeros(5, 2), torch.zeros(5, 3))


class _Planar:
    def fk(self, theta):
        t1, t2 = theta[..., 0], theta[..., 1]
        return torch.stack([torch.cos(t1) + torch.cos(t1 + t2), torch.sin(t1) + torch.sin(t1 + t2)], -1)


def test_trajectory_distance():
    robot = _Planar()
    theta = torch.rand(30, 2, dtype=torch.float64)
    x = robot.fk(theta)
    assert float(metrics.trajectory_distance(robot, theta, x)) == pytest.approx(0.0, abs=1e-15)
    shifted = x + torch.tensor([0.3, 0.4], dtype=torch.float64)
    assert float(metrics.trajectory_distance(robot, theta, shifted)) == pytest.approx(0.5)


def test_task_distance_shape_error():
    with pytest.raises(ValueError, match="equal shape"):
        metrics.task_distance(torch.zeros(4, 2), torch.zeros(4, 3))


def test_ks_matches_scipy():
    rng = np.random.default_rng(1)
    a, b = rng.normal(size=300), rng.normal(0.2, size=200)
    stat, p = metrics.ks_test(torch.from_numpy(a), torch.from_numpy(b).reshape(20, 10))
    ref = ks_2samp(a, b)
    assert stat == pytest.approx(ref.statistic) and p == pytest.approx(ref.pvalue)


def test_acf_against_formula():
    g = torch.Generator().manual_seed(3)
    e = torch.randn(200, generator=g, dtype=torch.float64).cumsum(0) * 0.1
    values, bound = metrics.acf(e, 15)
    n, mean = len(e), float(e.mean())
    c0 = sum((float(v) - mean) ** 2 for v in e)
    for k in range(16):
        ck = sum((float(e[t]) - mean) * (float(e[t + k]) - mean) for t in range(n - k))
        assert float(values[k]) == pytest.approx(ck / c0, rel=1e-10)
    assert float(values[0]) == 1.0
    assert bound == pytest.approx(1.96 / math.sqrt(200))


def test_acf_errors_and_constant():
    with pytest.raises(ValueError):
        metrics.acf(torch.zeros(10), 10)
    values, _ = metrics.acf(torch.ones(10), 3)
    assert values.tolist() == [1.0, 0.0, 0.0, 0.0]
