"""The nearest posture of ``PoseIK.solve(T, near=q)`` on redundant targets (torchik.ik.motion).

References are written here from the definition: on the target's solution set the nearest point to ``q`` is a
stationary point of ``½|θ − q|²``, where the gradient ``θ − q`` has no component along the set, i.e. the null-space
projection ``(I − J⁺J)(θ − q)`` of the constrained rows ``J`` vanishes (over the joints that no limit holds). ``J`` is
built here from the geometric Jacobian: all six rows for a full pose, the three linear rows for a position, and for a
free spin about the tool's z axis the linear rows and the angular rows crossed with that axis (``z × ω``: the axis's
own velocity).
"""

import pytest
import torch

from torchik.data import make_dataset
from torchik.ik.spec import IKSettings

STEPS = 64  # the descent's cap in these tests: it stops on its tolerance long before


@pytest.fixture(scope="module")
def iiwa(pose_ik_512):
    return pose_ik_512("iiwa14")


@pytest.fixture(scope="module")
def ur5(pose_ik_512):
    return pose_ik_512("ur5")


def _skew(v):
    zero = torch.zeros_like(v[..., 0])
    return torch.stack([
        torch.stack([zero, -v[..., 2], v[..., 1]], -1),
        torch.stack([v[..., 2], zero, -v[..., 0]], -1),
        torch.stack([-v[..., 1], v[..., 0], zero], -1),
    ], -2)


def _constrained_rows(robot, theta, kind):
    jac = robot.jacobian(theta)
    if kind == "full":
        return jac
    if kind == "position":
        return jac[:, :3]
    z = robot.fk_pose(theta)[:, :3, 2]
    return torch.cat([jac[:, :3], _skew(z) @ jac[:, 3:]], dim=1)  # d z / dt = ω × z


def _projected_gradient(robot, theta, q, kind):
    """``(I − J_F⁺ J_F)(θ − q)`` over the free joints F: a joint at a limit whose descent direction points out of
    the limits is held (KKT: its multiplier takes the rest of the gradient)."""
    jac = _constrained_rows(robot, theta, kind)
    lo, hi = robot.joint_limits.unbind(-1)
    grad = theta - q
    free = torch.ones_like(theta)
    for _ in range(theta.shape[-1]):
        jf = jac * free[:, None, :]
        direction = (torch.linalg.pinv(jf) @ (jf @ grad[..., None]))[..., 0] - free * grad
        out = (free > 0) & (((theta <= lo + 1e-7) & (direction < 0)) | ((theta >= hi - 1e-7) & (direction > 0)))
        if not out.any():
            break
        free = torch.where(out, 0.0, free)
    return direction


def _problem(robot, n, seed, spread=0.3):
    theta = make_dataset(robot, sampling="joint", n=n, seed=seed).theta
    gen = torch.Generator().manual_seed(seed + 1)
    lo, hi = robot.joint_limits.unbind(-1)
    q = torch.maximum(torch.minimum(theta + spread * (2 * torch.rand(theta.shape, generator=gen,
                                                                     dtype=torch.float64) - 1), hi), lo)
    return theta, q, robot.fk_pose(theta)


def _with(solver, **changes):
    class Swap:
        def __enter__(self):
            self.saved = solver.settings
            solver.settings = solver.settings.replace(**changes)

        def __exit__(self, *exc):
            solver.settings = self.saved

    return Swap()


MASKS = {"full": None, "position": [1, 1, 1, 0, 0, 0], "spin": [1, 1, 1, 1, 1, 0]}


@pytest.mark.parametrize("arm, kind", [("iiwa", "full"), ("iiwa", "spin"), ("ur5", "position"), ("ur5", "spin")])
def test_near_lands_on_a_stationary_point_no_farther_than_the_known_solution(arm, kind, iiwa, ur5):
    robot, solver = {"iiwa": iiwa, "ur5": ur5}[arm]
    theta, q, target = _problem(robot, 60, seed=90)
    with _with(solver, posture_steps=STEPS):
        sol = solver.solve(target, mask=MASKS[kind], near=q)
    assert sol.converged.all()
    assert robot.within_limits(sol.theta).all()
    pose = robot.fk_pose(sol.theta)
    assert (pose[:, :3, 3] - target[:, :3, 3]).norm(dim=-1).max() <= 1e-6
    if kind == "full":
        assert (pose[:, :3, :3] - target[:, :3, :3]).abs().max() <= 1e-5
    if kind == "spin":
        assert (pose[:, :3, 2] - target[:, :3, 2]).norm(dim=-1).max() <= 1e-5
    grad = _projected_gradient(robot, sol.theta, q, kind).norm(dim=-1)
    assert (grad <= 10 * solver.settings.posture_tol).float().mean() >= 0.98
    mine, known = (sol.theta - q).norm(dim=-1), (theta - q).norm(dim=-1)
    assert (mine <= known + 1e-9).float().mean() >= 0.98
    assert mine.mean() <= known.mean()


def test_seven_joints_average_at_most_095_of_the_known_distance(iiwa):
    robot, solver = iiwa
    theta, q, target = _problem(robot, 100, seed=91)
    with _with(solver, posture_steps=STEPS):
        sol = solver.solve(target, near=q)
    mine, known = (sol.theta - q).norm(dim=-1), (theta - q).norm(dim=-1)
    assert sol.converged.all()
    assert (mine / known).mean() <= 0.95
    assert (mine <= known + 1e-9).float().mean() >= 0.99


def test_the_descent_moves_answers_that_are_not_stationary_and_never_away(iiwa):
    """Without the descent (``posture_steps=0``) some answers are not stationary; the descent moves them nearer, never
    farther, to a stationary point; a cap of one iteration lands in between."""
    robot, solver = iiwa
    theta, q, target = _problem(robot, 40, seed=92)
    dist, grad = {}, {}
    for steps in (0, 1, STEPS):
        with _with(solver, posture_steps=steps):
            sol = solver.solve(target, near=q)
        assert sol.converged.all()
        dist[steps] = (sol.theta - q).norm(dim=-1)
        grad[steps] = _projected_gradient(robot, sol.theta, q, "full").norm(dim=-1)
    assert (grad[0] > 1e-3).float().mean() >= 0.2
    assert (dist[1] <= dist[0] + 1e-9).all() and (dist[STEPS] <= dist[1] + 1e-9).all()
    assert (dist[STEPS] < dist[0] - 1e-4).float().mean() >= 0.2
    assert (grad[STEPS] <= 10 * solver.settings.posture_tol).float().mean() >= 0.97


def test_posture_tol_stops_the_descent_early(iiwa):
    """A loose tolerance leaves answers with a larger projected gradient than the default one."""
    robot, solver = iiwa
    theta, q, target = _problem(robot, 30, seed=93)
    with _with(solver, posture_steps=STEPS, posture_tol=0.05):
        loose = solver.solve(target, near=q)
    with _with(solver, posture_steps=STEPS):
        tight = solver.solve(target, near=q)
    g_loose = _projected_gradient(robot, loose.theta, q, "full").norm(dim=-1)
    g_tight = _projected_gradient(robot, tight.theta, q, "full").norm(dim=-1)
    assert g_tight.max() <= 0.05 + 1e-9 and (g_loose > 10 * IKSettings().posture_tol).any()
    assert ((tight.theta - q).norm(dim=-1) <= (loose.theta - q).norm(dim=-1) + 1e-9).float().mean() >= 0.9


def test_a_joint_held_at_its_limit_is_stationary_in_the_limits(iiwa):
    """q beyond a limit in one joint: the answers keep that joint within its limits, and the projected gradient over
    the joints that the limit does not hold vanishes."""
    robot, solver = iiwa
    theta, q, target = _problem(robot, 30, seed=94)
    lo, hi = robot.joint_limits.unbind(-1)
    near_limit = q.clone()
    near_limit[:, 2] = hi[2] + 0.5  # outside: the nearest in-limit answers sit at the limit or turn another way
    with _with(solver, posture_steps=STEPS):
        sol = solver.solve(target, near=near_limit)
    assert sol.converged.all() and robot.within_limits(sol.theta).all()
    grad = _projected_gradient(robot, sol.theta, near_limit, "full").norm(dim=-1)
    assert (grad <= 10 * solver.settings.posture_tol).float().mean() >= 0.9
