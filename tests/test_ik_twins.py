"""``solve_all``'s twin seeds (the spec's solve_all, Twins): near a fold of the inverse map, the answer's twin; and
its flip seeds (Flips): the wrist's other solution.

The arm: a base joint about z, shoulder and elbow about y with links of 0.4 and 0.35 m along x, and an XYX wrist
whose axes meet at the forearm's end. Nearly stretched (a small elbow angle θ3), the elbow-up and elbow-down
solutions lie close together; the twin is written here from the planar triangle and the wrist's Euler angles.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from torchik import _numba
from torchik.ik import PoseIK
from torchik.ik import _torch
from torchik.robots import load_robot

L2, L3, TOOL = 0.4, 0.35, 0.1
URDF = f"""<?xml version="1.0"?>
<robot name="twin_arm">
  <link name="base"/><link name="l1"/><link name="l2"/><link name="l3"/><link name="l4"/><link name="l5"/>
  <link name="l6"/><link name="tool"/>
  <joint name="j1" type="revolute"><parent link="base"/><child link="l1"/><origin xyz="0 0 0.3"/>
    <axis xyz="0 0 1"/><limit lower="-3.1" upper="3.1" effort="1" velocity="1"/></joint>
  <joint name="j2" type="revolute"><parent link="l1"/><child link="l2"/><origin xyz="0 0 0"/>
    <axis xyz="0 1 0"/><limit lower="-3.1" upper="3.1" effort="1" velocity="1"/></joint>
  <joint name="j3" type="revolute"><parent link="l2"/><child link="l3"/><origin xyz="{L2} 0 0"/>
    <axis xyz="0 1 0"/><limit lower="-3.1" upper="3.1" effort="1" velocity="1"/></joint>
  <joint name="j4" type="revolute"><parent link="l3"/><child link="l4"/><origin xyz="{L3} 0 0"/>
    <axis xyz="1 0 0"/><limit lower="-3.1" upper="3.1" effort="1" velocity="1"/></joint>
  <joint name="j5" type="revolute"><parent link="l4"/><child link="l5"/><origin xyz="0 0 0"/>
    <axis xyz="0 1 0"/><limit lower="-3.1" upper="3.1" effort="1" velocity="1"/></joint>
  <joint name="j6" type="revolute"><parent link="l5"/><child link="l6"/><origin xyz="0 0 0"/>
    <axis xyz="1 0 0"/><limit lower="-3.1" upper="3.1" effort="1" velocity="1"/></joint>
  <joint name="tool" type="fixed"><parent link="l6"/><child link="tool"/><origin xyz="{TOOL} 0 0"/></joint>
</robot>
"""
THETA = np.array([0.3, -0.4, 0.12, 0.5, 0.7, -0.2])


def _rx(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def _ry(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def _rz(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def _fk(q) -> np.ndarray:
    """The arm's pose from its geometry: Rz(q1) at 0.3 m, Ry(q2), 0.4 m, Ry(q3), 0.35 m, Rx(q4) Ry(q5) Rx(q6), 0.1 m."""
    r03 = _rz(q[0]) @ _ry(q[1] + q[2])
    wrist = np.array([0, 0, 0.3]) + _rz(q[0]) @ _ry(q[1]) @ np.array([L2, 0, 0]) + r03 @ np.array([L3, 0, 0])
    rot = r03 @ _rx(q[3]) @ _ry(q[4]) @ _rx(q[5])
    pose = np.eye(4)
    pose[:3, :3], pose[:3, 3] = rot, wrist + rot @ np.array([TOOL, 0, 0])
    return pose


def _twin(q) -> np.ndarray:
    """The other elbow of ``q``: θ3' = −θ3, θ2' = θ2 + 2β with β the angle at the shoulder between the upper arm
    and the wrist centre; the wrist re-solved for R36' = Ry(θ2 + θ3 − θ2' − θ3') R36 (XYX Euler angles, the branch
    of the same sign of θ5)."""
    beta = math.atan2(L3 * math.sin(q[2]), L2 + L3 * math.cos(q[2]))
    q2, q3 = q[1] + 2 * beta, -q[2]
    r36 = _ry(q[1] + q[2] - q2 - q3) @ _rx(q[3]) @ _ry(q[4]) @ _rx(q[5])
    b = math.copysign(math.acos(np.clip(r36[0, 0], -1, 1)), q[4])
    a = math.atan2(r36[1, 0] / math.sin(b), -r36[2, 0] / math.sin(b))
    c = math.atan2(r36[0, 1] / math.sin(b), r36[0, 2] / math.sin(b))
    return np.array([q[0], q2, q3, a, b, c])


@pytest.fixture(scope="module")
def arm(tmp_path_factory):
    path = tmp_path_factory.mktemp("twin") / "twin_arm.urdf"
    path.write_text(URDF)
    return load_robot(path)


def test_the_reference_twin_reaches_the_same_pose_and_the_robot_agrees(arm):
    twin = _twin(THETA)
    assert np.abs(twin - THETA).max() > 0.1  # a distinct solution, ...
    assert np.abs(twin - THETA).max() < 1.0  # ... close by: the arm is nearly stretched
    np.testing.assert_allclose(_fk(twin), _fk(THETA), atol=1e-12)
    np.testing.assert_allclose(arm.fk_pose(torch.from_numpy(THETA)[None])[0].numpy(), _fk(THETA), atol=1e-12)


def _refined(arm, seed, goal):
    solver = PoseIK(arm, backend="torch")
    b = _torch.lifted(_torch.bounds(arm, torch.float64, torch.device("cpu")))
    r = _torch.lm_rows(arm, seed[None], goal[None], torch.ones(1, 6, dtype=torch.float64),
                       torch.zeros(1, dtype=torch.bool), b, solver.settings, stall=False)
    assert bool(r.converged[0])
    return r.theta[0].numpy()


def test_the_twin_seed_lies_across_the_fold_and_refines_to_the_twin(arm):
    goal = torch.from_numpy(_fk(THETA))
    b = _torch.lifted(_torch.bounds(arm, torch.float64, torch.device("cpu")))
    seed, use = _torch.twin_seeds(arm, torch.from_numpy(THETA)[None], goal[None], b, 1.0)
    twin = _twin(THETA)
    assert bool(use[0])
    # the second-order model: the seed is much nearer the twin than the answer it came from
    assert np.abs(seed[0].numpy() - twin).max() < 0.2 * np.abs(THETA - twin).max()
    np.testing.assert_allclose(_refined(arm, seed[0], goal), twin, atol=1e-6)
    _, use = _torch.twin_seeds(arm, torch.from_numpy(THETA)[None], goal[None], b, 0.05)
    assert not bool(use[0])  # the twin lies farther than that along the fold direction


@pytest.mark.skipif(not _numba.ENV_ENABLED, reason="numba is not installed")
def test_the_compiled_twin_seed_is_the_torch_one(arm):
    from torchik.ik import _compiled as c
    from torchik.ik._compiled.branches import twin_seed
    from torchik.ik._compiled.lm import workspace

    solver = PoseIK(arm, prototypes=64).fit()
    _, a, params = solver._record()[:3]
    goal = _fk(THETA)
    out = np.empty(6)
    assert twin_seed(THETA.copy(), goal, c.lifted(a), params._replace(twin_radius=1.0), workspace(6, 12), out)
    b = _torch.lifted(_torch.bounds(arm, torch.float64, torch.device("cpu")))
    seed, _ = _torch.twin_seeds(arm, torch.from_numpy(THETA)[None], torch.from_numpy(goal)[None], b, 1.0)
    np.testing.assert_allclose(out, seed[0].numpy(), atol=1e-9)


@pytest.mark.parametrize("backend", ["torch", "compiled"])
def test_solve_all_finds_the_twin_near_the_fold(arm, backend):
    if backend == "compiled" and not _numba.ENV_ENABLED:
        pytest.skip("numba is not installed")
    solver = PoseIK(arm, seed=0, backend=backend).fit(progress=False)
    goal = torch.from_numpy(_fk(THETA))[None]
    found = solver.solve_all(goal, max_solutions=16)
    mine = found.theta[0][found.converged[0]].numpy()
    for ref in (THETA, _twin(THETA)):
        gap = np.abs(np.mod(mine - ref + np.pi, 2 * np.pi) - np.pi).max(-1)
        assert (gap < 1e-5).any(), (backend, ref)


def test_the_flip_is_the_wrists_other_solution(arm):
    # Rx(a + π) Ry(−b) Rx(c + π) = Rx(a) Ry(b) Rx(c): Rx(π) Ry(−b) = Ry(b) Rx(π), and Rx(π) Rx(c + π) = Rx(c)
    from torchik.ik._compiled.branches import flipped

    flip = THETA.copy()
    flip[3:] = THETA[3] + math.pi, -THETA[4], THETA[5] + math.pi
    np.testing.assert_allclose(_fk(flip), _fk(THETA), atol=1e-12)
    out = np.empty(6)
    flipped(THETA.copy(), out)
    np.testing.assert_allclose(out, flip, atol=0)


@pytest.mark.parametrize("backend", ["torch", "compiled"])
@pytest.mark.parametrize("flips", [True, False])
def test_solve_all_seeds_the_first_answers_flip(arm, backend, flips):
    """With one sibling slot (each prototype's own θ) and one source, the search finds one answer; its flip, a solution
    here, is found through the flip seed only (within the limits: every joint's range is (−3.1, 3.1)). The
    decoupling is off: it would find every solution of this spherical wrist first."""
    if backend == "compiled" and not _numba.ENV_ENABLED:
        pytest.skip("numba is not installed")
    solver = PoseIK(arm, seed=0, backend=backend, wrist_flips=flips, siblings=1, sibling_sources=1,
                    twin_radius=0.0, branches=16, decouple=False).fit()  # one slot: a branch count of 1
    rng = np.random.default_rng(1)
    theta = rng.uniform(-1.2, 1.2, (8, 6))
    goal = torch.from_numpy(np.stack([_fk(q) for q in theta]))
    found = solver.solve_all(goal, max_solutions=16)
    checked = 0
    for b in range(len(theta)):
        mine = found.theta[b][found.converged[b]].numpy()
        if not len(mine):
            continue
        flip = mine[0].copy()
        flip[3:] = mine[0][3] + math.pi, -mine[0][4], mine[0][5] + math.pi
        flip = np.mod(flip + math.pi, 2 * math.pi) - math.pi
        if np.abs(flip).max() >= 3.1:
            continue  # outside the limits: not a solution to return
        checked += 1
        np.testing.assert_allclose(_fk(flip), goal[b].numpy(), atol=1e-5)  # the answer is within the tolerances
        gap = np.abs(np.mod(mine - flip + np.pi, 2 * np.pi) - np.pi).max(-1)
        assert bool((gap < 1e-4).any()) == flips, (b, mine)
    assert checked >= 4


def test_the_twin_seed_does_not_move_with_an_answers_error_within_the_tolerances(arm):
    """An answer is only within the tolerances (1e-6) of its pose: the second difference must subtract its error,
    which divided by ε² = 1e-6 would otherwise bias the curvature by up to 2 and move the seed by tenths of a rad."""
    goal = torch.from_numpy(_fk(THETA))
    b = _torch.lifted(_torch.bounds(arm, torch.float64, torch.device("cpu")))
    exact, _ = _torch.twin_seeds(arm, torch.from_numpy(THETA)[None], goal[None], b, 1.0)
    off = torch.from_numpy(THETA + 1e-6 * np.array([1.0, -1.0, 0.5, 0.3, -0.7, 0.2]))[None]
    near, use = _torch.twin_seeds(arm, off, goal[None], b, 1.0)
    assert bool(use[0])
    assert (near - exact).abs().max() < 1e-3
