"""The sibling table: built by ``fit`` (with progress), saved in the solver file and loaded with it, so that no
``near``, ``solve_path`` or ``solve_all`` call builds anything; what it holds, checked against forward kinematics and
EAIK's analytic solutions."""

import math
import warnings
from pathlib import Path

import numpy as np
import pytest
import torch

from torchik import _numba
from torchik.cli import main
from torchik.ik import PoseIK, backends, tables
from torchik.robots import load_robot

URDF = Path(__file__).resolve().parents[1] / "urdf"


@pytest.fixture(scope="module")
def ur5():
    robot = load_robot(URDF / "ur5.urdf")
    return robot, PoseIK(robot, prototypes=64, samples=600, seed=0).fit()


def _residuals(robot, theta, pose):
    """Forward-kinematics residuals of joints ``theta [..., 6]`` against poses ``pose [..., 3, 4]``: (m, rad)."""
    fk = robot.fk_pose(theta)
    pos = (fk[..., :3, 3] - pose[..., :3, 3]).norm(dim=-1)
    # ‖R − R*‖_F = 2√2 sin(φ/2)
    chord = (fk[..., :3, :3] - pose[..., :3, :3]).flatten(-2).norm(dim=-1) / (2 * math.sqrt(2))
    return pos, 2 * torch.asin(chord.clamp(max=1.0))


def _wrapped_gap(a, b):
    """Largest joint difference modulo 2π (every UR5 joint is revolute)."""
    return (torch.remainder(a - b + math.pi, 2 * math.pi) - math.pi).abs().amax(-1)


def test_fit_builds_the_table_every_kept_sibling_solves_its_prototype(ur5):
    """Each kept sibling reaches its prototype's stored pose (forward kinematics, 1e-6 m / 1e-6 rad), lies within the
    limits widened by ``sibling_margin``, differs from the other kept ones by more than ``separation`` modulo 2π,
    and the first slot is the prototype itself."""
    robot, solver = ur5
    sibling, ok = solver._siblings
    q, dof = solver.theta_.shape
    s = solver.settings
    assert sibling.shape == (q, s.siblings, dof) and ok.shape == (q, s.siblings)
    assert bool(ok[:, 0].all()) and _wrapped_gap(sibling[:, 0], solver.theta_).max() < 1e-9
    assert float(ok.sum(-1).double().mean()) > 4  # the UR5 has 8 branches for a generic pose
    pose = solver.pose_[:, None].expand(-1, s.siblings, -1, -1)
    pos, rot = _residuals(robot, sibling[ok], pose[ok])
    assert float(pos.max()) <= s.tol * 1.01 and float(rot.max()) <= s.rot_tol * 1.01
    lo, hi = robot.joint_limits.unbind(-1)
    beyond = torch.maximum(lo - sibling[ok], sibling[ok] - hi).clamp_min(0).amax(-1)
    assert float(beyond.max()) <= s.sibling_margin
    for k in range(q):
        kept = sibling[k][ok[k]]
        gap = _wrapped_gap(kept[:, None], kept[None])
        gap.fill_diagonal_(math.inf)
        assert float(gap.min()) > s.separation


def test_the_table_holds_the_analytic_solutions_of_each_prototype(ur5):
    """Against EAIK's closed-form UR5 solutions of each prototype's pose (those within the limits widened by the
    margin, not its least-squares approximations): the table holds nearly all of them."""
    eaik = pytest.importorskip("eaik.IK_Homogeneous")
    robot, solver = ur5
    origins, joint, axis, _ = robot.serial_chain_arrays()
    pose, frames = np.eye(4), []
    for step in range(len(joint)):
        pose = pose @ origins[step]
        if joint[step] >= 0:
            assert np.allclose(axis[joint[step]], [0, 0, 1])  # EAIK turns each joint frame about its z axis
            frames.append(pose)
    model = eaik.HomogeneousRobot(np.stack(frames + [pose]))
    sibling, ok = solver._siblings
    lo, hi = (t.numpy() for t in robot.joint_limits.unbind(-1))
    margin = solver.settings.sibling_margin
    found = total = 0
    for k in range(solver.theta_.shape[0]):
        target = np.eye(4)
        target[:3] = solver.pose_[k].numpy()
        res = model.IK(target)
        mine = sibling[k][ok[k]].numpy()
        for sol, ls in zip(res.Q, res.is_LS):
            if ls:
                continue
            # a representative modulo 2π within the widened limits
            rep = lo - margin + np.mod(np.asarray(sol) - (lo - margin), 2 * np.pi)
            if (rep > hi + margin).any():
                continue
            total += 1
            gap = np.abs(np.mod(mine - np.asarray(sol) + np.pi, 2 * np.pi) - np.pi).max(-1)
            found += bool((gap < 1e-4).any())
    assert total > 4 * solver.theta_.shape[0]
    assert found / total >= 0.97


def test_fit_reports_the_table_on_stderr(capsys):
    robot = load_robot(URDF / "ur5.urdf")
    PoseIK(robot, prototypes=32, samples=300, seed=0).fit()
    assert capsys.readouterr().err == ""
    PoseIK(robot, prototypes=32, samples=300, seed=0).fit(progress=True)
    err = capsys.readouterr().err
    assert "PoseIK.fit ur5: 2/2 stages (seed tables)" in err
    assert "PoseIK.fit ur5 sibling table: 0/3 stages" in err and "sibling table: 3/3 stages" in err


def test_a_loaded_solver_builds_nothing(ur5, tmp_path, monkeypatch):
    """``near``, ``solve_path`` and ``solve_all`` of a loaded solver read the saved table: the builder is never
    called, no warning is given, and the answers are those of the fitted solver."""
    robot, solver = ur5
    path = tmp_path / "ur5.pt"
    solver.save(path)

    def refuse(*args, **kwargs):
        raise AssertionError("the sibling table was built again")

    monkeypatch.setattr(tables, "with_siblings", refuse)
    monkeypatch.setattr(tables, "sibling_table", refuse)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        loaded = PoseIK.load(path, robot)
        theta = torch.tensor([[0.3, -1.0, 1.2, -0.4, 0.9, 0.2], [1.0, -0.5, -1.1, 0.3, -0.8, 2.0]],
                             dtype=torch.float64)
        target = robot.fk_pose(theta)
        every = loaded.solve_all(target, max_solutions=8)
        near = loaded.solve(target, near=theta + 0.2)
        path_sol = loaded.solve_path(target, theta[0] + 0.05)
    for mine, fitted in zip(loaded._siblings, solver._siblings):
        assert torch.equal(mine, fitted)
    reference = solver.solve_all(target, max_solutions=8)
    assert torch.equal(every.converged, reference.converged)
    assert torch.equal(every.theta.nan_to_num(), reference.theta.nan_to_num())
    assert bool(near.converged.all()) and bool(path_sol.converged.all())


def test_settings_without_sources_build_and_save_an_empty_table(tmp_path):
    robot = load_robot(URDF / "ur5.urdf")
    solver = PoseIK(robot, prototypes=32, samples=300, seed=0, sibling_sources=0).fit()
    assert solver._siblings[0].shape == (32, 0, 6)
    solver.save(tmp_path / "none.pt")
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # an empty table that the settings do not read is not a missing one
        loaded = PoseIK.load(tmp_path / "none.pt", robot)
    assert loaded._siblings[0].shape == (32, 0, 6)


@pytest.mark.skipif(not _numba.ENV_ENABLED, reason="numba is not installed (the 'fast' extra)")
def test_the_compiled_and_torch_builds_agree(ur5):
    """The table's LM on the compiled kernels and on the torch backend: the same siblings kept, the same joints to
    rounding (a fit does not depend on what is installed)."""
    robot, solver = ur5
    seeded = solver._table_tensors()
    from torchik.ik import _torch

    t = _torch.Tables(*seeded)
    kin = robot.geometric.to(dtype=torch.float64, device="cpu")
    compiled = backends.sibling_tables(kin, t, solver.settings, "compiled")
    plain = backends.sibling_tables(kin, t, solver.settings, "torch")
    assert torch.equal(compiled.sibling_ok, plain.sibling_ok)
    assert float((compiled.sibling - plain.sibling).abs().max()) < 1e-8
    assert torch.equal(compiled.sibling_ok, solver._siblings[1])


def test_cli_fit_shows_the_table_unless_quiet(tmp_path, capsys):
    args = ["ik", "fit", "--robot", str(URDF / "ur5.urdf"), "--samples", "300", "--test", "4"]
    assert main([*args, "--out", str(tmp_path / "a.pt")]) == 0
    assert "sibling table" in capsys.readouterr().err
    assert main([*args, "--out", str(tmp_path / "b.pt"), "--quiet"]) == 0
    assert capsys.readouterr().err == ""
