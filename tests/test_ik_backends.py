"""The two backends of the pose solver (compiled: numba; torch) implement one algorithm: same answers, same steps.

References come from outside the code under test: pytorch-kinematics' own forward kinematics of the parsed chain (to
1e-12), central finite differences of that forward kinematics for the Jacobian (linear rows dp/dθ, angular rows the
axial vector of dR/dθ Rᵀ), and forward kinematics deciding whether an answer reaches its target (position distance
and rotation angle). Each solver test runs on both backends; parity tests compare their answers.
"""

import atexit
import math
import os
import shutil
import stat
import subprocess
import sys
import sysconfig
import tempfile
from pathlib import Path

import pytest
import torch

from torchik.data import make_dataset
from torchik import _numba
from torchik.ik import IKSettings, PoseIK, refine_pose
from torchik.robots import load_robot

URDF = Path(__file__).resolve().parents[1] / "urdf"
ROOT = Path(__file__).resolve().parents[1]

POSE_TOL = POSE_ROT_TOL = 1e-6
needs_numba = pytest.mark.skipif(not _numba.ENV_ENABLED, reason="numba is not installed (the 'fast' extra)")
BACKENDS = ("compiled", "torch")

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


@pytest.fixture(params=BACKENDS)
def backend(request):
    """Runs a test on each backend."""
    if request.param == "compiled" and not _numba.ENV_ENABLED:
        pytest.skip("numba is not installed (the 'fast' extra)")
    return request.param


@needs_numba
@pytest.mark.parametrize("name", ["ur5", "iiwa14", "stanford"])
def test_compiled_kinematics_match_pytorch_kinematics(stanford, name):
    from torchik.ik import _compiled
    from torchik.ik.backends import compiled_arm

    robot = _robots(stanford)[name]
    g = torch.Generator().manual_seed(3)
    lo, hi = robot.joint_limits.unbind(-1)
    theta = lo + (hi - lo) * torch.rand(64, robot.dof, generator=g, dtype=torch.float64)
    theta[0] = 0.0 if name != "stanford" else theta[0]
    pose, jac = _compiled.fk_jacobian(theta.numpy(), compiled_arm(robot, IKSettings())[0])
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
def solvers(stanford, pose_ik_512):
    out = {name: pose_ik_512(name) for name in ("ur5", "iiwa14")}
    out["stanford"] = (stanford, PoseIK(stanford, prototypes=512, samples=4000, seed=0).fit())
    return out


@pytest.mark.parametrize("name", ["ur5", "iiwa14", "stanford"])
def test_solve_reaches_targets_on_both_backends(solvers, backend, name):
    robot, solver = solvers[name]
    solver.backend = backend
    theta = make_dataset(robot, sampling="joint", n=80, seed=31).theta
    target = _pk_pose(robot, theta)
    sol = solver.solve(target)
    assert sol.converged.float().mean() >= 0.95
    assert _reached(robot, sol.theta[sol.converged], target[sol.converged]).all()
    assert _within_limits(robot, sol.theta).all()
    assert torch.isfinite(sol.theta).all() and sol.in_domain.all()
    # the reported errors are those of the returned theta (recomputed here from pytorch-kinematics' FK)
    pose = _pk_pose(robot, sol.theta)
    assert torch.allclose(sol.pos_err, (pose[:, :3, 3] - target[:, :3, 3]).norm(dim=-1), atol=1e-9)
    assert torch.allclose(sol.rot_err, _angle(pose[:, :3, :3], target[:, :3, :3]), atol=1e-7)
    assert (sol.seeds >= 1).all() and (sol.iterations >= 0).all()
    # batch 1 takes the serial kernel, larger batches the parallel one (two threads, also under pytest-xdist's
    # one-thread workers): the same answers
    threads = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        sol = solver.solve(target)
    finally:
        torch.set_num_threads(threads)
    one = solver.solve(target[:3].reshape(3, 1, 4, 4))
    assert one.theta.shape == (3, 1, robot.dof)
    assert one.converged[:, 0].tolist() == sol.converged[:3].tolist()
    assert torch.allclose(one.theta[:, 0], sol.theta[:3], rtol=0, atol=1e-12)


@needs_numba
@pytest.mark.parametrize("name", ["ur5", "iiwa14", "stanford"])
def test_backends_return_the_same_branch(solvers, name):
    """Same targets, float64: the same answer (1e-5 rad), the same seed and the same step count on >= 99 %."""
    robot, solver = solvers[name]
    theta = make_dataset(robot, sampling="joint", n=300, seed=40).theta
    target = _pk_pose(robot, theta)
    answers = {}
    for backend in BACKENDS:
        solver.backend = backend
        answers[backend] = solver.solve(target)
    a, b = answers["compiled"], answers["torch"]
    same = (a.theta - b.theta).abs().amax(-1) <= 1e-5
    assert same.float().mean() >= 0.99
    assert (a.converged == b.converged).float().mean() >= 0.99
    assert (a.seeds == b.seeds).float().mean() >= 0.99
    assert (a.iterations == b.iterations).float().mean() >= 0.99
    assert torch.equal(a.in_domain, b.in_domain)


@needs_numba
def test_backends_take_the_same_steps(solvers):
    """From the same seeds the two refinements take the same steps (one LM written twice)."""
    robot, _ = solvers["stanford"]
    theta = make_dataset(robot, sampling="joint", n=40, seed=32).theta
    target = _pk_pose(robot, theta)
    seed = theta + 0.05 * torch.sin(torch.arange(40 * robot.dof, dtype=torch.float64)).reshape(40, robot.dof)
    answers = {b: refine_pose(robot, seed, target, max_iter=20, backend=b) for b in BACKENDS}
    for sol in answers.values():
        assert sol.converged.all() and _reached(robot, sol.theta, target).all()
    a, b = answers["compiled"], answers["torch"]
    assert torch.allclose(a.theta, b.theta, rtol=0, atol=1e-9)
    assert torch.equal(a.iterations, b.iterations)
    # a fixed number of steps without convergence: the iterates themselves agree
    short = {b: refine_pose(robot, seed, target, max_iter=2, tol=1e-15, rot_tol=1e-15, backend=b) for b in BACKENDS}
    assert torch.allclose(short["compiled"].theta, short["torch"].theta, rtol=0, atol=1e-10)


def _ur5_with_continuous_joints(tmp_path):
    text = (URDF / "ur5.urdf").read_text()
    for name in ("joint1", "joint4", "joint6"):
        head = f'<joint name="{name}" type="revolute">'
        start = text.index(head)
        limit = text.index("<limit", start)
        text = text[:start] + head.replace("revolute", "continuous") + text[start + len(head) : limit] + text[text.index("/>", limit) + 2 :]
    path = tmp_path / "ur5_continuous.urdf"
    path.write_text(text)
    return load_robot(path)


def test_refine_pose_wraps_seeds_across_the_seam(tmp_path, backend):
    """Targets just inside ±π on continuous joints, seeds just across the seam: the step must wrap, not clip."""
    robot = _ur5_with_continuous_joints(tmp_path)
    assert [robot.joint_types[i] for i in (0, 3, 5)] == ["continuous"] * 3
    n = 60
    theta = make_dataset(robot, sampling="joint", n=n, seed=41).theta
    side = torch.where(torch.arange(n) % 2 == 0, 1.0, -1.0).to(theta.dtype)
    theta[:, 0] = side * (math.pi - 0.02)
    theta[:, 5] = -side * (math.pi - 0.03)
    target = _pk_pose(robot, theta)
    seed = theta.clone()
    seed[:, 0] += side * 0.05  # across the seam: the same direction as theta[:, 0] - 2π sign
    seed[:, 5] -= side * 0.06
    # written on the other side of the seam: the nearest way to the target crosses ±π
    seed = robot.wrap(seed)
    assert (seed[:, 0] * theta[:, 0] < 0).all()
    sol = refine_pose(robot, seed, target, backend=backend)
    assert sol.converged.float().mean() >= 0.98
    assert _reached(robot, sol.theta[sol.converged], target[sol.converged]).all()
    # (-π, π], the convention of Robot.wrap
    assert ((sol.theta[:, [0, 3, 5]] > -math.pi) & (sol.theta[:, [0, 3, 5]] <= math.pi)).all()
    gap = sol.theta - theta
    assert gap.abs().amax(-1)[sol.converged].max() <= 1e-4


def test_prismatic_and_continuous_pose_targets(solvers, backend):
    robot, solver = solvers["stanford"]
    solver.backend = backend
    theta = make_dataset(robot, sampling="joint", n=40, seed=33).theta
    theta[:, 0] = torch.where(torch.arange(40) % 2 == 0, math.pi - 0.01, -math.pi + 0.01).to(theta.dtype)
    target = _pk_pose(robot, theta)
    sol = solver.solve(target)
    assert sol.converged.float().mean() >= 0.9
    assert _reached(robot, sol.theta[sol.converged], target[sol.converged]).all()
    assert _within_limits(robot, sol.theta).all()  # continuous j1 wrapped, the boom within 0.2-0.8 m
    # The boom length is the distance from the shoulder axis to the wrist centre: unique, so recovered exactly.
    assert torch.allclose(sol.theta[sol.converged, 2], theta[sol.converged, 2], atol=1e-6)


def test_solve_all_on_both_backends(solvers, backend):
    robot, solver = solvers["ur5"]
    solver.backend = backend
    theta = make_dataset(robot, sampling="joint", n=6, seed=34).theta
    target = _pk_pose(robot, theta)
    sol = solver.solve_all(target, max_solutions=8)
    sols, valid = sol.theta, sol.converged
    assert valid[:, 0].all()
    for i in range(6):
        mine = sols[i][valid[i]]
        assert _reached(robot, mine, target[i].expand(len(mine), 4, 4)).all()
        assert _within_limits(robot, mine).all()
        diff = (torch.remainder(mine[:, None] - mine[None] + math.pi, 2 * math.pi) - math.pi).abs().amax(-1)
        assert (diff + 10 * torch.eye(len(mine), dtype=diff.dtype) > 1e-3).all()


def _solve_all_with(solver, target, slots, *changes):
    """``solve_all`` once under each of ``changes`` (dicts of settings), the solver's settings restored after."""
    settings = solver.settings
    try:
        out = []
        for change in changes:
            solver.settings = settings.replace(**change)
            out.append(solver.solve_all(target, max_solutions=slots))
        return out
    finally:
        solver.settings = settings


def test_solve_all_branch_cap_ends_the_search(solvers, backend):
    """``branches``: a full pose's search stops once that many answers are found. The UR5's limits (±2π) exclude no
    answer, so with a cap of 2 (and no failure streak) each target keeps the first min(2, all) of the uncapped
    search's solutions, found from fewer seeds wherever there are more than 2: with the decoupled seeds (a set cap
    ends them too) and without."""
    robot, solver = solvers["ur5"]
    solver.backend = backend
    target = _pk_pose(robot, make_dataset(robot, sampling="joint", n=24, seed=45).theta)
    for decouple in (True, False):
        off = dict(fail_streak=0, decouple=decouple)
        every, two = _solve_all_with(solver, target, 8, dict(branches=1000, **off), dict(branches=2, **off))
        count = every.converged.sum(-1)
        assert (count > 2).sum() >= 12
        assert torch.equal(two.converged.sum(-1), count.clamp(max=2))
        for i in range(24):
            k = int(two.converged[i].sum())
            assert torch.allclose(two.theta[i, :k], every.theta[i, :k], rtol=0, atol=1e-12)
        more = count > 2
        assert (two.seeds[more, 0] < every.seeds[more, 0]).all() and (two.seeds[:, 0] <= every.seeds[:, 0]).all()


def test_solve_all_fail_streak_ends_only_an_even_count(solvers, backend):
    """A failure streak ends a search only while the answers found are even in number (a generic 6R pose has an even
    number of solutions; the UR5's limits exclude none, so answers and solutions agree). With a streak of 1 and no
    other stop (no cap, room for 16), a search that ends before the full one's end holds an even count; one that
    ends odd ran to its last seed and found what the full one finds. (The decoupling, which solves the UR5 in closed
    form, is off.)"""
    robot, solver = solvers["ur5"]
    solver.backend = backend
    target = _pk_pose(robot, make_dataset(robot, sampling="joint", n=60, seed=64).theta)
    weak = dict(branches=1000, wrist_flips=False, twin_radius=0.0, decouple=False)  # more searches end short
    every, short = _solve_all_with(solver, target, 16, dict(fail_streak=0, **weak), dict(fail_streak=1, **weak))
    count = short.converged.sum(-1)
    early = short.seeds[:, 0] < every.seeds[:, 0]
    assert early.sum() >= 10  # the streak ends many searches
    assert (count[early] % 2 == 0).all()
    odd = count % 2 == 1
    assert odd.sum() >= 1
    assert torch.equal(short.seeds[odd], every.seeds[odd]) and torch.equal(short.converged[odd], every.converged[odd])


def test_solve_all_skip_radius_skips_seeds_near_an_answer(solvers, backend):
    """``skip_radius``: a seed that starts within it of an answer found (every joint, modulo 2π) is not refined. At
    π or more every seed after the first answer starts within it (a wrapped difference is at most π): one solution,
    from the seeds up to the first converged one, whereas at 0 every seed is refined. (Twin seeds, which start near
    their answer by design, are never skipped: off here, like the decoupled seeds.)"""
    robot, solver = solvers["ur5"]
    solver.backend = backend
    target = _pk_pose(robot, make_dataset(robot, sampling="joint", n=12, seed=46).theta)
    off = dict(fail_streak=0, twin_radius=0.0, decouple=False)
    none, every = _solve_all_with(solver, target, 8, dict(skip_radius=0.0, **off), dict(skip_radius=4.0, **off))
    assert (every.converged.sum(-1) == 1).all() and (none.converged.sum(-1) > 1).all()
    assert (every.seeds[:, 0] < none.seeds[:, 0]).all()
    assert torch.allclose(every.theta[:, 0], none.theta[:, 0], rtol=0, atol=1e-12)  # the first answer is the same


def test_sibling_margin_keeps_siblings_just_beyond_the_limits():
    """``sibling_margin``: a sibling, moved by 2π into the limits where that lands inside, is kept when no joint lies
    more than the margin beyond its limits (PUMA 560, whose limits cut branches off). Every kept sibling reaches its
    prototype's pose."""
    from torchik.geometry import pose_feature
    from torchik.ik import tables

    robot = load_robot("puma560")
    g = torch.Generator().manual_seed(47)
    lo, hi = robot.joint_limits.unbind(-1)
    theta = lo + (hi - lo) * torch.rand(48, robot.dof, generator=g, dtype=torch.float64)
    feature = pose_feature(robot.fk_pose(theta), robot.reach)
    beyond = {}
    for margin in (0.0, 0.5):
        s = IKSettings(sibling_margin=margin, sibling_neighbours=0)
        t = tables.with_siblings(robot, tables.seed_tables(robot, feature, theta, theta[:0], s, 0), s)
        sib, ok = t.sibling[t.sibling_ok], t.sibling_ok
        pose = robot.fk_pose(t.theta)[:, None].expand(-1, ok.shape[1], 4, 4)[ok]
        assert torch.allclose(robot.fk_pose(sib), pose, atol=1e-6)
        beyond[margin] = torch.maximum(lo - sib, sib - hi).clamp_min(0.0).amax(-1)
    assert (beyond[0.0] == 0).all()
    assert (beyond[0.5] <= 0.5).all() and (beyond[0.5] > 0).sum() >= 5


def test_far_and_unreachable_targets(solvers, backend):
    robot, solver = solvers["ur5"]
    solver.backend = backend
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
    assert sol.seeds[2:4].tolist() == [0, 0]  # beyond the reach: not refined
    total = solver.settings.max_seeds + solver.settings.restarts
    assert sol.seeds[4:].tolist() == [total, total]


def test_non_rigid_targets_are_refused(solvers, backend):
    robot, solver = solvers["ur5"]
    solver.backend = backend
    target = _pk_pose(robot, make_dataset(robot, sampling="joint", n=2, seed=36).theta)
    bad = target.clone()
    bad[1, 0, 0] += 1e-3
    with pytest.raises(ValueError, match="rigid transforms.*orthonormalize"):
        solver.solve(bad)
    bad = target.clone()
    bad[0, 1, 3] = math.nan
    with pytest.raises(ValueError, match="NaN or inf"):
        solver.solve(bad)


def test_orthonormalize_repairs_rounded_poses(solvers):
    from torchik.geometry import orthonormalize

    robot, solver = solvers["ur5"]
    target = _pk_pose(robot, make_dataset(robot, sampling="joint", n=5, seed=43).theta)
    rounded = torch.round(target * 1e4) / 1e4
    with pytest.raises(ValueError, match="within"):
        solver.solve(rounded)
    fixed = orthonormalize(rounded)
    rot = fixed[:, :3, :3]
    assert torch.allclose(rot.transpose(-1, -2) @ rot, torch.eye(3, dtype=rot.dtype).expand(5, 3, 3), atol=1e-12)
    assert (torch.linalg.det(rot) > 0).all() and torch.equal(fixed[:, :3, 3], rounded[:, :3, 3])
    assert (fixed[:, :3, :3] - target[:, :3, :3]).abs().max() < 1e-3
    assert solver.solve(fixed).converged.all()


def test_refine_pose_keeps_autograd(solvers):
    """θ from refine_pose carries the gradient: for a converged 6-DOF answer dθ = J⁻¹ ξ (finite differences)."""
    robot, _ = solvers["ur5"]
    theta = make_dataset(robot, sampling="joint", n=3, seed=37).theta
    target = _pk_pose(robot, theta)
    seed = theta + 0.02
    leaf = target.clone().requires_grad_(True)
    out = refine_pose(robot, seed, leaf, tol=1e-14, rot_tol=1e-14, max_iter=12).theta
    assert out.requires_grad
    weights = torch.linspace(-1.0, 1.0, robot.dof, dtype=torch.float64)
    (out * weights).sum().backward()
    direction = torch.zeros(3, 4, 4, dtype=torch.float64)
    direction[:, :3, 3] = torch.tensor([0.3, -0.2, 0.5], dtype=torch.float64)
    eps = 1e-6
    with torch.no_grad():
        plus = refine_pose(robot, seed, target + eps * direction, tol=1e-14, rot_tol=1e-14, max_iter=12).theta
        minus = refine_pose(robot, seed, target - eps * direction, tol=1e-14, rot_tol=1e-14, max_iter=12).theta
    fd = ((plus - minus) / (2 * eps) * weights).sum()
    assert torch.allclose((leaf.grad * direction).sum(), fd, rtol=1e-5, atol=1e-7)
    plain = refine_pose(robot, seed, target, tol=1e-14, rot_tol=1e-14, max_iter=12).theta
    assert not plain.requires_grad and torch.allclose(plain, out.detach(), rtol=0, atol=1e-10)
    if _numba.ENV_ENABLED:
        with pytest.raises(ValueError, match="no autograd"):
            refine_pose(robot, seed, leaf, backend="compiled")


def test_forward_gradient_on_both_backends(solvers, backend):
    robot, solver = solvers["ur5"]
    solver.backend = backend
    theta = make_dataset(robot, sampling="joint", n=2, seed=38).theta
    target = _pk_pose(robot, theta).requires_grad_(True)
    out = solver(target)
    out.sum().backward()
    assert target.grad is not None and torch.isfinite(target.grad).all() and target.grad.abs().sum() > 0


def test_settings_are_constructor_arguments_and_travel(solvers, tmp_path):
    robot, _ = solvers["ur5"]
    with pytest.raises(ValueError, match="unknown setting"):
        PoseIK(robot, max_iterations=3)
    with pytest.raises(ValueError, match="max_iter must be >= 0"):
        PoseIK(robot, max_iter=-1)
    with pytest.raises(ValueError, match="stall_factor"):
        PoseIK(robot, stall_factor=2.0)
    with pytest.raises(TypeError, match="tol must be a number"):
        PoseIK(robot, tol="1e-6")
    with pytest.raises(ValueError, match="backend must be one of"):
        PoseIK(robot, backend="cuda")
    solver = PoseIK(robot, prototypes=64, samples=600, seed=0, max_iter=7, top_seeds=4, restarts=5).fit()
    assert solver.restarts_.shape == (5, robot.dof)
    solver.save(tmp_path / "s.pt")
    loaded = PoseIK.load(tmp_path / "s.pt", robot)
    assert loaded.settings == solver.settings and loaded.settings.max_iter == 7


def test_changed_settings_are_not_served_from_a_stale_cache(solvers, backend):
    """A solver whose settings change after a solve must use the new ones (the backend records are keyed by them)."""
    robot, solver = solvers["ur5"]
    solver.backend = backend
    target = _pk_pose(robot, make_dataset(robot, sampling="joint", n=10, seed=44).theta)
    before = solver.settings
    try:
        assert solver.solve(target).converged.all()
        solver.settings = before.replace(max_iter=0, restarts=before.restarts)
        sol = solver.solve(target)
        assert not sol.converged.any() and (sol.iterations == 0).all()
        solver.settings = before.replace(tol=10.0, rot_tol=10.0)
        assert solver.solve(target).converged.all() and (solver.solve(target).seeds == 1).all()
    finally:
        solver.settings = before


def test_backend_errors(solvers, monkeypatch):
    robot, solver = solvers["ur5"]
    monkeypatch.setattr(_numba, "ENV_ENABLED", False)
    with pytest.raises(ValueError, match=r"pip install 'torchik\[fast\]'"):
        solver.backend = "compiled"
    with pytest.raises(ValueError, match=r"torchik\[fast\]"):
        refine_pose(robot, torch.zeros(6, dtype=torch.float64), _pk_pose(robot, torch.zeros(1, 6, dtype=torch.float64)),
                    backend="compiled")


def test_library_works_without_numba():
    code = (
        "import sys; sys.modules['numba'] = None\n"
        "import torch\n"
        "from torchik import _numba\n"
        "from torchik.ik import PoseIK\n"
        "from torchik.robots import load_robot\n"
        "from torchik.data import make_dataset\n"
        "assert not _numba.AVAILABLE and not _numba.ENV_ENABLED\n"
        f"robot = load_robot({str(URDF / 'ur5.urdf')!r})\n"
        "solver = PoseIK(robot, prototypes=256, samples=2000, seed=0).fit()\n"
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


def _readable_by_others(path):
    """Whether a user outside the owner's group can read ``path`` (and enter every folder above it)."""
    path = Path(path).resolve()
    folders_open = all(p.stat().st_mode & stat.S_IXOTH for p in [path, *path.parents])
    return folders_open and bool(path.stat().st_mode & stat.S_IROTH)


def _link_file(src, dst):
    # A hard link needs no folder above the file to be open to others, only the file itself; a copy where it
    # is not (or across file systems), made readable.
    if os.stat(src).st_mode & stat.S_IROTH:
        try:
            os.link(src, dst)
            return
        except OSError:
            pass
    shutil.copy2(src, dst)
    os.chmod(dst, 0o555 if os.stat(src).st_mode & stat.S_IXUSR else 0o444)


def _link_tree(src, dst, skip=()):
    for folder, dirs, files in os.walk(src):
        rel = Path(folder).relative_to(src)
        dirs[:] = [d for d in dirs if d not in skip]
        (dst / rel).mkdir(parents=True, exist_ok=True)
        for name in files:
            _link_file(os.path.join(folder, name), dst / rel / name)


def _python_copy(dst):
    """This interpreter (its executable, shared library, standard library and site-packages) under ``dst``, in a
    form the user 'nobody' can run: the interpreter's own folder may be closed to it (a pyenv under /root)."""
    version = f"python{sys.version_info.major}.{sys.version_info.minor}"
    (dst / "bin").mkdir(parents=True)
    _link_file(Path(sys.base_prefix, "bin", version), dst / "bin" / version)
    if sysconfig.get_config_var("Py_ENABLE_SHARED"):
        (dst / "lib").mkdir()
        name = sysconfig.get_config_var("INSTSONAME")
        _link_file(Path(sysconfig.get_config_var("LIBDIR"), name), dst / "lib" / name)
    stdlib = Path(sysconfig.get_path("stdlib"))
    _link_tree(stdlib, dst / stdlib.relative_to(sys.base_prefix), skip=("site-packages", "test"))
    site = Path(sysconfig.get_path("purelib"))
    target = dst / stdlib.relative_to(sys.base_prefix) / "site-packages"
    if _readable_by_others(site):
        target.symlink_to(site, target_is_directory=True)
    else:
        _link_tree(site, target)
    for folder, dirs, _ in os.walk(dst, topdown=False):
        for d in dirs:
            if not os.path.islink(os.path.join(folder, d)):
                os.chmod(os.path.join(folder, d), 0o555)
    return dst / "bin" / version


def _read_only_copy(tmp_path):
    """A copy of the package, and of this interpreter, in a tree the unprivileged user 'nobody' can read but not
    write.

    The tree lives in the system's temporary folder, not in ``tmp_path``: pytest keeps its temporary folders
    closed to other users. It is removed when the test session ends.
    """
    if os.geteuid() != 0 or shutil.which("setpriv") is None:
        pytest.skip("needs root and setpriv to run as an unprivileged user (root can write anywhere)")
    if not _readable_by_others(tempfile.gettempdir()):
        pytest.skip(f"the temporary folder {tempfile.gettempdir()} is closed to other users")
    tree = Path(tempfile.mkdtemp(prefix="torchik-read-only-"))
    atexit.register(shutil.rmtree, tree, ignore_errors=True)
    shutil.copytree(ROOT / "torchik", tree / "torchik", ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copytree(URDF, tree / "urdf")
    for path in [*(tree / "torchik").rglob("*"), *(tree / "urdf").rglob("*")]:
        path.chmod(0o555 if path.is_dir() else 0o444)
    python = _python_copy(tree / "python")
    for path in (tree, tree / "torchik", tree / "urdf"):
        path.chmod(0o555)
    # The copy is what 'nobody' runs: this Python (not a system one found instead) and this tree's torchik.
    probe = "import importlib.util, sys; print(sys.version); print(importlib.util.find_spec('torchik').origin)"
    out = _run_as_nobody(tree, probe, {})
    assert out.returncode == 0, out.stderr
    assert out.stdout.splitlines() == [sys.version, str(tree / "torchik" / "__init__.py")], (python, out.stdout)
    return tree


def _run_as_nobody(tree, code, env):
    python = tree / "python" / "bin" / f"python{sys.version_info.major}.{sys.version_info.minor}"
    cmd = ["setpriv", "--reuid=65534", "--regid=65534", "--clear-groups", str(python), "-c", code]
    base = {k: v for k, v in os.environ.items() if k not in ("NUMBA_CACHE_DIR", "PYTHONPATH", "PYTHONHOME")}
    return subprocess.run(cmd, capture_output=True, text=True, cwd=tree, timeout=300,
                          env={**base, "HOME": str(tree), "PYTHONPATH": str(tree),
                               "LD_LIBRARY_PATH": str(tree / "python" / "lib"), **env})


def test_read_only_install_with_numba_off_never_imports_numba(tmp_path):
    tree = _read_only_copy(tmp_path)
    code = (
        "import sys, torch\n"
        "from torchik.ik import PoseIK\n"
        "from torchik.robots import load_robot\n"
        "robot = load_robot('urdf/ur5.urdf')\n"
        "solver = PoseIK(robot, prototypes=64, samples=600, seed=0).fit()\n"
        "t = robot.fk_pose(torch.full((3, 6), 0.4, dtype=torch.float64))\n"
        "print(int(solver.solve(t).converged.sum()), 'numba' in sys.modules)\n"
    )
    out = _run_as_nobody(tree, code, {"TORCHIK_NUMBA": "0"})
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["3", "False"]


@needs_numba
def test_read_only_install_compiles_in_memory(tmp_path):
    tree = _read_only_copy(tmp_path)
    code = (
        "import warnings, torch\n"
        "warnings.simplefilter('always')\n"
        "from torchik.ik import IKSettings, _compiled\n"
        "from torchik.ik.backends import compiled_arm\n"
        "from torchik.robots import load_robot\n"
        "robot = load_robot('urdf/ur5.urdf')\n"
        "pose, _ = _compiled.fk_jacobian(torch.zeros(2, 6, dtype=torch.float64).numpy(), compiled_arm(robot, IKSettings())[0])\n"
        "print(abs(pose - robot.fk_pose(torch.zeros(2, 6, dtype=torch.float64)).numpy()).max() < 1e-12)\n"
    )
    out = _run_as_nobody(tree, code, {})
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["True"]
    assert "compiled in memory" in out.stderr


def test_restarts_rescue_targets_the_prototypes_miss(solvers, backend):
    """Prototypes only at a corner of the joint box: their seeds rarely converge, the uniform restarts do."""
    robot, _ = solvers["ur5"]
    lo, _ = robot.joint_limits.unbind(-1)
    corner = (lo + 0.01)[None] + 1e-3 * torch.rand(32, robot.dof, generator=torch.Generator().manual_seed(0),
                                                     dtype=torch.float64)
    target = _pk_pose(robot, make_dataset(robot, sampling="joint", n=30, seed=39).theta)
    with_restarts = PoseIK(robot, prototypes=2, seed=0, backend=backend).fit(corner)
    sol = with_restarts.solve(target)
    assert sol.converged.float().mean() >= 0.9
    assert _reached(robot, sol.theta[sol.converged], target[sol.converged]).all()
    assert _within_limits(robot, sol.theta).all()
    alone = PoseIK(robot, prototypes=2, seed=0, backend=backend, restarts=0).fit(corner)
    assert alone.solve(target).converged.float().mean() <= 0.5
