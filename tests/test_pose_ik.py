"""Pose IK for real arms: PoseIK fit / solve / solve_all / forward / save-load on the UR5 and a 7-DOF arm.

References are written here from the definitions: forward kinematics decides whether a target is reached
(position distance, and the rotation angle from ‖R − R*‖_F = 2√2 sin(φ/2)); limits and distinctness are
checked joint by joint, modulo 2π for angular joints.
"""

import math
from pathlib import Path

import pytest
import torch

from torchik.data import make_dataset
from torchik.ik import IKSolution, PoseIK, refine_pose
from torchik.robots import load_robot

POSE_TOL = POSE_ROT_TOL = 1e-6
URDF = Path(__file__).resolve().parents[1] / "urdf"
ARMS = ("ur5", "iiwa14")


def _angle(r_a: torch.Tensor, r_b: torch.Tensor) -> torch.Tensor:
    # ‖A − B‖_F = 2√2 sin(φ/2), accurate for small φ (unlike the arc cosine of the trace).
    return 2 * torch.asin(((r_a - r_b).flatten(-2).norm(dim=-1) / (2 * math.sqrt(2))).clamp(max=1.0))


def _reached(robot, theta, target, tol=POSE_TOL, rot_tol=POSE_ROT_TOL):
    pose = robot.fk_pose(theta)
    pos = (pose[..., :3, 3] - target[..., :3, 3]).norm(dim=-1)
    return (pos <= tol * 1.01) & (_angle(pose[..., :3, :3], target[..., :3, :3]) <= rot_tol * 1.01)


def _within_limits(robot, theta):
    lo, hi = robot.joint_limits.unbind(-1)
    return ((theta >= lo) & (theta <= hi)).all(dim=-1)


def _random_poses(robot, n, seed):
    theta = make_dataset(robot, sampling="joint", n=n, seed=seed).theta
    return theta, robot.fk_pose(theta)


@pytest.fixture(scope="module", params=ARMS)
def arm(request, pose_ik_512):
    # A small seed model keeps the test fast (the one the other pose-IK tests share); the benchmark measures the
    # default one.
    return pose_ik_512(request.param)


def test_solve_reaches_random_poses_within_limits(arm):
    robot, solver = arm
    _, target = _random_poses(robot, 60, seed=11)
    sol = solver.solve(target)
    assert sol.theta.shape == (60, robot.dof) and sol.converged.shape == (60,) and sol.in_domain.shape == (60,)
    assert sol.converged.float().mean() >= 0.95
    assert _reached(robot, sol.theta[sol.converged], target[sol.converged]).all()
    assert _within_limits(robot, sol.theta).all()
    assert sol.in_domain.all()


def test_solve_keeps_batch_shape_and_float32(arm):
    robot, solver = arm
    _, target = _random_poses(robot, 6, seed=12)
    sol = solver.solve(target.reshape(2, 3, 4, 4))
    assert sol.theta.shape == (2, 3, robot.dof) and sol.converged.shape == (2, 3)
    sol32 = PoseIK(robot, prototypes=64, samples=600, seed=0).fit()
    out = sol32.solve(target[:2].float())
    assert out.theta.dtype == torch.float32 and _within_limits(robot, out.theta.double()).all()


def test_far_poses_are_not_converged(arm):
    robot, solver = arm
    _, target = _random_poses(robot, 3, seed=13)
    far = target.clone()
    far[:, :3, 3] += torch.tensor([5.0, -5.0, 5.0], dtype=far.dtype)
    sol = solver.solve(torch.cat([target, far]))
    assert sol.converged[3:].tolist() == [False] * 3
    assert not sol.in_domain[3:].any()
    assert torch.isfinite(sol.theta).all() and _within_limits(robot, sol.theta).all()


def test_solve_all_distinct_valid_and_finds_the_sampled_branch(arm):
    robot, solver = arm
    theta_true, target = _random_poses(robot, 20, seed=14)
    sol = solver.solve_all(target, max_solutions=8)
    assert isinstance(sol, IKSolution)
    theta, valid = sol.theta, sol.converged
    assert sol.pos_err.shape == sol.rot_err.shape == sol.iterations.shape == (20, 8)
    assert (sol.pos_err[valid] <= POSE_TOL).all() and (sol.rot_err[valid] <= POSE_ROT_TOL).all()
    assert theta.shape == (20, 8, robot.dof) and valid.shape == (20, 8)
    assert valid[:, 0].all()
    assert _reached(robot, theta[valid], target[:, None].expand(-1, 8, -1, -1)[valid]).all()
    assert _within_limits(robot, theta[valid]).all()
    assert torch.isnan(theta[~valid]).all()
    # Valid slots come first, and any two valid solutions differ by more than 1e-3 rad in some joint mod 2π.
    assert (valid[:, :-1] | ~valid[:, 1:]).all()
    diff = theta[:, :, None] - theta[:, None, :]
    diff = (torch.remainder(diff + math.pi, 2 * math.pi) - math.pi).abs().amax(dim=-1)
    pair = valid[:, :, None] & valid[:, None, :] & ~torch.eye(8, dtype=torch.bool)
    assert (diff[pair] > 1e-3).all()
    if robot.dof == 6:
        # The branch the target was sampled on is one of the (finitely many) solutions.
        gap = theta_true[:, None] - theta
        gap = (torch.remainder(gap + math.pi, 2 * math.pi) - math.pi).abs().amax(dim=-1)
        found = (gap.nan_to_num(math.inf) < 1e-4).any(dim=-1)
        assert found.float().mean() >= 0.9
        assert valid.sum(dim=-1).float().mean() >= 4


def test_save_load_round_trip(arm, tmp_path):
    robot, solver = arm
    _, target = _random_poses(robot, 10, seed=15)
    path = tmp_path / "solver.pt"
    solver.save(path)
    loaded = PoseIK.load(path, robot)
    a, b = solver.solve(target), loaded.solve(target)
    assert torch.equal(a.theta, b.theta) and torch.equal(a.converged, b.converged)
    assert torch.equal(loaded.feature_, solver.feature_) and loaded.settings == solver.settings
    other = load_robot(URDF / ("iiwa14.urdf" if robot.dof == 6 else "ur5.urdf"))
    with pytest.raises(ValueError, match="another arm"):
        PoseIK.load(path, other)
    with pytest.raises(ValueError, match="exists"):
        solver.save(path)
    solver.save(path, overwrite=True)
    garbage = tmp_path / "garbage.pt"
    garbage.write_bytes(b"not a torch file")
    with pytest.raises(ValueError, match="cannot read"):
        PoseIK.load(garbage, robot)
    torch.save({"format": "something else"}, tmp_path / "foreign.pt")
    with pytest.raises(ValueError, match="not a solver"):
        PoseIK.load(tmp_path / "foreign.pt", robot)


def _skew(w):
    z = torch.zeros_like(w[..., 0])
    return torch.stack(
        [z, -w[..., 2], w[..., 1], w[..., 2], z, -w[..., 0], -w[..., 1], w[..., 0], z], dim=-1
    ).reshape(*w.shape[:-1], 3, 3)


def _moved(target, dp, dw, eps):
    out = target.clone()
    out[..., :3, :3] = torch.linalg.matrix_exp(eps * _skew(dw)) @ target[..., :3, :3]
    out[..., :3, 3] = target[..., :3, 3] + eps * dp
    return out


def test_gradient_matches_finite_differences(arm):
    robot, solver = arm
    _, target = _random_poses(robot, 4, seed=16)
    gen = torch.Generator().manual_seed(0)
    weights = torch.randn(4, robot.dof, generator=gen, dtype=target.dtype)
    dp = torch.randn(4, 3, generator=gen, dtype=target.dtype)
    dw = torch.randn(4, 3, generator=gen, dtype=target.dtype)
    leaf = target.clone().requires_grad_(True)
    theta = solver(leaf)
    (theta * weights).sum().backward()
    # Directional derivative of the loss along the target motion dT = ([dw]x R, dp).
    d_target = torch.zeros_like(target)
    d_target[..., :3, :3] = _skew(dw) @ target[..., :3, :3]
    d_target[..., :3, 3] = dp
    predicted = (leaf.grad * d_target).sum(dim=(-2, -1))
    eps = 1e-6
    theta0 = theta.detach()
    plus = refine_pose(robot, theta0, _moved(target, dp, dw, eps), tol=1e-13, rot_tol=1e-13, max_iter=20).theta
    minus = refine_pose(robot, theta0, _moved(target, dp, dw, -eps), tol=1e-13, rot_tol=1e-13, max_iter=20).theta
    fd = ((plus - minus) * weights).sum(dim=-1) / (2 * eps)
    assert torch.allclose(predicted, fd, rtol=1e-4, atol=1e-6)
    # A wrong adjoint (for example R transposed, or the rotation part dropped) misses by far more.
    assert (fd.abs() > 1e-3).all()


def test_solver_follows_input_device(device):
    robot = load_robot(URDF / "ur5.urdf")
    solver = PoseIK(robot, prototypes=256, samples=2000, seed=0, backend="torch").fit().to(device)
    _, target = _random_poses(robot, 5, seed=17)
    for dtype in (torch.float32, torch.float64):
        sol = solver.solve(target.to(device, dtype))
        assert all(f.device.type == device.type for f in sol if f is not None)  # clearance: None
        assert sol.theta.dtype == dtype and sol.pos_err.dtype == dtype
        assert sol.converged.float().mean() >= 0.8
        all_ = solver.solve_all(target.to(device, dtype), max_solutions=4)
        assert all(f.device.type == device.type for f in all_ if f is not None)


def _ur5_with_continuous_joints(tmp_path):
    # The UR5 with its first and last joints continuous (no limits: sampled and wrapped in [-pi, pi)).
    text = (URDF / "ur5.urdf").read_text()
    for name in ("joint1", "joint6"):
        head = f'<joint name="{name}" type="revolute">'
        start = text.index(head)
        limit = text.index("<limit", start)
        text = text[:start] + head.replace("revolute", "continuous") + text[start + len(head) : limit] + text[text.index("/>", limit) + 2 :]
    path = tmp_path / "ur5_continuous.urdf"
    path.write_text(text)
    return load_robot(path)


def test_continuous_joints_wrap(tmp_path):
    robot = _ur5_with_continuous_joints(tmp_path)
    assert robot.joint_types[0] == robot.joint_types[5] == "continuous"
    solver = PoseIK(robot, prototypes=512, samples=4000, seed=0).fit()
    theta = make_dataset(robot, sampling="joint", n=20, seed=21).theta
    # Targets whose first joint sits just inside +-pi: a solver that does not wrap steps out of (-pi, pi].
    theta[:, 0] = torch.where(torch.arange(20) % 2 == 0, math.pi - 0.01, -math.pi + 0.01).to(theta.dtype)
    target = robot.fk_pose(theta)
    sol = solver.solve(target)
    assert sol.converged.float().mean() >= 0.9
    assert _reached(robot, sol.theta[sol.converged], target[sol.converged]).all()
    assert ((sol.theta[:, [0, 5]] >= -math.pi) & (sol.theta[:, [0, 5]] <= math.pi)).all()
    assert _within_limits(robot, sol.theta).all()


SCARA = """<?xml version="1.0"?>
<robot name="scara">
  <link name="base"/><link name="a"/><link name="b"/><link name="c"/><link name="tip"/>
  <joint name="shoulder" type="revolute"><parent link="base"/><child link="a"/>
    <origin xyz="0 0 0.4"/><axis xyz="0 0 1"/><limit lower="-2.0" upper="2.0" effort="1" velocity="1"/></joint>
  <joint name="elbow" type="revolute"><parent link="a"/><child link="b"/>
    <origin xyz="0.3 0 0"/><axis xyz="0 0 1"/><limit lower="-2.5" upper="2.5" effort="1" velocity="1"/></joint>
  <joint name="quill" type="prismatic"><parent link="b"/><child link="c"/>
    <origin xyz="0.25 0 0"/><axis xyz="0 0 -1"/><limit lower="0.0" upper="0.3" effort="1" velocity="1"/></joint>
  <joint name="flange" type="fixed"><parent link="c"/><child link="tip"/><origin xyz="0 0 -0.05"/></joint>
</robot>
"""


def test_prismatic_joint_position_task(tmp_path):
    path = tmp_path / "scara.urdf"
    path.write_text(SCARA)
    robot = load_robot(path)
    assert robot.joint_types == ("revolute", "revolute", "prismatic")
    solver = PoseIK(robot, prototypes=200, samples=2000, seed=0).fit()
    theta = make_dataset(robot, sampling="joint", n=30, seed=22).theta
    # Reference FK from the SCARA's geometry: planar 2R in x, y; the quill moves the tip down from z = 0.35.
    x = torch.stack(
        [
            0.3 * torch.cos(theta[:, 0]) + 0.25 * torch.cos(theta[:, 0] + theta[:, 1]),
            0.3 * torch.sin(theta[:, 0]) + 0.25 * torch.sin(theta[:, 0] + theta[:, 1]),
            0.35 - theta[:, 2],
        ],
        dim=-1,
    )
    assert torch.allclose(robot.fk(theta), x, atol=1e-12)
    sol = solver.solve(x)
    assert sol.converged.float().mean() >= 0.9
    assert (robot.fk(sol.theta[sol.converged]) - x[sol.converged]).norm(dim=-1).max() <= POSE_TOL
    assert _within_limits(robot, sol.theta).all()
    # The quill's height is unique: the solver must recover it in metres, not wrap it like an angle.
    assert torch.allclose(sol.theta[sol.converged, 2], theta[sol.converged, 2], atol=1e-6)
    assert (sol.rot_err == 0).all()  # no orientation is constrained
    assert sol.converged.equal(sol.pos_err <= POSE_TOL)
    valid = solver.solve_all(x[:5], max_solutions=4).converged
    assert valid[:, 0].all()


def test_solve_all_finds_solutions_next_to_the_joint_limits():
    """A solution with a joint next to its limit is a branch whose counterpart at the nearest prototypes may lie just
    beyond that limit: ``solve_all`` still finds it (the sibling table is built with the limits lifted)."""
    from torchik.robots import builtin_urdf_path

    robot = load_robot(builtin_urdf_path("puma560"))
    solver = PoseIK(robot, prototypes=512, samples=4000, seed=0).fit()
    g = torch.Generator().manual_seed(21)
    lo, hi = robot.joint_limits.unbind(-1)
    theta = lo + (hi - lo) * torch.rand(60, robot.dof, generator=g, dtype=torch.float64)
    joint = torch.randint(0, robot.dof, (60,), generator=g)
    upper = torch.rand(60, generator=g) < 0.5
    inset = 0.02 + 0.1 * torch.rand(60, generator=g, dtype=torch.float64)  # 0.02-0.12 rad inside the limit
    rows = torch.arange(60)
    theta[rows, joint] = torch.where(upper, hi[joint] - inset, lo[joint] + inset)
    target = robot.fk_pose(theta)
    sol = solver.solve_all(target, max_solutions=8)
    gap = theta[:, None] - sol.theta
    gap = (torch.remainder(gap + math.pi, 2 * math.pi) - math.pi).abs().amax(dim=-1)
    found = (gap.nan_to_num(math.inf) < 1e-4).any(dim=-1)
    assert found.float().mean() >= 0.95
    assert _within_limits(robot, sol.theta[sol.converged]).all()


def _same_configuration(a, b):
    """Rows of ``a [n, dof]`` that equal some row of ``b [m, dof]`` modulo 2π (1e-6 rad; the UR5 has revolute joints
    only)."""
    gap = torch.remainder(a[:, None] - b[None] + math.pi, 2 * math.pi) - math.pi
    return (gap.abs().amax(-1) <= 1e-6).any(-1)


def test_solve_all_fewer_slots_give_the_first_solutions_with_fewer_seeds(pose_ik_512):
    """``solve_all`` stops once ``max_solutions`` solutions are found: the answer is the first ones of a larger
    search, in the same order, found with at most as many seeds refined."""
    robot, solver = pose_ik_512("ur5")
    _, target = _random_poses(robot, 20, seed=61)
    wide = solver.solve_all(target, max_solutions=8)
    narrow = solver.solve_all(target, max_solutions=2)
    for i in range(20):
        count = int(narrow.converged[i].sum())
        assert count == min(2, int(wide.converged[i].sum()))
        assert torch.equal(narrow.theta[i, :count], wide.theta[i, :count])
    assert (narrow.seeds[:, 0] <= wide.seeds[:, 0]).all() and (narrow.seeds[:, 0] < wide.seeds[:, 0]).any()
    # a later source refines only its siblings not matched to a branch already solved: far fewer than it holds
    held = solver.settings.sibling_sources * solver._siblings[1].sum(-1).double().mean()
    assert wide.seeds[:, 0].double().mean() <= 0.5 * held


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


def test_solve_all_stops_at_the_arms_branch_count(pose_ik_512):
    """A PUMA 560 pose has at most 8 solutions without joint limits (a spherical wrist: 4 arm configurations, each
    with its wrist flip θ4 + π, −θ5, θ6 + π). ``solve_all`` stops once it has found ``branches`` answers, inside the
    limits or not (0: the most siblings that 1 % of the prototypes hold, 8 here). Within the PUMA's limits fewer than
    8 are solutions, so ``max_solutions`` alone rarely ends the search: the cap gives the same solutions from fewer
    seeds. The decoupling is off: it ends the search of this spherical wrist with its own closed-form seeds."""
    robot, solver = pose_ik_512("puma560")
    _, target = _random_poses(robot, 100, seed=63)
    capped, every, two = _solve_all_with(solver, target, 8, dict(branches=0, decouple=False),
                                         dict(branches=1000, decouple=False), dict(branches=2, decouple=False))
    # the wrist flip of a solution reaches the same pose: 8 answers at most, so the cap misses nothing
    theta = every.theta[every.converged]
    flip = theta + torch.tensor([0.0, 0.0, 0.0, math.pi, 0.0, math.pi], dtype=theta.dtype)
    flip[:, 4] = -theta[:, 4]
    assert torch.allclose(robot.fk_pose(flip), robot.fk_pose(theta), atol=1e-9)
    for i in range(100):
        count = int(every.converged[i].sum())
        assert int(capped.converged[i].sum()) == count
        assert torch.equal(capped.theta[i, :count], every.theta[i, :count])
        assert int(two.converged[i].sum()) <= 2  # two answers found, inside the limits or not
    assert (capped.seeds <= every.seeds).all() and (capped.seeds < every.seeds).sum() >= 30
    with pytest.raises(ValueError, match="branches"):
        solver.settings.replace(branches=-1)


def test_solve_all_fail_streak_never_ends_on_an_odd_count(pose_ik_512):
    """A generic pose of a 6R arm has an even number of solutions without limits (the real roots of a polynomial
    whose complex roots come in conjugate pairs); the UR5's limits (±2π) exclude none. An odd count is therefore
    not all of them: a failure streak ends a search only while the answers found are even in number. With a streak
    of 1, every search that ends with an odd count ran to its last seed: it returns what the unbounded one does. The
    decoupling is off: it solves the UR5 (three parallel axes) in closed form, with no search to end."""
    robot, solver = pose_ik_512("ur5")
    _, target = _random_poses(robot, 150, seed=64)
    weak = dict(wrist_flips=False, twin_radius=0.0, decouple=False)  # more searches end short of all the answers
    every, short = _solve_all_with(solver, target, 16, dict(fail_streak=0, **weak), dict(fail_streak=1, **weak))
    count = short.converged.sum(-1)
    odd = count % 2 == 1
    assert (short.seeds[:, 0] < every.seeds[:, 0]).sum() >= 20  # the streak ends many searches
    assert odd.sum() >= 1  # a search that ends odd ran to its end (without the rule: many stop at 5 or 7)
    for i in torch.nonzero(odd)[:, 0].tolist():
        assert short.seeds[i, 0] == every.seeds[i, 0]
        assert torch.equal(short.converged[i], every.converged[i])


def test_solve_all_fail_streak_ends_a_barren_search(pose_ik_512):
    """A UR5 pose with 4 solutions (wrist centre beyond the reach of one elbow pair) whose nearest prototypes have 8:
    every later source's unmatched siblings fail. With ``fail_streak`` (8 here; 10 by default) the search stops after
    that many failures in a row and keeps what it found; with 0 it tries every source. (The decoupling, which solves
    the UR5 in closed form, is off.)"""
    robot, solver = pose_ik_512("ur5")
    _, target = _random_poses(robot, 120, seed=62)
    every, short = _solve_all_with(solver, target, 8, dict(fail_streak=0, decouple=False),
                                   dict(fail_streak=8, decouple=False))
    assert (short.seeds <= every.seeds).all()
    saved = every.seeds[:, 0] - short.seeds[:, 0]
    assert (saved > 0).sum() >= 10 and saved.sum() >= 100  # the barren searches end early (22 and 416 measured)
    # what the shorter search found is a prefix of the full one; it misses little
    for i in range(120):
        count = int(short.converged[i].sum())
        assert torch.equal(short.theta[i, :count], every.theta[i, :count])
    assert short.converged.sum() >= 0.98 * every.converged.sum()  # 817 of 823 measured
    with pytest.raises(ValueError, match="fail_streak"):
        solver.settings.replace(fail_streak=-1)
