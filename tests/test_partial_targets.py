"""Partial targets whose error means what the mask says (torchik.ik.spec, Error).

``[1, 1, 1, 1, 1, 0]`` constrains the position and the direction of the tool's z axis, whatever the spin about it;
``[1, 1, 1, 0, 0, 1]`` the position and the rotation about the tool axis (a SCARA arm, whose tool axis is fixed).
Targets are poses of random in-limit joints, spun about their own tool z axis by a random angle (which changes
nothing such a mask constrains, so every one is reachable). The references are written here from the equations: the
swing is the angle between the tool z axes, ``atan2(|z × z*|, z · z*)``; the twist the angle about the shared axis.
"""

import math
from pathlib import Path

import pytest
import torch

from torchik import _numba, geometry
from torchik.data import make_dataset
from torchik.ik import PoseIK
from torchik.robots import load_robot

DATA = Path(__file__).resolve().parent / "data"
URDF = Path(__file__).resolve().parents[1] / "urdf"
SWING_MASK = (1.0, 1.0, 1.0, 1.0, 1.0, 0.0)
TWIST_MASK = (1.0, 1.0, 1.0, 0.0, 0.0, 1.0)
N = 400
TOL = 1e-5  # m and rad, well above the solver's 1e-6 convergence tolerance
BACKENDS = ["torch", pytest.param("compiled", marks=pytest.mark.skipif(
    not _numba.ENV_ENABLED, reason="numba is not installed (the 'fast' extra)"))]


def _rot_z(angle: torch.Tensor) -> torch.Tensor:
    c, s = torch.cos(angle), torch.sin(angle)
    o, one = torch.zeros_like(angle), torch.ones_like(angle)
    return torch.stack([c, -s, o, s, c, o, o, o, one], -1).reshape(*angle.shape, 3, 3)


def _rot_x(angle: torch.Tensor) -> torch.Tensor:
    c, s = torch.cos(angle), torch.sin(angle)
    o, one = torch.zeros_like(angle), torch.ones_like(angle)
    return torch.stack([one, o, o, o, c, -s, o, s, c], -1).reshape(*angle.shape, 3, 3)


def _random_rotations(n: int, gen: torch.Generator) -> torch.Tensor:
    q = torch.randn(n, 4, dtype=torch.float64, generator=gen)
    w, x, y, z = (q / q.norm(dim=-1, keepdim=True)).unbind(-1)
    return torch.stack([
        1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
        2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
        2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
    ], -1).reshape(n, 3, 3)


def _swing_angle(rot: torch.Tensor, goal_rot: torch.Tensor) -> torch.Tensor:
    """The angle between the tool z axes (reference)."""
    z, zt = rot[..., :, 2], goal_rot[..., :, 2]
    return torch.atan2(torch.linalg.cross(z, zt, dim=-1).norm(dim=-1), (z * zt).sum(-1))


def _ur5_last_joint_fixed(tmp_path: Path):
    text = (URDF / "ur5.urdf").read_text()
    head = '<joint name="joint6" type="revolute">'
    start = text.index(head)
    limit = text.index("<limit", start)
    text = text[:start] + head.replace("revolute", "fixed") + text[start + len(head) : limit] + text[
        text.index("/>", limit) + 2 :]
    path = tmp_path / "ur5_joint6_fixed.urdf"
    path.write_text(text)
    return load_robot(path)


@pytest.fixture(scope="module")
def arms(tmp_path_factory):
    """``name -> (robot, solver, mask, q [N, dof], spun targets [N, 4, 4])``."""
    robots = {
        "so101": (load_robot(DATA / "so101" / "so101.urdf", end_link="gripper_frame_link"), SWING_MASK),
        "ur5_5dof": (_ur5_last_joint_fixed(tmp_path_factory.mktemp("ur5")), SWING_MASK),
        "scara": (load_robot(DATA / "scara" / "scara.urdf"), TWIST_MASK),
    }
    out = {}
    for i, (name, (robot, mask)) in enumerate(robots.items()):
        solver = PoseIK(robot, prototypes=512, samples=4000, seed=0).fit()
        q = make_dataset(robot, sampling="joint", n=N, seed=90 + i).theta
        gen = torch.Generator().manual_seed(190 + i)
        spin = (torch.rand(N, dtype=torch.float64, generator=gen) * 2 - 1) * math.pi
        target = robot.fk_pose(q).clone()
        target[:, :3, :3] = target[:, :3, :3] @ _rot_z(spin)
        out[name] = (robot, solver, torch.tensor(mask, dtype=torch.float64), q, target)
    return out


def test_arms_have_the_joints_the_masks_need(arms):
    assert arms["so101"][0].dof == 5
    assert arms["ur5_5dof"][0].dof == 5
    assert arms["scara"][0].dof == 4
    # the SCARA's tool axis is fixed: every configuration points it the same way
    robot, _, _, q, _ = arms["scara"]
    z = robot.fk_pose(q)[:, :3, 2]
    assert torch.allclose(z, z[:1].expand_as(z), atol=1e-12)


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("name", ["so101", "ur5_5dof"])
def test_tool_axis_targets_with_any_spin_are_solved(arms, name, backend):
    robot, solver, mask, _, target = arms[name]
    solver.backend = backend
    try:
        sol = solver.solve(target, mask=mask)
    finally:
        solver.backend = "auto"
    pose = robot.fk_pose(sol.theta)
    pos = (pose[:, :3, 3] - target[:, :3, 3]).norm(dim=-1)
    swing = _swing_angle(pose[:, :3, :3], target[:, :3, :3])
    solved = (pos <= TOL) & (swing <= TOL)
    assert solved.double().mean() >= 0.995, f"{name} ({backend}): {int(solved.sum())} of {N} solved"
    assert torch.equal(sol.converged, solved)
    # rot_err reports the swing angle (rad); pos_err the position error (m)
    assert torch.allclose(sol.rot_err, swing, atol=1e-9)
    assert torch.allclose(sol.pos_err, pos, atol=1e-9)


@pytest.mark.parametrize("backend", BACKENDS)
def test_scara_targets_with_any_spin_are_solved(arms, backend):
    robot, solver, mask, _, target = arms["scara"]
    solver.backend = backend
    try:
        sol = solver.solve(target, mask=mask)
    finally:
        solver.backend = "auto"
    pose = robot.fk_pose(sol.theta)
    pos = (pose[:, :3, 3] - target[:, :3, 3]).norm(dim=-1)
    # the tool axes agree, so the rotation between the poses is a turn about it: its angle is the twist
    rel = target[:, :3, :3].transpose(-1, -2) @ pose[:, :3, :3]
    twist = torch.atan2(rel[:, 1, 0], rel[:, 0, 0]).abs()
    solved = (pos <= TOL) & (twist <= TOL)
    assert solved.double().mean() >= 0.995, f"scara ({backend}): {int(solved.sum())} of {N} solved"
    assert torch.allclose(sol.rot_err, twist, atol=1e-9)


@pytest.mark.parametrize("name", ["so101", "scara"])
def test_backends_refine_the_same_seeds(arms, name):
    if not _numba.ENV_ENABLED:
        pytest.skip("numba is not installed (the 'fast' extra)")
    _, solver, mask, _, target = arms[name]
    target = target[:60]
    out = {}
    for backend in ("torch", "compiled"):
        solver.backend = backend
        out[backend] = solver.solve(target, mask=mask)
    solver.backend = "auto"
    a, b = out["torch"], out["compiled"]
    assert torch.equal(a.converged, b.converged)
    assert torch.equal(a.seeds, b.seeds)
    assert torch.equal(a.iterations, b.iterations)
    assert torch.allclose(a.theta, b.theta, atol=1e-9, rtol=0)


def test_swing_error_ignores_the_spin_and_measures_the_tilt():
    gen = torch.Generator().manual_seed(3)
    n = 64
    rot = _random_rotations(n, gen)
    spin = (torch.rand(n, dtype=torch.float64, generator=gen) * 2 - 1) * math.pi
    tilt = torch.rand(n, dtype=torch.float64, generator=gen) * 3.0
    goal = torch.eye(4, dtype=torch.float64).repeat(n, 1, 1)
    goal[:, :3, :3] = rot @ _rot_x(tilt) @ _rot_z(spin)
    mask = torch.tensor(SWING_MASK, dtype=torch.float64).expand(n, 6)
    pos = torch.zeros(n, 3, dtype=torch.float64)
    err = geometry.partial_error(goal, rot, mask, geometry.pose_error(rot, pos, goal))
    # tilting by β about x turns z by β; the spin after it leaves z alone
    assert torch.allclose(err[:, 3:].norm(dim=-1), tilt, atol=1e-12)
    assert torch.allclose(err[:, 3:].norm(dim=-1), _swing_angle(rot, goal[:, :3, :3]), atol=1e-12)
    assert torch.all(err[:, 5] == 0)
    # the spin alone: zero error, for any spin (the log's x, y components are not)
    goal[:, :3, :3] = rot @ _rot_z(spin)
    err = geometry.partial_error(goal, rot, mask, geometry.pose_error(rot, pos, goal))
    assert err[:, 3:].abs().max() < 1e-12
    # the swing turns the current z onto the target's: exp([e]×) z = z*, in the target frame
    goal[:, :3, :3] = rot @ _rot_x(tilt) @ _rot_z(spin)
    err = geometry.partial_error(goal, rot, mask, geometry.pose_error(rot, pos, goal))
    z_cur = (goal[:, :3, :3].transpose(-1, -2) @ rot)[:, :, 2]
    turned = (geometry.rotation_exp(err[:, 3:]) @ z_cur[..., None])[..., 0]
    assert torch.allclose(turned, torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64).expand(n, 3), atol=1e-12)


def test_twist_error_is_the_angle_about_the_tool_axis():
    gen = torch.Generator().manual_seed(4)
    n = 64
    rot = _random_rotations(n, gen)
    angle = (torch.rand(n, dtype=torch.float64, generator=gen) * 2 - 1) * (math.pi - 1e-3)
    mask = torch.tensor(TWIST_MASK, dtype=torch.float64).expand(n, 6)
    pos = torch.zeros(n, 3, dtype=torch.float64)
    goal = torch.eye(4, dtype=torch.float64).repeat(n, 1, 1)
    goal[:, :3, :3] = rot @ _rot_z(angle)
    err = geometry.partial_error(goal, rot, mask, geometry.pose_error(rot, pos, goal))
    assert torch.allclose(err[:, 5], angle, atol=1e-12)
    assert torch.all(err[:, 3:5] == 0)
    # a tilt about x before the turn: E = R*ᵀR = Rz(−α) Rx(−β), E01 − E10 = sin α (1 + cos β), E00 + E11 =
    # cos α (1 + cos β), so the twist is still α (the log's z component is not)
    tilt = (torch.rand(n, dtype=torch.float64, generator=gen) * 2 - 1) * 2.5
    goal[:, :3, :3] = rot @ _rot_x(tilt) @ _rot_z(angle)
    err = geometry.partial_error(goal, rot, mask, geometry.pose_error(rot, pos, goal))
    assert torch.allclose(err[:, 5], angle, atol=1e-12)


@pytest.mark.parametrize("mask", [SWING_MASK, TWIST_MASK])
def test_partial_jacobian_is_the_error_derivative(arms, mask):
    """``e(θ + h δ) − e(θ) ≈ −J h δ``: everywhere for the twist; at zero swing (a spun solution) for the swing."""
    robot, _, _, q, _ = arms["so101"]
    q = q[:16]
    m = torch.tensor(mask, dtype=torch.float64).expand(16, 6)
    gen = torch.Generator().manual_seed(5)
    goal = robot.fk_pose(q).clone()
    if mask == SWING_MASK:  # the target is q's pose spun: q solves it
        goal[:, :3, :3] = goal[:, :3, :3] @ _rot_z(torch.rand(16, dtype=torch.float64, generator=gen) * 6 - 3)
    else:  # any other pose
        goal[:, :3, :3] = _random_rotations(16, gen)

    def error(theta):
        pose = robot.fk_pose(theta)
        return geometry.partial_error(goal, pose[:, :3, :3], m, geometry.pose_error(pose[:, :3, :3], pose[:, :3, 3],
                                                                                    goal))

    pose, jac = robot.pose_and_jacobian(q)
    j = geometry.partial_jacobian(goal, pose[:, :3, :3], m, jac)
    h = 1e-6
    for c in range(robot.dof):
        step = torch.zeros_like(q)
        step[:, c] = h
        fd = -(error(q + step) - error(q - step)) / (2 * h)
        assert torch.allclose(fd, j[:, :, c], atol=1e-6), (mask, c)


def test_other_masks_keep_the_masked_log():
    gen = torch.Generator().manual_seed(6)
    n = 16
    rot = _random_rotations(n, gen)
    goal = torch.eye(4, dtype=torch.float64).repeat(n, 1, 1)
    goal[:, :3, :3] = _random_rotations(n, gen)
    err = geometry.pose_error(rot, torch.zeros(n, 3, dtype=torch.float64), goal)
    for mask in [(1.0, 1.0, 1.0, 0.0, 0.0, 0.0), (1.0, 0.0, 1.0, 1.0, 1.0, 1.0)]:
        m = torch.tensor(mask, dtype=torch.float64).expand(n, 6)
        expected = torch.cat([goal[:, :3, :3].transpose(-1, -2) @ err[:, :3, None],
                              goal[:, :3, :3].transpose(-1, -2) @ err[:, 3:, None]], 1)[..., 0] * m
        assert torch.allclose(geometry.partial_error(goal, rot, m, err), expected, atol=1e-14)


def test_a_free_spin_about_another_axis_is_a_swing_of_that_axis():
    """``[1, 1, 1, 0, 1, 1]`` frees the spin about the tool x axis: the error is the angle between the x axes."""
    gen = torch.Generator().manual_seed(7)
    n = 32
    rot = _random_rotations(n, gen)
    spin = (torch.rand(n, dtype=torch.float64, generator=gen) * 2 - 1) * math.pi
    goal = torch.eye(4, dtype=torch.float64).repeat(n, 1, 1)
    goal[:, :3, :3] = rot @ _rot_x(spin)
    m = torch.tensor((1.0, 1.0, 1.0, 0.0, 1.0, 1.0), dtype=torch.float64).expand(n, 6)
    pos = torch.zeros(n, 3, dtype=torch.float64)
    err = geometry.partial_error(goal, rot, m, geometry.pose_error(rot, pos, goal))
    assert err[:, 3:].abs().max() < 1e-12
    goal[:, :3, :3] = _random_rotations(n, gen)
    err = geometry.partial_error(goal, rot, m, geometry.pose_error(rot, pos, goal))
    x, xt = rot[:, :, 0], goal[:, :3, 0]
    angle = torch.atan2(torch.linalg.cross(x, xt, dim=-1).norm(dim=-1), (x * xt).sum(-1))
    assert torch.allclose(err[:, 3:].norm(dim=-1), angle, atol=1e-12)
    assert torch.all(err[:, 3] == 0)


def test_the_tool_spin_changes_no_swing_at_any_tilt(arms):
    """The SO-101's last joint turns about the tool z axis (to the URDF's 6 digits of π): its column of the swing rows
    is zero at any pose, and so is the swing's change (the masked log's rows are not, away from the target's axis)."""
    robot, _, _, q, _ = arms["so101"]
    q = q[:16]
    gen = torch.Generator().manual_seed(8)
    goal = torch.eye(4, dtype=torch.float64).repeat(16, 1, 1)
    goal[:, :3, :3] = _random_rotations(16, gen)
    m = torch.tensor(SWING_MASK, dtype=torch.float64).expand(16, 6)
    pose, jac = robot.pose_and_jacobian(q)
    j = geometry.partial_jacobian(goal, pose[:, :3, :3], m, jac)
    assert j[:, 3:, -1].abs().max() < 1e-5
    step = torch.zeros_like(q)
    step[:, -1] = 0.3
    turned = robot.fk_pose(q + step)
    assert torch.allclose(_swing_angle(turned[:, :3, :3], goal[:, :3, :3]), _swing_angle(pose[:, :3, :3],
                                                                                         goal[:, :3, :3]), atol=1e-5)


@pytest.mark.parametrize("backend", BACKENDS)
def test_seeds_come_from_the_position_and_the_tool_axis(arms, backend):
    """The nearest prototype of a swing target is the one nearest in ``[p; L z]`` (reference: every prototype's pose
    from its joints), not in the position alone."""
    from torchik.ik import backends

    robot, solver, mask, _, target = arms["so101"]
    target = target[:50]
    length = robot.reach
    proto = robot.fk_pose(solver.theta_)
    ref = ((target[:, None, :3, 3] - proto[None, :, :3, 3]) ** 2).sum(-1) + length**2 * (
        (target[:, None, :3, 2] - proto[None, :, :3, 2]) ** 2).sum(-1)
    position_only = ((target[:, None, :3, 3] - proto[None, :, :3, 3]) ** 2).sum(-1)
    assert not torch.allclose(ref.amin(-1), position_only.amin(-1))
    solver.backend = backend
    try:
        m = mask.expand(50, 6)
        d2 = backends.solve(solver, target, m, (m == 0).any(-1))[2]
    finally:
        solver.backend = "auto"
    assert torch.allclose(d2, ref.amin(-1), rtol=1e-9, atol=1e-12)


def test_a_full_pose_on_a_five_joint_arm_says_what_it_missed(arms):
    """More constrained components than joints: the answer is the spec's fallback, ``converged=False``, with the
    errors of that answer (position in m, the angle between the orientations in rad)."""
    robot, solver, _, _, target = arms["so101"]
    target = target[:6]
    sol = solver.solve(target)
    pose = robot.fk_pose(sol.theta)
    rel = target[:, :3, :3].transpose(-1, -2) @ pose[:, :3, :3]
    angle = torch.arccos(((rel.diagonal(dim1=-2, dim2=-1).sum(-1) - 1) / 2).clamp(-1, 1))
    assert not bool(sol.converged.any())
    assert torch.allclose(sol.pos_err, (pose[:, :3, 3] - target[:, :3, 3]).norm(dim=-1), atol=1e-9)
    assert torch.allclose(sol.rot_err, angle, atol=1e-7)
    lo, hi = robot.joint_limits.unbind(-1)
    assert bool(((sol.theta >= lo) & (sol.theta <= hi)).all())


def test_opposite_tool_axes_are_a_half_turn_away():
    """Exactly opposite axes: the swing is π (about an axis perpendicular to both), not the zero of ``u × e_k``."""
    rot = torch.eye(3, dtype=torch.float64)[None]
    goal = torch.eye(4, dtype=torch.float64)[None].clone()
    goal[0, :3, :3] = torch.diag(torch.tensor([1.0, -1.0, -1.0], dtype=torch.float64))
    m = torch.tensor(SWING_MASK, dtype=torch.float64)[None]
    err = geometry.partial_error(goal, rot, m, geometry.pose_error(rot, torch.zeros(1, 3, dtype=torch.float64), goal))
    assert math.isclose(float(err[0, 3:].norm()), math.pi, rel_tol=1e-15)
    assert float(err[0, 5]) == 0.0
