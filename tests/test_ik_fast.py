"""The compiled pose-IK path (torchik.ik.fast, numba) and the NumPy/torch fallback that runs without it.

References come from outside the code under test: pytorch-kinematics' own forward kinematics of the parsed
chain (to 1e-12), central finite differences of that forward kinematics for the Jacobian (linear rows dp/dθ,
angular rows the axial vector of dR/dθ Rᵀ), and forward kinematics deciding whether an answer reaches its
target (position distance and rotation angle). Each solver test runs twice, on the compiled path and with
``fast.ENABLED`` switched off.
"""

import math
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from torchik.data import make_dataset
from torchik.ik import POSE_ROT_TOL, POSE_TOL, LearnedIK, fast, refine_pose
from torchik.quantizers import KMeans
from torchik.robots import load_robot

URDF = Path(__file__).resolve().parents[1] / "urdf"
ROOT = Path(__file__).resolve().parents[1]

needs_numba = pytest.mark.skipif(not fast.AVAILABLE, reason="numba is not installed (the 'fast' extra)")

# A Stanford-arm-like 6-DOF arm: continuous base joint, revolute shoulder, prismatic boom, a wrist whose
# axes are tilted off the frame axes, origins with rotations, and a fixed tool joint.
STANFORD = """<?xml version="1.0"?>
<robot name="stanford_like">
  <link name="base"/><link name="l1"/><link name="l2"/><link name="l3"/><link name="l4"/><link name="l5"/>
  <link name="l6"/><link name="tool"/>
  <joint name="j1" type="continuous"><parent link="base"/><child link="l1"/>
    <origin xyz="0 0 0.4"/><axis xyz="0 0 1"/></joint>
  <joint name="j2" type="revolute"><parent link="l1"/><child link="l2"/>
    <origin xyz="0 0.15 0" rpy="-1.5707963267948966 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-2.0" upper="2.0" effort="1" velocity="1"/></joint>
  <joint name="j3" type="prismatic"><parent link="l2"/><child link="l3"/>
    <origin xyz="0 0 0" rpy="1.5707963267948966 0 0"/><axis xyz="0 0 1"/>
    <limit lower="0.2" upper="0.8" effort="1" velocity="1"/></joint>
  <joint name="j4" type="revolute"><parent link="l3"/><child link="l4"/>
    <origin xyz="0 0 0.05"/><axis xyz="0 0.6 0.8"/><limit lower="-3.0" upper="3.0" effort="1" velocity="1"/></joint>
  <joint name="j5" type="revolute"><parent link="l4"/><child link="l5"/>
    <origin xyz="0 0 0" rpy="-1.5707963267948966 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-2.0" upper="2.0" effort="1" velocity="1"/></joint>
  <joint name="j6" type="revolute"><parent link="l5"/><child link="l6"/>
    <origin xyz="0 0 0" rpy="1.5707963267948966 0 0"/><axis xyz="0.6 0 0.8"/>
    <limit lower="-3.0" upper="3.0" effort="1" velocity="1"/></joint>
  <joint name="flange" type="fixed"><parent link="l6"/><child link="tool"/>
    <origin xyz="0.01 0 0.12" rpy="0.1 0.2 0.3"/></joint>
</robot>
"""


@pytest.fixture(scope="module")
def stanford(tmp_path_factory):
    path = tmp_path_factory.mktemp("fast") / "stanford.urdf"
    path.write_text(STANFORD)
    robot = load_robot(path)
    assert robot.joint_types == ("continuous", "revolute", "prismatic", "revolute", "revolute", "revolute")
    return robot


def _robots(stanford):
    return {"ur5": load_robot(URDF / "ur5.urdf"), "iiwa14": load_robot(URDF / "iiwa14.urdf"), "stanford": stanford}


def _angle(r_a, r_b):
    # ‖A − B‖_F = 2√2 sin(φ/2)
    return 2 * torch.asin(((r_a - r_b).flatten(-2).norm(dim=-1) / (2 * math.sqrt(2))).clamp(max=1.0))


def _pk_pose(robot, theta):
    """pytorch-kinematics' own forward kinematics of the robot's parsed chain."""
    return robot.chain.forward_kinematics(theta).get_matrix()


def _reached(robot, theta, target, tol=POSE_TOL, rot_tol=POSE_ROT_TOL):
    pose = _pk_pose(robot, theta)
    pos = (pose[..., :3, 3] - target[..., :3, 3]).norm(dim=-1)
    return (pos <= tol * 1.01) & (_angle(pose[..., :3, :3], target[..., :3, :3]) <= rot_tol * 1.01)


def _within_limits(robot, theta):
    lo, hi = robot.joint_limits.unbind(-1)
    return ((theta >= lo) & (theta <= hi)).all(dim=-1)


@pytest.fixture(params=["compiled", "fallback"])
def path(request, monkeypatch):
    """Runs a test on the compiled path and again with it switched off."""
    if request.param == "compiled":
        if not fast.AVAILABLE:
            pytest.skip("numba is not installed (the 'fast' extra)")
        monkeypatch.setattr(fast, "ENABLED", True)
    else:
        monkeypatch.setattr(fast, "ENABLED", False)
    return request.param


@needs_numba
@pytest.mark.parametrize("name", ["ur5", "iiwa14", "stanford"])
def test_compiled_kinematics_match_pytorch_kinematics(stanford, name):
    robot = _robots(stanford)[name]
    g = torch.Generator().manual_seed(3)
    lo, hi = robot.joint_limits.unbind(-1)
    theta = lo + (hi - lo) * torch.rand(64, robot.dof, generator=g, dtype=torch.float64)
    theta[0] = 0.0 if name != "stanford" else theta[0]
    pose, jac = fast.fk_jacobian(robot, theta.numpy())
    assert torch.allclose(torch.from_numpy(pose), _pk_pose(robot, theta), rtol=0, atol=1e-12)
    # Jacobian from central differences of pytorch-kinematics' FK: linear rows dp/dθ, angular rows the axial
    # vector of (dR/dθ) Rᵀ.
    eps = 1e-6
    ref = torch.empty(64, 6, robot.dof, dtype=torch.float64)
    rot = _pk_pose(robot, theta)[:, :3, :3]
    for j in range(robot.dof):
        step = torch.zeros(robot.dof, dtype=torch.float64)
        step[j] = eps
        d = (_pk_pose(robot, theta + step) - _pk_pose(robot, theta - step)) / (2 * eps)
        w = d[:, :3, :3] @ rot.transpose(-1, -2)
        ref[:, :3, j] = d[:, :3, 3]
        ref[:, 3:, j] = torch.stack([w[:, 2, 1], w[:, 0, 2], w[:, 1, 0]], dim=-1)
    assert torch.allclose(torch.from_numpy(jac), ref, rtol=0, atol=1e-8)


@pytest.fixture(scope="module")
def solvers(stanford):
    out = {}
    for name, robot in _robots(stanford).items():
        out[name] = (robot, LearnedIK.fit(robot, n_samples=4000, seed=0, model=KMeans(512, max_iter=10, seed=0)))
    return out


@pytest.mark.parametrize("name", ["ur5", "iiwa14", "stanford"])
def test_solve_reaches_targets_on_both_paths(solvers, path, name):
    robot, solver = solvers[name]
    theta = make_dataset(robot, sampling="joint", n=80, seed=31).theta
    target = _pk_pose(robot, theta)
    sol = solver.solve(target)
    assert sol.converged.float().mean() >= 0.95
    assert _reached(robot, sol.theta[sol.converged], target[sol.converged]).all()
    assert _within_limits(robot, sol.theta).all()
    assert torch.isfinite(sol.theta).all() and sol.in_domain.all()
    # batch 1 takes the serial kernel, larger batches the parallel one: the same answers
    one = solver.solve(target[:3].reshape(3, 1, 4, 4))
    assert one.theta.shape == (3, 1, robot.dof)
    assert one.converged[:, 0].tolist() == sol.converged[:3].tolist()


def test_paths_agree_on_the_same_seeds(solvers, monkeypatch):
    """From the same seeds the compiled and the NumPy refinements take the same steps."""
    robot, _ = solvers["ur5"]
    theta = make_dataset(robot, sampling="joint", n=40, seed=32).theta
    target = _pk_pose(robot, theta)
    seed = theta + 0.05 * torch.sin(torch.arange(40 * robot.dof, dtype=torch.float64)).reshape(40, robot.dof)
    answers = {}
    for enabled in ([True, False] if fast.AVAILABLE else [False]):
        monkeypatch.setattr(fast, "ENABLED", enabled)
        answers[enabled] = refine_pose(robot, seed, target, max_iter=20)
    for theta_out, ok in answers.values():
        assert ok.all() and _reached(robot, theta_out, target).all()
    if len(answers) == 2:
        assert torch.allclose(answers[True][0], answers[False][0], rtol=0, atol=1e-9)


def test_prismatic_and_continuous_pose_targets(solvers, path):
    robot, solver = solvers["stanford"]
    theta = make_dataset(robot, sampling="joint", n=40, seed=33).theta
    theta[:, 0] = torch.where(torch.arange(40) % 2 == 0, math.pi - 0.01, -math.pi + 0.01).to(theta.dtype)
    target = _pk_pose(robot, theta)
    sol = solver.solve(target)
    assert sol.converged.float().mean() >= 0.9
    assert _reached(robot, sol.theta[sol.converged], target[sol.converged]).all()
    assert _within_limits(robot, sol.theta).all()  # continuous j1 wrapped into [-π, π], the boom within 0.2-0.8 m
    # The boom length is the distance from the shoulder axis to the wrist centre: unique, so recovered exactly.
    assert torch.allclose(sol.theta[sol.converged, 2], theta[sol.converged, 2], atol=1e-6)


def test_solve_all_on_both_paths(solvers, path):
    robot, solver = solvers["ur5"]
    theta = make_dataset(robot, sampling="joint", n=6, seed=34).theta
    target = _pk_pose(robot, theta)
    sols, valid = solver.solve_all(target, max_solutions=8)
    assert valid[:, 0].all()
    for i in range(6):
        mine = sols[i][valid[i]]
        assert _reached(robot, mine, target[i].expand(len(mine), 4, 4)).all()
        assert _within_limits(robot, mine).all()
        diff = (torch.remainder(mine[:, None] - mine[None] + math.pi, 2 * math.pi) - math.pi).abs().amax(-1)
        assert (diff + 10 * torch.eye(len(mine), dtype=diff.dtype) > 1e-3).all()


def test_far_and_unreachable_targets(solvers, path):
    robot, solver = solvers["ur5"]
    theta = make_dataset(robot, sampling="joint", n=2, seed=35).theta
    target = _pk_pose(robot, theta)
    far = target.clone()
    far[:, :3, 3] += torch.tensor([5.0, -5.0, 5.0], dtype=far.dtype)
    # inside the reach bound (1.19 m, the sum of the origins) but beyond the arm: every seed is tried and fails
    near_far = target.clone()
    near_far[:, :3, 3] = torch.tensor([0.0, 0.0, 1.15], dtype=far.dtype)
    sol = solver.solve(torch.cat([target, far, near_far]))
    assert sol.converged.tolist() == [True, True, False, False, False, False]
    assert _within_limits(robot, sol.theta).all() and torch.isfinite(sol.theta).all()


def test_non_rigid_targets_are_refused_on_both_paths(solvers, path):
    robot, solver = solvers["ur5"]
    target = _pk_pose(robot, make_dataset(robot, sampling="joint", n=2, seed=36).theta)
    bad = target.clone()
    bad[1, 0, 0] += 1e-3
    with pytest.raises(ValueError, match="rigid transforms"):
        solver.solve(bad)
    bad = target.clone()
    bad[0, 1, 3] = math.nan
    with pytest.raises(ValueError, match="NaN or inf"):
        solver.solve(bad)


def test_refine_pose_keeps_autograd(solvers):
    """θ from refine_pose carries the gradient: for a converged 6-DOF answer dθ = J⁻¹ ξ (finite differences)."""
    robot, _ = solvers["ur5"]
    theta = make_dataset(robot, sampling="joint", n=3, seed=37).theta
    target = _pk_pose(robot, theta)
    seed = theta + 0.02
    leaf = target.clone().requires_grad_(True)
    out, ok = refine_pose(robot, seed, leaf, tol=1e-14, rot_tol=1e-14, max_iter=12)
    assert out.requires_grad
    weights = torch.linspace(-1.0, 1.0, robot.dof, dtype=torch.float64)
    (out * weights).sum().backward()
    # a displacement of the target along its position (rigid, so no projection is needed)
    direction = torch.zeros(3, 4, 4, dtype=torch.float64)
    direction[:, :3, 3] = torch.tensor([0.3, -0.2, 0.5], dtype=torch.float64)
    eps = 1e-6
    with torch.no_grad():
        plus, _ = refine_pose(robot, seed, target + eps * direction, tol=1e-14, rot_tol=1e-14, max_iter=12)
        minus, _ = refine_pose(robot, seed, target - eps * direction, tol=1e-14, rot_tol=1e-14, max_iter=12)
    fd = ((plus - minus) / (2 * eps) * weights).sum()
    assert torch.allclose((leaf.grad * direction).sum(), fd, rtol=1e-5, atol=1e-7)
    # without grad the same call returns a plain tensor with the same answer
    plain, _ = refine_pose(robot, seed, target, tol=1e-14, rot_tol=1e-14, max_iter=12)
    assert not plain.requires_grad and torch.allclose(plain, out.detach(), rtol=0, atol=1e-10)


def test_forward_gradient_on_the_compiled_path(solvers, path):
    robot, solver = solvers["ur5"]
    theta = make_dataset(robot, sampling="joint", n=2, seed=38).theta
    target = _pk_pose(robot, theta).requires_grad_(True)
    out = solver(target)
    out.sum().backward()
    assert target.grad is not None and torch.isfinite(target.grad).all() and target.grad.abs().sum() > 0


@pytest.mark.skipif(not fast.AVAILABLE, reason="checks the import without numba against the one with it")
def test_library_works_without_numba():
    code = (
        "import sys; sys.modules['numba'] = None\n"
        "import torch\n"
        "from torchik.ik import LearnedIK, fast\n"
        "from torchik.quantizers import KMeans\n"
        "from torchik.robots import load_robot\n"
        "from torchik.data import make_dataset\n"
        "assert not fast.AVAILABLE and not fast.ENABLED\n"
        f"robot = load_robot({str(URDF / 'ur5.urdf')!r})\n"
        "solver = LearnedIK.fit(robot, n_samples=2000, seed=0, model=KMeans(256, max_iter=5, seed=0))\n"
        "theta = make_dataset(robot, sampling='joint', n=20, seed=5).theta\n"
        "target = robot.fk_pose(theta)\n"
        "sol = solver.solve(target)\n"
        "err = (robot.fk_pose(sol.theta) - target)[sol.converged].abs().max()\n"
        "print(float(sol.converged.double().mean()), float(err))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert out.returncode == 0, out.stderr
    rate, err = map(float, out.stdout.split())
    assert rate >= 0.9 and err <= 1e-5


def test_restarts_rescue_targets_the_prototypes_miss(solvers, path):
    """One prototype at a corner of the joint box: its seed rarely converges, the fixed uniform restarts do."""
    robot, _ = solvers["ur5"]
    lo, _ = robot.joint_limits.unbind(-1)
    corner = (lo + 0.01)[None]
    quantizer = KMeans(1)
    quantizer.prototypes = torch.cat([torch.zeros(1, 9, dtype=torch.float64), corner * robot.reach / (2 * math.pi)], -1)
    solver = LearnedIK(quantizer, robot, task="pose", theta_scale=robot.reach / (2 * math.pi))
    target = _pk_pose(robot, make_dataset(robot, sampling="joint", n=30, seed=39).theta)
    with_restarts = solver.solve(target)
    assert with_restarts.converged.float().mean() >= 0.9
    assert _reached(robot, with_restarts.theta[with_restarts.converged], target[with_restarts.converged]).all()
    assert _within_limits(robot, with_restarts.theta).all()
    solver.restarts = solver.restarts[:0]
    solver._fast_cache = None
    alone = solver.solve(target)
    assert alone.converged.float().mean() <= 0.5
