"""Hostile input for the IK entry points: NaN/inf, wrong shapes and dtypes, empty batches, bad settings.

Every case must end in a ValueError/TypeError that names the function (never a raw RuntimeError or a
silent NaN), or in a finite answer.
"""

import math
from pathlib import Path

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from torchik.data import make_dataset
from torchik.ik import PoseIK, refine, refine_pose
from torchik.robots import load_robot

URDF = Path(__file__).resolve().parents[1] / "urdf"


@pytest.fixture(scope="module")
def ur5():
    robot = load_robot(URDF / "ur5.urdf")
    solver = PoseIK(robot, prototypes=128, samples=1500, seed=0).fit()
    theta = make_dataset(robot, sampling="joint", n=4, seed=3).theta
    return robot, solver, theta, robot.fk_pose(theta)


@pytest.fixture(scope="module")
def position_solver():
    robot = load_robot(URDF / "ur5.urdf")
    return PoseIK(robot, prototypes=100, samples=1000, seed=0).fit()


ENTRY_POINTS = ("solve", "solve_all", "forward")


def _call(solver, name, target):
    return solver(target) if name == "forward" else getattr(solver, name)(target)


@pytest.mark.parametrize("name", ENTRY_POINTS)
@pytest.mark.parametrize("value", [math.nan, math.inf, -math.inf])
def test_non_finite_targets_are_refused(ur5, name, value):
    _, solver, _, target = ur5
    bad = target.clone()
    bad[1, 0, 3] = value
    with pytest.raises(ValueError, match="NaN or inf"):
        _call(solver, name, bad)


@pytest.mark.parametrize("name", ENTRY_POINTS)
@pytest.mark.parametrize("shape", [(4, 4, 2), (4, 3, 4), (4,), (), (4, 16)])
def test_wrong_target_shapes_are_refused(ur5, name, shape):
    _, solver, _, _ = ur5
    with pytest.raises(ValueError, match=r"\[\.\.\., 4, 4\] \(or positions \[\.\.\., 3\]\)"):
        _call(solver, name, torch.zeros(shape, dtype=torch.float64))


@pytest.mark.parametrize("name", ENTRY_POINTS)
def test_wrong_target_types_are_refused(ur5, name):
    _, solver, _, target = ur5
    with pytest.raises(TypeError, match="floating-point"):
        _call(solver, name, target.long())
    with pytest.raises(TypeError, match="torch.Tensor"):
        _call(solver, name, target.tolist())


def test_empty_batches(ur5, position_solver):
    robot, solver, _, _ = ur5
    sol = solver.solve(torch.zeros(0, 4, 4, dtype=torch.float64))
    assert sol.theta.shape == (0, 6) and sol.converged.shape == (0,) and sol.in_domain.shape == (0,)
    all_ = solver.solve_all(torch.zeros(0, 4, 4, dtype=torch.float64), max_solutions=3)
    assert all_.theta.shape == (0, 3, 6) and all_.converged.shape == (0, 3) and all_.pos_err.shape == (0, 3)
    assert solver(torch.zeros(2, 0, 4, 4, dtype=torch.float64)).shape == (2, 0, 6)
    assert position_solver.solve(torch.zeros(0, 3, dtype=torch.float64)).theta.shape == (0, 6)
    sol = refine_pose(robot, torch.zeros(0, 6, dtype=torch.float64), torch.zeros(0, 4, 4, dtype=torch.float64))
    assert sol.theta.shape == (0, 6) and sol.converged.shape == (0,)


@settings(max_examples=25, deadline=None)
@given(scale=st.floats(min_value=-1e300, max_value=1e300, allow_nan=False), row=st.integers(0, 2))
def test_extreme_positions_give_finite_answers_within_limits(ur5, scale, row):
    robot, solver, _, target = ur5
    bad = target[:1].clone()
    bad[0, row, 3] = scale
    sol = solver.solve(bad)
    assert torch.isfinite(sol.theta).all()
    lo, hi = robot.joint_limits.unbind(-1)
    assert ((sol.theta >= lo) & (sol.theta <= hi)).all()
    if abs(scale) > 10.0:
        assert not sol.converged.any()


@settings(max_examples=25, deadline=None)
@given(value=st.floats(min_value=-1e300, max_value=1e300, allow_nan=False), row=st.integers(0, 3), col=st.integers(0, 2))
def test_non_rigid_targets_are_refused(ur5, value, row, col):
    _, solver, _, target = ur5
    bad = target[:1].clone()
    if abs(bad[0, row, col] - value) < 1e-3:
        value += 1.0
    bad[0, row, col] = value
    with pytest.raises(ValueError, match="rigid"):
        solver.solve(bad)


def test_refine_pose_bad_input(ur5):
    robot, _, theta, target = ur5
    with pytest.raises(ValueError, match="does not broadcast"):
        refine_pose(robot, theta[:3], target)
    with pytest.raises(ValueError, match="NaN or inf"):
        refine_pose(robot, theta.clone().fill_(math.nan), target)
    with pytest.raises(TypeError, match="floating-point"):
        refine_pose(robot, theta.int(), target)
    with pytest.raises(ValueError, match="max_iter"):
        refine_pose(robot, theta, target, max_iter=-1)
    with pytest.raises(TypeError, match="max_iter"):
        refine_pose(robot, theta, target, max_iter=2.5)
    for name in ("tol", "rot_tol"):
        for value in (0.0, -1.0, math.nan, math.inf):
            with pytest.raises(ValueError, match=name):
                refine_pose(robot, theta, target, **{name: value})
    with pytest.raises(ValueError, match="damping"):
        refine_pose(robot, theta, target, damping=math.nan)
    # A seed outside the limits is projected onto them first; max_iter=0 returns that projection.
    out = refine_pose(robot, theta + 100.0, target, max_iter=0).theta
    assert torch.equal(out, torch.minimum(theta + 100.0, robot.joint_limits[:, 1]))
    # one seed broadcast against every target
    assert refine_pose(robot, theta[0], target).theta.shape == theta.shape
    with pytest.raises(ValueError, match="unknown setting"):
        refine_pose(robot, theta, target, iterations=3)
    for dtype in (torch.float16, torch.bfloat16):
        with pytest.raises(TypeError, match="float32 or float64"):
            refine_pose(robot, theta.to(dtype), target.to(dtype))


def test_refine_empty_batch():
    robot = load_robot("puma560")
    sol = refine(robot, torch.zeros(0, 6, dtype=torch.float64), torch.zeros(0, 3, dtype=torch.float64))
    assert sol.theta.shape == (0, 6) and sol.converged.shape == (0,)


def test_bad_fit_and_solver_arguments(ur5):
    robot, solver, _, target = ur5
    with pytest.raises(ValueError, match="seed"):
        PoseIK(robot, seed=1.5)
    with pytest.raises(TypeError, match="samples"):
        PoseIK(robot, samples=True)
    with pytest.raises(ValueError, match="n_samples=10 should be >= prototypes=20"):
        PoseIK(robot, prototypes=20, samples=10).fit()
    with pytest.raises(ValueError, match="exceeds the limit"):
        PoseIK(robot, samples=10**12)
    with pytest.raises(TypeError, match="robot"):
        PoseIK("ur5")
    with pytest.raises(ValueError, match=r"theta must have shape \[N, 6\]"):
        PoseIK(robot, prototypes=4).fit(torch.zeros(20, 5, dtype=torch.float64))
    with pytest.raises(ValueError, match="NaN"):
        PoseIK(robot, prototypes=4).fit(torch.full((20, 6), math.nan, dtype=torch.float64))
    with pytest.raises(ValueError, match="not fitted"):
        PoseIK(robot).solve(target)
    for bad in (0, -1, 2.0, True):
        with pytest.raises(ValueError, match="max_solutions"):
            solver.solve_all(target, max_solutions=bad)
    for dtype in (torch.float16, torch.bfloat16):
        with pytest.raises(TypeError, match="float32 or float64"):
            solver.solve(target.to(dtype))


@pytest.mark.parametrize("mask, match", [
    ([1, 1, 1], r"shape \[6\]"),
    ([1, 1, 1, 0, 0, 0.5], "0 \\(free\\) or 1"),
    ([0, 0, 0, 0, 0, 0], "at least one"),
    ("abc", "mask"),
    (torch.ones(3, 6), "broadcast"),
])
def test_bad_masks_are_refused(ur5, mask, match):
    _, solver, _, target = ur5
    with pytest.raises((ValueError, TypeError), match=match):
        solver.solve(target, mask=mask)


def test_position_task_on_a_urdf(position_solver):
    robot = position_solver.robot
    theta = make_dataset(robot, sampling="joint", n=20, seed=5).theta
    x = robot.fk(theta)
    sol = position_solver.solve(x)
    assert sol.converged.float().mean() >= 0.95
    assert (robot.fk(sol.theta[sol.converged]) - x[sol.converged]).norm(dim=-1).max() <= 1e-6
    # the same as a pose target with the position mask
    pose = robot.fk_pose(theta)
    masked = position_solver.solve(pose, mask=[1, 1, 1, 0, 0, 0])
    assert masked.converged.float().mean() >= 0.95
    assert (robot.fk(masked.theta[masked.converged]) - x[masked.converged]).norm(dim=-1).max() <= 1e-6
