"""``solve_all``'s decoupled seeds (the spec's solve_all; :mod:`torchik.ik.decoupled`).

Two arms whose last three axes meet in one point: the PUMA 560 of ``urdf/`` (its first two axes meet too) and a 6R
arm written here whose first three axes are skew and tilted (no two parallel, none meeting). Two arms whose second,
third and fourth axes are parallel: the UR5 of ``urdf/`` and one written here with offsets along every axis and no
right angles. The references are the definitions: the wrist centre does not move with the last three joints, every
seed reaches the pose (forward kinematics of pytorch-kinematics), the joints a pose was made from are among its
seeds, and the PUMA's wrist flip ``(a + π, −b, c + π)`` of a seed is a seed.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import torch

from torchik import _numba
from torchik.ik import PoseIK, decoupled
from torchik.robots import load_robot

ROOT = Path(__file__).resolve().parents[1]


def _skew_urdf(wrist_offset: float = 0.0, third: str = "revolute", kind: str = "revolute") -> str:
    joints = [
        ("0 0 0.3", "0 0 0", kind),
        ("0.1 0.05 0.2", "1.4 0.2 0", kind),
        ("0.35 0.02 0.03", "0.1 0 0.4", third),
        ("0.05 0.3 0", "1.2 0.3 0.1", kind),
        (f"0 {wrist_offset} 0", "1.5708 0 0", kind),
        ("0 0 0", "-1.3 0 0", kind),
    ]
    parts = ['<?xml version="1.0"?>', '<robot name="skew6r">'] + [f'  <link name="l{i}"/>' for i in range(8)]
    for i, (xyz, rpy, kind) in enumerate(joints):
        limit = '<limit lower="-3.14" upper="3.14" effort="1" velocity="1"/>' if kind != "continuous" else ""
        if kind == "prismatic":
            limit = '<limit lower="-0.2" upper="0.2" effort="1" velocity="1"/>'
        parts.append(f'  <joint name="j{i + 1}" type="{kind}"><parent link="l{i}"/><child link="l{i + 1}"/>'
                     f'<origin xyz="{xyz}" rpy="{rpy}"/><axis xyz="0 0 1"/>{limit}</joint>')
    parts.append('  <joint name="tool" type="fixed"><parent link="l6"/><child link="l7"/>'
                 '<origin xyz="0 0 0.1"/></joint>')
    return "\n".join(parts + ["</robot>", ""])


def _parallel_urdf(tilt: float = 0.0) -> str:
    joints = [
        ("0 0 0.1", "0 0 0"), ("0.05 0.02 0.09", "1.3 0 0.2"), ("-0.4 0.01 0.03", f"{tilt} 0 0.3"),
        ("-0.35 0.02 0.05", "0 0 -0.5"), ("0.01 0 0.11", "1.4 0.1 0"), ("0 0.02 0.09", "-1.2 0 0.3"),
    ]
    parts = ['<?xml version="1.0"?>', '<robot name="parallel6r">'] + [f'  <link name="l{i}"/>' for i in range(8)]
    for i, (xyz, rpy) in enumerate(joints):
        parts.append(f'  <joint name="j{i + 1}" type="revolute"><parent link="l{i}"/><child link="l{i + 1}"/>'
                     f'<origin xyz="{xyz}" rpy="{rpy}"/><axis xyz="0 0 1"/>'
                     '<limit lower="-6.28" upper="6.28" effort="1" velocity="1"/></joint>')
    parts.append('  <joint name="tool" type="fixed"><parent link="l6"/><child link="l7"/>'
                 '<origin xyz="0 0 0.08"/></joint>')
    return "\n".join(parts + ["</robot>", ""])


@pytest.fixture(scope="module")
def parallel(tmp_path_factory):
    path = tmp_path_factory.mktemp("parallel") / "parallel6r.urdf"
    path.write_text(_parallel_urdf())
    return load_robot(path)


@pytest.fixture(scope="module")
def ur5():
    return load_robot(ROOT / "urdf" / "ur5.urdf")


@pytest.fixture(scope="module")
def skew(tmp_path_factory):
    path = tmp_path_factory.mktemp("skew") / "skew6r.urdf"
    path.write_text(_skew_urdf())
    return load_robot(path)


@pytest.fixture(scope="module")
def puma():
    return load_robot(ROOT / "urdf" / "puma560.urdf")


def _poses(robot, n, seed):
    g = torch.Generator().manual_seed(seed)
    lo, hi = robot.joint_limits.unbind(-1)
    theta = lo + (hi - lo) * torch.rand(n, robot.dof, generator=g, dtype=torch.float64)
    return theta, robot.fk_pose(theta)


def _gap(a, b):
    """Joint-wise distance modulo 2π, ``[..., dof] -> [...]``."""
    return np.abs(np.mod(a - b + np.pi, 2 * np.pi) - np.pi).max(-1)


def _compiled_seeds(goal, links, order, wrist):
    from torchik.ik._compiled.decoupled import decoupled as kernel

    out = np.zeros((decoupled.SEEDS, 6))
    ok = np.zeros(decoupled.SEEDS, dtype=np.bool_)
    n = kernel(np.ascontiguousarray(goal), links, order, wrist, out, ok)
    assert ok[:n].all() and not ok[n:].any()
    return out[:n]


def _backends():
    return ["torch", "compiled"] if _numba.ENV_ENABLED else ["torch"]


def _seeds(backend, goal, robot):
    links, order, wrist = decoupled.geometry(robot)
    if backend == "compiled":
        return [_compiled_seeds(g, links, order, wrist) for g in goal.numpy()]
    seeds, ok = decoupled.seeds(goal, links, order, wrist)
    return [s[k].numpy() for s, k in zip(seeds, ok)]


@pytest.mark.parametrize("name", ["puma", "skew"])
def test_the_wrist_centre_does_not_move_with_the_last_three_joints(name, request):
    robot = request.getfixturevalue(name)
    links, _, wrist = decoupled.geometry(robot)
    assert wrist.kind == decoupled.SPHERICAL and wrist.exact and wrist.intersecting == (name == "puma")
    theta, pose = _poses(robot, 20, seed=1)
    centre = (pose[:, :3, :3] @ torch.from_numpy(wrist.tool))+ pose[:, :3, 3]
    moved = theta.clone()
    moved[:, 3:] = torch.rand(20, 3, dtype=torch.float64) * 6 - 3
    pose2 = robot.fk_pose(moved)
    centre2 = (pose2[:, :3, :3] @ torch.from_numpy(wrist.tool)) + pose2[:, :3, 3]
    torch.testing.assert_close(centre2, centre, atol=1e-12, rtol=0)
    # ... and it moves with the fourth joint's frame: its distance from the third axis is fixed
    assert wrist.centre[:2] == pytest.approx([0.0, 0.0], abs=1e-12)


@pytest.mark.parametrize("backend", _backends())
@pytest.mark.parametrize("name", ["puma", "skew", "ur5", "parallel"])
def test_every_seed_reaches_the_pose_and_the_pose_s_own_joints_are_among_them(name, backend, request):
    robot = request.getfixturevalue(name)
    theta, pose = _poses(robot, 60, seed=2)
    counts = []
    for b, seeds in enumerate(_seeds(backend, pose, robot)):
        counts.append(len(seeds))
        assert len(seeds) % 2 == 0  # a generic pose: two wrists per position
        assert _gap(seeds, theta[b].numpy()).min() < 1e-9
        reached = robot.fk_pose(torch.from_numpy(seeds))
        torch.testing.assert_close(reached, pose[b].expand_as(reached), atol=1e-9, rtol=0)
        for i in range(len(seeds)):  # distinct
            assert (_gap(np.delete(seeds, i, 0), seeds[i]) > 1e-6).all()
        if name == "puma":  # the flip of each seed is a seed: Rx(a + π) Ry(−b) Rx(c + π) = Rx(a) Ry(b) Rx(c)
            flip = seeds.copy()
            flip[:, 3], flip[:, 4], flip[:, 5] = seeds[:, 3] + math.pi, -seeds[:, 4], seeds[:, 5] + math.pi
            assert all(_gap(seeds, f).min() < 1e-9 for f in flip)
    if name == "puma":
        assert counts == [8] * 60  # 4 arm configurations (shoulder and elbow) times 2 wrists
    assert max(counts) >= 8


@pytest.mark.skipif(not _numba.ENV_ENABLED, reason="numba is not installed")
@pytest.mark.parametrize("name", ["puma", "skew", "ur5", "parallel"])
def test_both_backends_give_the_same_seeds_in_the_same_order(name, request):
    robot = request.getfixturevalue(name)
    _, pose = _poses(robot, 40, seed=3)
    for a, b in zip(_seeds("compiled", pose, robot), _seeds("torch", pose, robot)):
        assert a.shape == b.shape
        np.testing.assert_allclose(a, b, atol=1e-9)


def _centre_jacobian_det(robot, wrist, theta):
    """det ∂c/∂(q0, q1, q2) of the wrist centre ``c`` by central differences."""
    tool = torch.from_numpy(wrist.tool)
    cols = []
    for j in range(3):
        d = torch.zeros(6, dtype=torch.float64)
        d[j] = 1e-6
        p = robot.fk_pose(torch.stack([theta + d, theta - d]))
        c = (p[:, :3, :3] @ tool) + p[:, :3, 3]
        cols.append((c[0] - c[1]) / 2e-6)
    return float(torch.linalg.det(torch.stack(cols, 1)))


@pytest.mark.parametrize("backend", _backends())
def test_two_positions_closer_than_the_grid_are_both_found(skew, backend):
    """Beside a fold of the position map (det ∂c/∂(q0, q1, q2) = 0), a pose has two positions whose q2 differ by far
    less than the grid's 2π/64: often between the same two grid points, with no sign change of g there."""
    links, _, wrist = decoupled.geometry(skew)
    rng = np.random.default_rng(4)
    made = []
    while len(made) < 24:
        theta = torch.from_numpy(rng.uniform(-2.5, 2.5, 6))
        qs = np.linspace(-math.pi, math.pi, 129)
        dets = []
        for q in qs:
            t = theta.clone()
            t[2] = q
            dets.append(_centre_jacobian_det(skew, wrist, t))
        change = [i for i in range(128) if dets[i] * dets[i + 1] < 0]
        if not change:
            continue
        lo, hi = qs[change[0]], qs[change[0] + 1]
        for _ in range(40):  # the fold, by bisection
            mid = 0.5 * (lo + hi)
            t = theta.clone()
            t[2] = mid
            if _centre_jacobian_det(skew, wrist, t) * dets[change[0]] > 0:
                lo = mid
            else:
                hi = mid
        for off in (2e-3, 5e-3, 1e-2):
            t = theta.clone()
            t[2] = lo + off
            made.append(t)
    theta = torch.stack(made)
    pose = skew.fk_pose(theta)
    for b, seeds in enumerate(_seeds(backend, pose, skew)):
        assert len(seeds) and _gap(seeds, theta[b].numpy()).min() < 1e-7, b
        q2 = np.sort(np.unique(np.round(seeds[:, 2], 9)))
        twin = np.abs(q2[:, None] - q2[None]) + np.eye(len(q2)) * 9
        assert twin.min() < 2 * math.pi / 64  # the pose's other position near the fold is there too


def test_the_decoupling_is_refused_where_it_does_not_hold(tmp_path, puma):
    def wrist_of(urdf):
        path = tmp_path / "arm.urdf"
        path.write_text(urdf)
        return decoupled.geometry(load_robot(path))[2]

    assert not wrist_of(_skew_urdf(wrist_offset=0.01)).used  # the last three axes miss each other by 1 cm
    near = wrist_of(_skew_urdf(wrist_offset=1e-5))
    assert near.used and not near.exact  # seeds first, then the search
    assert not wrist_of(_skew_urdf(third="prismatic")).used
    assert wrist_of(_skew_urdf(third="continuous")).exact
    assert wrist_of(_parallel_urdf()).kind == decoupled.PARALLEL and wrist_of(_parallel_urdf()).exact
    assert not wrist_of(_parallel_urdf(tilt=0.01)).used  # the third axis 10 mrad off the second
    near = wrist_of(_parallel_urdf(tilt=1e-5))
    assert near.used and not near.exact
    assert decoupled.geometry(load_robot(ROOT / "urdf" / "ur5.urdf"))[2].kind == decoupled.PARALLEL
    for name in ("iiwa14", "planar2r"):  # 7 joints; 2 joints
        assert not decoupled.geometry(load_robot(ROOT / "urdf" / f"{name}.urdf"))[2].used
    with pytest.raises(TypeError, match="decouple"):
        PoseIK(puma, decouple=1)


@pytest.mark.parametrize("backend", _backends())
@pytest.mark.parametrize("name", ["puma560", "ur5"])
def test_solve_all_ends_with_the_decoupled_solutions(pose_ik_512, backend, name):
    """On the PUMA and the UR5 (both exact) the search refines at most the 16 decoupled seeds and returns every one
    that lies inside the limits; without the decoupling it returns none that the decoupling misses."""
    robot, solver = pose_ik_512(name)
    solver.backend = backend
    theta, pose = _poses(robot, 40, seed=5)
    settings = solver.settings
    try:
        found = solver.solve_all(pose, max_solutions=16)
        solver.settings = settings.replace(decouple=False)
        searched = solver.solve_all(pose, max_solutions=16)
    finally:
        solver.settings = settings
    assert (found.seeds <= decoupled.SEEDS).all()
    lo, hi = (t.numpy() for t in robot.joint_limits.unbind(-1))
    seeds = _seeds("torch", pose, robot)
    for b in range(40):
        mine = found.theta[b][found.converged[b]].numpy()
        inside = []
        for s in seeds[b]:  # the seed moved into the limits by 2π where that lands inside
            s = np.where(s < lo, s + 2 * np.pi, np.where(s > hi, s - 2 * np.pi, s))
            if ((s >= lo) & (s <= hi)).all():
                inside.append(s)
        assert len(mine) == len(inside)
        for s in inside:
            assert _gap(mine, s).min() < 1e-6
        other = searched.theta[b][searched.converged[b]].numpy()
        for s in other:  # LM's answers lie within the tolerances: near a wrist singularity 1e-3 rad apart
            assert _gap(mine, s).min() < 1e-2


@pytest.mark.parametrize("backend", _backends())
def test_solve_all_keeps_every_decoupled_solution_of_continuous_joints(tmp_path, backend):
    """Continuous joints (the Kinova Jaco's) are wrapped into their window: a decoupled seed that converges in 0
    steps with a joint at, say, −3.3 rad is the solution at 2.98, not one outside the limits."""
    path = tmp_path / "continuous.urdf"
    path.write_text(_skew_urdf(kind="continuous", third="continuous"))
    robot = load_robot(path)
    assert decoupled.geometry(robot)[2].exact
    solver = PoseIK(robot, prototypes=256, samples=2000, seed=0, backend=backend).fit()
    theta, pose = _poses(robot, 30, seed=6)
    found = solver.solve_all(pose, max_solutions=16)
    for b in range(30):
        mine = found.theta[b][found.converged[b]].numpy()
        assert len(mine) == len(_seeds("torch", pose[b : b + 1], robot)[0])  # no limits: every seed is a solution
        assert _gap(mine, theta[b].numpy()).min() < 1e-6
        assert (np.abs(mine) <= math.pi).all()


VENDOR = ROOT / "tests" / "data" / "vendor"


def _eaik_solutions(robot, pose):
    """EAIK's closed-form solutions of ``pose [4, 4]`` that are not least-squares approximations, each moved by 2π
    into the limits where one representative lies inside (the others dropped)."""
    eaik = pytest.importorskip("eaik.IK_Homogeneous")
    origins, joint, axis, _ = robot.serial_chain_arrays()
    frame, frames = np.eye(4), []
    for step in range(len(joint)):
        frame = frame @ origins[step]
        if joint[step] >= 0:  # EAIK turns each joint about its frame's z axis
            z = axis[joint[step]] / np.linalg.norm(axis[joint[step]])
            x = np.cross(z, [1.0, 0.0, 0.0] if abs(z[0]) < 0.9 else [0.0, 1.0, 0.0])
            x /= np.linalg.norm(x)
            turn = np.eye(4)
            turn[:3, :3] = np.stack([x, np.cross(z, x), z], axis=1)
            frames.append(frame @ turn)
    result = eaik.HomogeneousRobot(np.stack(frames + [frame])).IK(pose)
    lo, hi = (t.numpy() for t in robot.joint_limits.unbind(-1))
    out = []
    for q, ls in zip(result.Q, result.is_LS):
        rep = lo + np.mod(np.asarray(q) - lo, 2 * np.pi)
        if not ls and (rep <= hi).all():
            out.append(rep)
    return out


@pytest.mark.parametrize("backend", _backends())
@pytest.mark.parametrize("name, end, intersecting", [("irb120", "tool0", True), ("lrmate200id", "tool0", False),
                                                     ("j2s6s200", "j2s6s200_end_effector", True)])
def test_vendor_arms_get_every_analytic_solution_within_the_limits(name, end, intersecting, backend):
    """ABB, Fanuc and Kinova arms (trees, axes turning about −x, continuous joints, limits that exclude 0): on 25
    poses ``solve_all`` returns each of EAIK's in-limit solutions, and nothing else, from the decoupling alone."""
    robot = load_robot(VENDOR / f"{name}.urdf", end_link=end)
    dec = decoupled.geometry(robot)[2]
    assert dec.kind == decoupled.SPHERICAL and dec.exact and dec.intersecting == intersecting
    solver = PoseIK(robot, prototypes=256, samples=2000, seed=0, backend=backend).fit()
    theta, pose = _poses(robot, 25, seed=7)
    found = solver.solve_all(pose, max_solutions=16)
    assert (found.seeds[:, 0] <= decoupled.SEEDS).all()
    for b in range(25):
        mine = found.theta[b][found.converged[b]].numpy()
        reference = _eaik_solutions(robot, pose[b].numpy())
        assert len(mine) == len(reference), b
        for q in reference:
            assert _gap(mine, q).min() < 1e-5, b


def test_a_wrist_that_nearly_meets_seeds_first_and_searches_on(tmp_path):
    """Last three axes 10 µm apart (1e-5 of the reach, within 1e-3): the decoupled seeds are close, not exact, so LM
    refines them and the search goes on after them (more seeds than the 16 decoupled ones on some targets)."""
    path = tmp_path / "near.urdf"
    path.write_text(_skew_urdf(wrist_offset=1e-5))
    robot = load_robot(path)
    dec = decoupled.geometry(robot)[2]
    assert dec.used and not dec.exact
    solver = PoseIK(robot, prototypes=256, samples=2000, seed=0).fit()
    theta, pose = _poses(robot, 20, seed=8)
    found = solver.solve_all(pose, max_solutions=16)
    assert (found.seeds[:, 0] > decoupled.SEEDS).any()
    for b in range(20):
        mine = found.theta[b][found.converged[b]].numpy()
        assert _gap(mine, theta[b].numpy()).min() < 1e-3  # LM's tolerances, not 0: the seeds are not exact
        reached = robot.fk_pose(torch.from_numpy(mine))
        assert (reached[:, :3, 3] - pose[b, :3, 3]).norm(dim=-1).max() < 1e-5


def test_the_geometry_is_kept_per_robot(puma, skew):
    """The torch backend asks for it on every call: computed once per robot, each robot its own."""
    first = decoupled.geometry(puma)
    assert decoupled.geometry(puma) is first
    assert decoupled.geometry(skew)[2].intersecting is False and first[2].intersecting is True
