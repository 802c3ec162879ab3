"""Hybrid IK: damped-least-squares refinement (refine) and the learned seed + refinement solver (HybridIK)."""

import math

import pytest
import torch

from torchik.data import make_dataset, split, trajectory
from torchik.ik import HybridIK, IKSolution, LearnedIK, refine
from torchik.robots import load_robot

ROBOTS = ("planar2r", "puma560", "hp6")


@pytest.fixture(scope="module", params=ROBOTS)
def robot_data(request):
    robot = load_robot(request.param)
    return robot, make_dataset(robot)


def _rotation_angle(r_a: torch.Tensor, r_b: torch.Tensor) -> torch.Tensor:
    # Angle of the relative rotation, from its trace: cos(angle) = (tr(Aᵀ B) - 1) / 2.
    trace = (r_a.transpose(-1, -2) @ r_b).diagonal(dim1=-2, dim2=-1).sum(-1)
    return torch.arccos(((trace - 1) / 2).clamp(-1, 1))


def test_refine_converges_from_perturbed_seeds(robot_data):
    robot, data = robot_data
    gen = torch.Generator().manual_seed(0)
    seed = data.theta + 0.05 * torch.randn(data.theta.shape, generator=gen, dtype=data.theta.dtype)
    sol = refine(robot, seed, data.x, tol=1e-9)
    theta, converged = sol.theta, sol.converged
    assert converged.all()
    error = (robot.fk(theta) - data.x).norm(dim=-1)
    assert error.max() < 1e-9
    if robot.orientation is not None:
        assert _rotation_angle(robot.fk_pose(theta)[..., :3, :3], robot.orientation).max() < 1e-6


def test_refine_keeps_batch_shape_and_dtype():
    robot = load_robot("puma560")
    data = make_dataset(robot)
    theta0 = (data.theta[:12] + 0.02).reshape(3, 4, 6).float()
    sol = refine(robot, theta0, data.x[:12].reshape(3, 4, 3).float(), tol=1e-4, rot_tol=1e-4)
    theta, converged = sol.theta, sol.converged
    assert theta.shape == (3, 4, 6) and theta.dtype == torch.float32
    assert converged.shape == (3, 4) and converged.all()


def test_refine_bad_input():
    robot = load_robot("puma560")
    x = torch.zeros(5, 3, dtype=torch.float64)
    with pytest.raises(ValueError, match=r"\[\.\.\., 6\]"):
        refine(robot, torch.zeros(5, 5, dtype=torch.float64), x)
    with pytest.raises(ValueError, match=r"\[\.\.\., 3\]"):
        refine(robot, torch.zeros(5, 6, dtype=torch.float64), torch.zeros(5, 2, dtype=torch.float64))
    with pytest.raises(ValueError, match="NaN"):
        refine(robot, torch.zeros(5, 6, dtype=torch.float64), x.clone().fill_(math.nan))
    with pytest.raises(ValueError, match="leading"):
        refine(robot, torch.zeros(4, 6, dtype=torch.float64), x)


@pytest.fixture(scope="module", params=ROBOTS)
def learned(request):
    rbfn = pytest.importorskip("torchik.models.rbfn")
    robot = load_robot(request.param)
    train, _, test = split(make_dataset(robot), seed=0)
    model = rbfn.RBFN(40, seed=0).fit(train.x, train.theta)
    return robot, HybridIK(model, robot), test


def test_learned_ik_reaches_1e6_on_in_grid_targets(learned):
    robot, solver, test = learned
    sol = solver.solve(test.x)
    assert sol.in_domain.all()
    assert sol.converged.all()
    assert (robot.fk(sol.theta) - test.x).norm(dim=-1).max() < 1e-6


def test_learned_ik_trajectories_are_in_domain(learned):
    robot, solver, _ = learned
    kinds = ("circle", "spiral") if robot.name == "planar2r" else ("helix", "sine")
    for kind in kinds:
        path = trajectory(robot, kind)
        sol = solver.solve(path.x)
        assert sol.in_domain.all(), kind
        assert (robot.fk(sol.theta) - path.x).norm(dim=-1).max() < 1e-6, kind


def test_learned_ik_flags_out_of_domain_targets(learned):
    robot, solver, test = learned
    far = test.x[:5] + 5.0  # metres away from every training sample
    sol = solver.solve(torch.cat([test.x[:3], far]))
    assert sol.in_domain.tolist() == [True] * 3 + [False] * 5
    assert torch.isnan(sol.theta[3:]).all() and not sol.converged[3:].any()
    assert torch.isfinite(sol.theta[:3]).all() and sol.converged[:3].all()


def test_learned_ik_rejects_mismatched_model():
    rbfn = pytest.importorskip("torchik.models.rbfn")
    planar = load_robot("planar2r")
    data = make_dataset(planar)
    model = rbfn.RBFN(5, seed=0).fit(data.x, data.theta)
    with pytest.raises(ValueError, match="needs 3 -> 6"):
        HybridIK(model, load_robot("puma560"))
    with pytest.raises(TypeError):
        HybridIK(object(), planar)


def test_refine_max_iter_zero_returns_the_seed():
    # max_iter=0 used to write the working set back into the tensor it aliased (an in-place error).
    robot = load_robot("puma560")
    data = make_dataset(robot)
    seed = data.theta[:4] + 0.01
    sol = refine(robot, seed, data.x[:4], max_iter=0)
    theta, converged = sol.theta, sol.converged
    assert torch.equal(theta, seed) and not converged.any()
    sol = refine(robot, data.theta[:4], data.x[:4], max_iter=0, tol=1e-6, rot_tol=1e-6)
    exact, ok = sol.theta, sol.converged
    assert ok.all() and torch.equal(exact, data.theta[:4])


def test_learned_ik_max_iter_zero_answers_the_model_estimate():
    rbfn = pytest.importorskip("torchik.models.rbfn")
    robot = load_robot("puma560")
    train, _, test = split(make_dataset(robot), seed=0)
    model = rbfn.RBFN(20, seed=0).fit(train.x, train.theta)
    sol = HybridIK(model, robot, max_iter=0).solve(test.x[:5])
    assert torch.allclose(sol.theta, model(test.x[:5]))


def test_refine_unbounded_step_and_bad_orientation():
    robot = load_robot("puma560")
    data = make_dataset(robot)
    sol = refine(robot, data.theta[:5] + 0.05, data.x[:5], max_step=math.inf)
    theta, ok = sol.theta, sol.converged
    assert torch.isfinite(theta).all() and ok.all()
    bad = torch.full((3, 3), math.nan, dtype=torch.float64)
    with pytest.raises(ValueError, match="orientation"):
        refine(robot, data.theta[:5], data.x[:5], orientation=bad)
    with pytest.raises(ValueError, match="max_step"):
        refine(robot, data.theta[:5], data.x[:5], max_step=math.nan)
    with pytest.raises(ValueError, match="damping"):
        refine(robot, data.theta[:5], data.x[:5], damping=math.inf)
    with pytest.raises(TypeError, match="floating-point"):
        refine(robot, data.theta[:5].long(), data.x[:5])


def test_refine_reports_errors_and_iterations():
    robot = load_robot("puma560")
    data = make_dataset(robot)
    sol = refine(robot, data.theta[:6] + 0.03, data.x[:6])
    assert isinstance(sol, IKSolution)
    # errors of the returned theta, recomputed here from forward kinematics
    pos = (robot.fk(sol.theta) - data.x[:6]).norm(dim=-1)
    assert torch.allclose(sol.pos_err, pos, atol=1e-15)
    assert torch.allclose(sol.rot_err, _rotation_angle(robot.fk_pose(sol.theta)[..., :3, :3], robot.orientation), atol=1e-7)
    assert (sol.iterations >= 1).all() and (sol.iterations <= 20).all()
    assert sol.seeds.eq(1).all() and sol.in_domain.all()


def test_hybrid_solution_fields_and_deprecated_alias():
    rbfn = pytest.importorskip("torchik.models.rbfn")
    robot = load_robot("puma560")
    train, _, test = split(make_dataset(robot), seed=0)
    model = rbfn.RBFN(20, seed=0).fit(train.x, train.theta)
    sol = HybridIK(model, robot).solve(test.x[:4].reshape(2, 2, 3))
    assert sol.theta.shape == (2, 2, 6)
    for field in ("converged", "in_domain", "pos_err", "rot_err", "iterations", "seeds"):
        assert getattr(sol, field).shape == (2, 2), field
    assert (sol.pos_err <= 1e-9).all()
    with pytest.warns(DeprecationWarning, match="HybridIK"):
        old = LearnedIK(model, robot)
    assert isinstance(old, HybridIK)


def test_hybrid_forward_gradient_matches_finite_differences():
    rbfn = pytest.importorskip("torchik.models.rbfn")
    robot = load_robot("puma560")
    train, _, test = split(make_dataset(robot), seed=0)
    solver = HybridIK(RBFN_fit(rbfn, train), robot)
    x = test.x[:1].clone().requires_grad_(True)
    theta = solver(x)
    theta[0, 0].backward()
    eps = 1e-6
    fd = []
    for i in range(3):
        d = torch.zeros_like(test.x[:1])
        d[0, i] = eps
        fd.append((solver.solve(test.x[:1] + d).theta[0, 0] - solver.solve(test.x[:1] - d).theta[0, 0]) / (2 * eps))
    assert torch.allclose(x.grad[0], torch.stack(fd), atol=1e-5)


def RBFN_fit(rbfn, train):
    return rbfn.RBFN(40, seed=0).fit(train.x, train.theta)
