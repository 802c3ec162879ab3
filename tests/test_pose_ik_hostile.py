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
from torchik.ik import LearnedIK, refine, refine_pose
from torchik.quantizers import KMeans
from torchik.robots import load_robot

URDF = Path(__file__).resolve().parents[1] / "urdf"


@pytest.fixture(scope="module")
def ur5():
    robot = load_robot(URDF / "ur5.urdf")
    solver = LearnedIK.fit(robot, n_samples=1500, seed=0, model=KMeans(128, max_iter=5, seed=0))
    theta = make_dataset(robot, sampling="joint", n=4, seed=3).theta
    return robot, solver, theta, robot.fk_pose(theta)


@pytest.fixture(scope="module")
def position_solver():
    robot = load_robot(URDF / "ur5.urdf")
    return LearnedIK.fit(robot, task="position", n_samples=1000, seed=0, model=KMeans(100, max_iter=5, seed=0))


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
@pytest.mark.parametrize("shape", [(4, 4, 3), (4, 3, 4), (4,), (), (4, 16)])
def test_wrong_target_shapes_are_refused(ur5, name, shape):
    _, solver, _, _ = ur5
    with pytest.raises(ValueError, match=r"\[\.\.\., 4, 4\]"):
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
    theta, valid = solver.solve_all(torch.zeros(0, 4, 4, dtype=torch.float64), max_solutions=3)
    assert theta.shape == (0, 3, 6) and valid.shape == (0, 3)
    assert solver(torch.zeros(2, 0, 4, 4, dtype=torch.float64)).shape == (2, 0, 6)
    assert position_solver.solve(torch.zeros(0, 3, dtype=torch.float64)).theta.shape == (0, 6)
    theta, ok = refine_pose(robot, torch.zeros(0, 6, dtype=torch.float64), torch.zeros(0, 4, 4, dtype=torch.float64))
    assert theta.shape == (0, 6) and ok.shape == (0,)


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
    with pytest.raises(ValueError, match="leading dimensions"):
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
    out, _ = refine_pose(robot, theta + 100.0, target, max_iter=0)
    assert torch.equal(out, torch.minimum(theta + 100.0, robot.joint_limits[:, 1]))


def test_refine_empty_batch():
    robot = load_robot("puma560")
    theta, ok = refine(robot, torch.zeros(0, 6, dtype=torch.float64), torch.zeros(0, 3, dtype=torch.float64))
    assert theta.shape == (0, 6) and ok.shape == (0,)


def test_bad_fit_and_solver_arguments(ur5):
    robot, solver, _, target = ur5
    with pytest.raises(ValueError, match="task"):
        LearnedIK.fit(robot, task="orientation")
    with pytest.raises(TypeError, match="seed"):
        LearnedIK.fit(robot, seed=1.5)
    with pytest.raises(TypeError, match="n_samples"):
        LearnedIK.fit(robot, n_samples=True)
    with pytest.raises(ValueError, match="n_samples"):
        LearnedIK.fit(robot, n_samples=10, model=KMeans(20))
    with pytest.raises(TypeError, match="robot"):
        LearnedIK.fit("ur5")
    with pytest.raises(TypeError, match="model"):
        LearnedIK.fit(robot, model=object())
    for bad in (0, -1, 2.0, True):
        with pytest.raises(ValueError, match="max_solutions"):
            solver.solve_all(target, max_solutions=bad)
    with pytest.raises(ValueError, match="prototypes must have shape"):
        LearnedIK(KMeans(4, seed=0).fit(torch.randn(20, 5, dtype=torch.float64)), robot, task="pose")
    with pytest.raises(ValueError, match="not fitted"):
        LearnedIK(KMeans(4), robot, task="pose")
    with pytest.raises(ValueError, match="task"):
        LearnedIK(KMeans(4, seed=0).fit(torch.randn(20, 15, dtype=torch.float64)), robot)


def test_position_task_on_a_urdf(position_solver):
    robot = position_solver.robot
    theta = make_dataset(robot, sampling="joint", n=20, seed=5).theta
    x = robot.fk(theta)
    sol = position_solver.solve(x)
    assert sol.converged.float().mean() >= 0.95
    assert (robot.fk(sol.theta[sol.converged]) - x[sol.converged]).norm(dim=-1).max() <= 1e-6
    with pytest.raises(ValueError, match=r"\[\.\.\., 3\]"):
        position_solver.solve(robot.fk_pose(theta))
