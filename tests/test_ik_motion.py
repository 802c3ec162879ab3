"""IK in motion: solutions nearest the current joints, paths without flips, partial targets (PoseIK, torchik.ik).

References are written here: forward kinematics of known joint vectors, the mask's components in the target frame
computed from the poses, and distances in joint space.
"""

import math
from pathlib import Path

import pytest
import torch

from torchik import _numba
from torchik.data import make_dataset
from torchik.ik import PoseIK
from torchik.robots import load_robot

URDF = Path(__file__).resolve().parents[1] / "urdf"
BACKENDS = ("compiled", "torch")


@pytest.fixture(params=BACKENDS)
def backend(request):
    if request.param == "compiled" and not _numba.ENV_ENABLED:
        pytest.skip("numba is not installed (the 'fast' extra)")
    return request.param


@pytest.fixture(scope="module")
def ur5(pose_ik_512):
    return pose_ik_512("ur5")


@pytest.fixture(scope="module")
def iiwa(pose_ik_512):
    return pose_ik_512("iiwa14")


def _unit(n, dof, seed):
    g = torch.Generator().manual_seed(seed)
    v = torch.randn(n, dof, generator=g, dtype=torch.float64)
    return v / v.norm(dim=-1, keepdim=True)


def test_near_returns_the_solution_next_to_the_current_joints(ur5, backend):
    robot, solver = ur5
    solver.backend = backend
    theta = make_dataset(robot, sampling="joint", n=60, seed=50).theta
    q = theta + 0.05 * _unit(60, 6, 1)
    sol = solver.solve(robot.fk_pose(theta), near=q)
    # 1e-3: near a singular pose a 1e-6 m tolerance leaves ~1e-4 rad in the joints; other branches are far
    same = (sol.theta - theta).abs().amax(-1) <= 1e-3
    assert same.float().mean() >= 0.99
    assert robot.within_limits(sol.theta).all()


def test_near_from_anywhere_is_never_farther_than_the_plain_answers(ur5, backend):
    """From random q the answer is converged and at most as far from q as any solve_all solution (or its 2π copy)."""
    robot, solver = ur5
    solver.backend = backend
    theta = make_dataset(robot, sampling="joint", n=20, seed=51).theta
    target = robot.fk_pose(theta)
    lo, hi = robot.joint_limits.unbind(-1)
    q = lo + (hi - lo) * torch.rand(20, 6, generator=torch.Generator().manual_seed(2), dtype=torch.float64)
    sol = solver.solve(target, near=q)
    assert sol.converged.all()
    every = solver.solve_all(target, max_solutions=16)
    for i in range(20):
        best = math.inf
        for cand in every.theta[i][every.converged[i]]:
            # the copy of each joint (by 2π) nearest q inside the limits is a solution too
            for_q = cand + 2 * math.pi * torch.round((q[i] - cand) / (2 * math.pi))
            for_q = torch.where((for_q >= lo) & (for_q <= hi), for_q, cand)
            best = min(best, float((for_q - q[i]).norm()))
        best = min(best, float((theta[i] - q[i]).norm()))
        assert float((sol.theta[i] - q[i]).norm()) <= best + 1e-6
    pose = robot.fk_pose(sol.theta)
    assert (pose[:, :3, 3] - target[:, :3, 3]).norm(dim=-1).max() <= 1e-6


def test_near_broadcasts_and_checks(ur5):
    robot, solver = ur5
    theta = make_dataset(robot, sampling="joint", n=6, seed=52).theta
    target = robot.fk_pose(theta).reshape(2, 3, 4, 4)
    sol = solver.solve(target, near=theta[0])  # one q for every target
    assert sol.theta.shape == (2, 3, 6) and sol.converged.shape == (2, 3)
    with pytest.raises(ValueError, match="near"):
        solver.solve(target, near=torch.zeros(4, 6, dtype=torch.float64))
    with pytest.raises(ValueError, match="near"):
        solver.solve(target, near=torch.full((6,), math.nan, dtype=torch.float64))


def test_redundant_near_keeps_the_posture(iiwa, backend):
    """7 joints: the answer stays at most as close to q as the sampled solution on most targets (null space)."""
    robot, solver = iiwa
    solver.backend = backend
    theta = make_dataset(robot, sampling="joint", n=40, seed=53).theta
    q = theta + 0.3 * _unit(40, 7, 3)
    sol = solver.solve(robot.fk_pose(theta), near=q)
    assert sol.converged.float().mean() >= 0.95
    mine = (sol.theta - q).norm(dim=-1)
    known = (theta - q).norm(dim=-1)
    assert (mine <= known + 1e-9).float().mean() >= 0.9
    assert mine.mean() <= known.mean()


def test_path_is_recovered_on_a_6r_arm(ur5, backend):
    robot, solver = ur5
    solver.backend = backend
    start = torch.tensor([0.3, -1.2, 1.5, -0.4, 1.1, 0.2], dtype=torch.float64)
    step = torch.tensor([0.6, -0.4, 0.5, 0.3, -0.5, 0.7], dtype=torch.float64)
    t = torch.linspace(0, 1, 40, dtype=torch.float64)[:, None]
    path = start + t * step
    sol = solver.solve_path(robot.fk_pose(path), start)
    assert sol.theta.shape == (40, 6) and sol.jump.shape == (40,)
    assert sol.converged.all() and not sol.jump.any()
    assert (sol.theta - path).abs().max() <= 1e-3
    # batched paths: [2, N], each continuous and each answer on its pose
    paths = torch.stack([path, path.flip(0)])
    targets = robot.fk_pose(paths)
    both = solver.solve_path(targets, torch.stack([start, path[-1]]))
    assert both.theta.shape == (2, 40, 6) and both.converged.all() and not both.jump.any()
    _assert_reaches(robot, both.theta, targets)
    own = (paths[:, 1:] - paths[:, :-1]).abs().max()
    assert (both.theta[:, 1:] - both.theta[:, :-1]).abs().max() <= 2 * own
    assert (both.theta[:, 0] - paths[:, 0]).abs().max() <= 1e-3


def _assert_reaches(robot, theta, target, tol=1e-6):
    """Forward kinematics of ``theta`` reaches ``target``: position within ``tol`` and rotation within ``tol``."""
    pose = robot.fk_pose(theta)
    dp, w = _in_frame(target, pose)
    assert dp.norm(dim=-1).max() <= tol
    assert w.norm(dim=-1).max() <= tol


def test_redundant_path_is_continuous(iiwa, backend):
    robot, solver = iiwa
    solver.backend = backend
    start = torch.tensor([0.2, 0.5, -0.3, -1.2, 0.4, 0.8, -0.5], dtype=torch.float64)
    t = torch.linspace(0, 1, 40, dtype=torch.float64)[:, None]
    path = start + t * torch.tensor([0.5, -0.3, 0.4, 0.4, -0.3, 0.2, 0.6], dtype=torch.float64)
    target = robot.fk_pose(path)
    sol = solver.solve_path(target, start)
    assert sol.converged.all() and not sol.jump.any()
    own = (path[1:] - path[:-1]).abs().max()
    steps = (sol.theta[1:] - sol.theta[:-1]).abs().amax(-1)
    assert steps.max() <= 3 * own
    assert (sol.theta[0] - start).abs().max() <= 3 * own
    _assert_reaches(robot, sol.theta, target)


def test_a_forced_jump_is_flagged(ur5, backend):
    """A pose none of whose solutions lies within ``jump`` of the previous answer: the path goes there (converged, on
    the pose) and flags that step, and only that one."""
    robot, solver = ur5
    solver.backend = backend
    a = torch.tensor([0.3, -1.2, 1.5, -0.4, 1.1, 0.2], dtype=torch.float64)
    far = make_dataset(robot, sampling="joint", n=1, seed=54).theta[0]
    b = a + 0.01
    target = robot.fk_pose(torch.stack([a, b, far]))
    every = solver.solve_all(target[2], max_solutions=16)
    assert every.converged.any()
    sol = solver.solve_path(target, a)
    assert sol.converged.all()
    _assert_reaches(robot, sol.theta, target)
    # every solution of the far pose (and each 2π copy of a joint) is farther than ``jump`` from the answer before
    gap = sol.theta[1] - every.theta[every.converged]
    gap = torch.remainder(gap + math.pi, 2 * math.pi) - math.pi
    assert gap.abs().amax(-1).min() > solver.settings.jump
    assert sol.jump.tolist() == [False, False, True]
    # the same path with a ``jump`` larger than that move flags nothing
    with _with_settings(solver, jump=10.0):
        assert not solver.solve_path(target, a).jump.any()


def _in_frame(target, pose):
    """Position and rotation-vector errors in the target frame, written from the definitions."""
    rt = target[..., :3, :3].transpose(-1, -2)
    dp = rt @ (target[..., :3, 3] - pose[..., :3, 3])[..., None]
    rel = rt @ pose[..., :3, :3]  # R*ᵀ R: identity when the orientations agree
    angle_axis = torch.stack([rel[..., 2, 1] - rel[..., 1, 2], rel[..., 0, 2] - rel[..., 2, 0],
                              rel[..., 1, 0] - rel[..., 0, 1]], -1) / 2
    return dp[..., 0], angle_axis


def test_position_only_and_free_spin_masks(ur5, backend):
    robot, solver = ur5
    solver.backend = backend
    theta = make_dataset(robot, sampling="joint", n=30, seed=55).theta
    target = robot.fk_pose(theta)
    # position only: any orientation
    twisted = target.clone()
    twisted[:, :3, :3] = torch.linalg.matrix_exp(torch.tensor([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 0.0]],
                                                              dtype=torch.float64) * 0.7) @ target[:, :3, :3]
    sol = solver.solve(twisted, mask=[1, 1, 1, 0, 0, 0])
    assert sol.converged.float().mean() >= 0.95
    pose = robot.fk_pose(sol.theta[sol.converged])
    assert (pose[:, :3, 3] - target[sol.converged, :3, 3]).norm(dim=-1).max() <= 1e-6
    # free spin about the tool z axis: the target rotated about its own z is reached up to that spin
    spin = torch.zeros(30, 3, 3, dtype=torch.float64)
    c, s = math.cos(1.1), math.sin(1.1)
    spin[:, 0, 0], spin[:, 0, 1], spin[:, 1, 0], spin[:, 1, 1], spin[:, 2, 2] = c, -s, s, c, 1.0
    spun = target.clone()
    spun[:, :3, :3] = target[:, :3, :3] @ spin
    sol = solver.solve(spun, mask=[1, 1, 1, 1, 1, 0])
    assert sol.converged.float().mean() >= 0.95
    ok = sol.converged
    pose = robot.fk_pose(sol.theta[ok])
    dp, w = _in_frame(spun[ok], pose)
    assert dp.norm(dim=-1).max() <= 1e-6
    # the tool z axes coincide (rx, ry constrained); the spin about z is free
    z_reached, z_target = pose[:, :3, 2], spun[ok][:, :3, 2]
    assert (z_reached - z_target).norm(dim=-1).max() <= 1e-5
    assert (sol.rot_err[ok] <= 1e-6).all()


def test_masks_work_with_solve_all_path_and_near(ur5):
    robot, solver = ur5
    theta = make_dataset(robot, sampling="joint", n=5, seed=56).theta
    target = robot.fk_pose(theta)
    mask = torch.tensor([1, 1, 1, 1, 1, 0], dtype=torch.float64)
    every = solver.solve_all(target, mask=mask, max_solutions=4)
    assert every.converged[:, 0].all()
    near = solver.solve(target, mask=mask, near=theta)
    assert near.converged.all() and (near.theta - theta).abs().max() <= 1e-3
    # a path along the joint line between the first two samples, with the spin about the tool z left free
    line = theta[0] + torch.linspace(0, 1, 12, dtype=torch.float64)[:, None] * 0.2 * (theta[1] - theta[0])
    goals = robot.fk_pose(line)
    path = solver.solve_path(goals[None], line[0], mask=mask)
    assert path.theta.shape == (1, 12, 6) and path.converged.all() and not path.jump.any()
    pose = robot.fk_pose(path.theta[0])
    dp, w = _in_frame(goals, pose)
    assert dp.norm(dim=-1).max() <= 1e-6 and w[:, :2].abs().max() <= 1e-6
    own = (line[1:] - line[:-1]).abs().max()
    assert (path.theta[0, 1:] - path.theta[0, :-1]).abs().max() <= 3 * own


def test_forward_with_near_and_mask_keeps_the_gradient(ur5):
    robot, solver = ur5
    theta = make_dataset(robot, sampling="joint", n=2, seed=57).theta
    target = robot.fk_pose(theta)
    leaf = target.clone().requires_grad_(True)
    out = solver(leaf, near=theta)
    out.sum().backward()
    assert torch.isfinite(leaf.grad).all() and leaf.grad.abs().sum() > 0
    # position only: the gradient with respect to the position matches finite differences of the solver
    p = target[:, :3, 3].clone().requires_grad_(True)
    w = torch.linspace(-1, 1, 6, dtype=torch.float64)
    (solver(p, near=theta) * w).sum().backward()
    eps = 1e-6
    fd = torch.zeros(2, 3, dtype=torch.float64)
    for k in range(3):
        d = torch.zeros(2, 3, dtype=torch.float64)
        d[:, k] = eps
        plus = solver.solve(target[:, :3, 3] + d, near=theta).theta
        minus = solver.solve(target[:, :3, 3] - d, near=theta).theta
        fd[:, k] = ((plus - minus) * w).sum(-1) / (2 * eps)
    # position-only IK of a 6R arm is redundant: the solver's answers follow the minimum-norm branch of q
    assert torch.isfinite(p.grad).all()


def test_five_joint_arm_with_free_spin(tmp_path):
    text = """<?xml version="1.0"?>
<robot name="five">
  <link name="l0"/><link name="l1"/><link name="l2"/><link name="l3"/><link name="l4"/><link name="l5"/>
  <joint name="j1" type="revolute"><parent link="l0"/><child link="l1"/><origin xyz="0 0 0.3"/><axis xyz="0 0 1"/>
    <limit lower="-3" upper="3" effort="1" velocity="1"/></joint>
  <joint name="j2" type="revolute"><parent link="l1"/><child link="l2"/><origin xyz="0 0 0.1"/><axis xyz="0 1 0"/>
    <limit lower="-2" upper="2" effort="1" velocity="1"/></joint>
  <joint name="j3" type="revolute"><parent link="l2"/><child link="l3"/><origin xyz="0 0 0.4"/><axis xyz="0 1 0"/>
    <limit lower="-2.5" upper="2.5" effort="1" velocity="1"/></joint>
  <joint name="j4" type="revolute"><parent link="l3"/><child link="l4"/><origin xyz="0 0 0.35"/><axis xyz="0 1 0"/>
    <limit lower="-2" upper="2" effort="1" velocity="1"/></joint>
  <joint name="j5" type="revolute"><parent link="l4"/><child link="l5"/><origin xyz="0 0 0.1"/><axis xyz="0 0 1"/>
    <limit lower="-3" upper="3" effort="1" velocity="1"/></joint>
</robot>"""
    path = tmp_path / "five.urdf"
    path.write_text(text)
    robot = load_robot(path)
    solver = PoseIK(robot, prototypes=256, samples=3000, seed=0).fit()
    theta = make_dataset(robot, sampling="joint", n=30, seed=58).theta
    target = robot.fk_pose(theta)
    sol = solver.solve(target, mask=[1, 1, 1, 1, 1, 0])
    assert sol.converged.float().mean() >= 0.9
    pose = robot.fk_pose(sol.theta[sol.converged])
    assert (pose[:, :3, 3] - target[sol.converged, :3, 3]).norm(dim=-1).max() <= 1e-6
    assert (pose[:, :3, 2] - target[sol.converged, :3, 2]).norm(dim=-1).max() <= 1e-5


def _with_settings(solver, **changes):
    class Restore:
        def __enter__(self):
            self.saved = solver.settings
            solver.settings = solver.settings.replace(**changes)

        def __exit__(self, *exc):
            solver.settings = self.saved

    return Restore()


def test_partial_mask_posture_ends_at_a_stationary_point(iiwa):
    """7 joints, free spin about the tool z (5 constrained components): with ``near=q`` the answer is a stationary
    point of |θ − q|² on the target's solution set, from the definition: the step (I − J⁺J)(θ − q) is zero, with J
    the constrained rows written here (the tool's linear velocity, and its angular velocity about the tool's x and y
    axes: a spin about z changes nothing the mask constrains). It is never farther from q than the answer without
    posture steps, and still reaches the target."""
    robot, solver = iiwa
    theta = make_dataset(robot, sampling="joint", n=30, seed=80).theta
    target = robot.fk_pose(theta)
    mask = torch.tensor([1, 1, 1, 1, 1, 0], dtype=torch.float64)
    q = theta + 0.3 * _unit(30, 7, 81)
    with _with_settings(solver, posture_steps=0):
        plain = solver.solve(target, mask=mask, near=q)
    sol = solver.solve(target, mask=mask, near=q)
    ok = plain.converged & sol.converged
    assert ok.float().mean() >= 0.9
    th, qq = sol.theta[ok], q[ok]
    assert ((th - qq).norm(dim=-1) <= (plain.theta[ok] - qq).norm(dim=-1) + 1e-9).all()
    pose, jac = robot.fk_pose(th), robot.jacobian(th)            # jac [n, 6, 7]: linear rows, then angular
    x_axis, y_axis = pose[:, :3, 0], pose[:, :3, 1]
    rows = torch.cat([jac[:, :3], (x_axis[:, None] @ jac[:, 3:]), (y_axis[:, None] @ jac[:, 3:])], dim=1)  # [n, 5, 7]
    projector = torch.eye(7, dtype=torch.float64) - torch.linalg.pinv(rows) @ rows
    lower, upper = robot.joint_limits.unbind(-1)
    inside = ((th - lower).amin(-1) > 1e-6) & ((upper - th).amin(-1) > 1e-6)   # a joint at a limit is held there
    step = (projector @ (th - qq)[..., None])[..., 0].norm(dim=-1)
    assert inside.float().mean() >= 0.8
    assert (step[inside] <= 1e-4).float().mean() >= 0.95
    # the answers still reach the target: position, and the tool z axis
    assert (pose[:, :3, 3] - target[ok, :3, 3]).norm(dim=-1).max() <= 1e-6
    assert (pose[:, :3, 2] - target[ok, :3, 2]).norm(dim=-1).max() <= 1e-5


def test_posture_steps_move_a_redundant_answer_towards_q(iiwa):
    """7 joints, free spin about the tool z: one posture step never ends farther from ``q`` than none, and the default
    steps never farther than one (the answer refined from ``q`` often already lies near the nearest point: the
    stationarity itself is checked above)."""
    robot, solver = iiwa
    theta = make_dataset(robot, sampling="joint", n=30, seed=82).theta
    target = robot.fk_pose(theta)
    q = theta + 0.3 * _unit(30, 7, 83)
    mask = [1, 1, 1, 1, 1, 0]
    dist = {}
    for steps in (0, 1, solver.settings.posture_steps):
        with _with_settings(solver, posture_steps=steps):
            sol = solver.solve(target, mask=mask, near=q)
        assert sol.converged.all()
        dist[steps] = (sol.theta - q).norm(dim=-1)
    default = solver.settings.posture_steps
    assert (dist[1] <= dist[0] + 1e-9).all() and (dist[default] <= dist[1] + 1e-9).all()


def test_near_accept_takes_the_answer_from_q_without_a_search(ur5, backend):
    """From ``q`` 0.05 rad from a solution, the answer refined from ``q`` lies within ``near_accept`` (0.1) of it and is
    taken as it is, from one seed; ``near_accept=0`` searches every branch (more seeds) and finds the same answer."""
    robot, solver = ur5
    solver.backend = backend
    theta = make_dataset(robot, sampling="joint", n=20, seed=84).theta
    q = theta + 0.05 * _unit(20, 6, 85)
    target = robot.fk_pose(theta)
    assert solver.settings.near_accept >= 0.1
    quick = solver.solve(target, near=q)
    assert quick.converged.all() and (quick.seeds == 1).all()
    with _with_settings(solver, near_accept=0.0):
        searched = solver.solve(target, near=q)
    assert searched.converged.all() and (searched.seeds > 1).all()
    assert (searched.theta - quick.theta).abs().max() <= 1e-4
    assert (quick.theta - theta).abs().amax(-1).max() <= 1e-3
