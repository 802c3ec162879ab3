"""Calibration: a "real" arm is written here as a URDF whose joint origins and zero offsets are moved (XML edited with
SciPy rotations, not with torchik's calibration code), optionally with a joint deflection written from its formula;
calibration must recover its kinematics from samples of it."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import torch
from lxml import etree
from scipy.spatial.transform import Rotation

from torchik.calibration import (
    CalibratedRobot, calibrate, load_calibration, read_measurements, update, write_measurements,
)
from torchik.ik import PoseIK
from torchik.robots import load_robot

F64 = torch.float64
ROOT = Path(__file__).resolve().parents[1]


def perturbed_urdf(robot, seed: int, dt=2e-3, dr=math.radians(0.3), doff=math.radians(0.3)) -> bytes:
    """The robot's URDF with every chain joint's origin moved by up to dt (m) and dr (rad about a random axis) and
    each revolute joint turned about its axis by up to doff (a zero offset: the joint reads θ where it is at θ + δ)."""
    rng = np.random.default_rng(seed)
    root = etree.fromstring(Path(robot.urdf_path).read_bytes())
    names = {robot.chain.find_frame(f).joint.name for f in robot.chain.get_frame_names(exclude_fixed=False)[1:]}
    for joint in root.iter("joint"):
        if joint.get("name") not in names:
            continue
        origin = joint.find("origin")
        if origin is None:
            origin = etree.SubElement(joint, "origin")
        xyz = np.array([float(v) for v in (origin.get("xyz") or "0 0 0").split()])
        rpy = np.array([float(v) for v in (origin.get("rpy") or "0 0 0").split()])
        rot = Rotation.from_euler("xyz", rpy).as_matrix()  # URDF: R = Rz(y) Ry(p) Rx(r), extrinsic x-y-z
        xyz = xyz + rng.uniform(-dt, dt, 3)
        rot = rot @ Rotation.from_rotvec(rng.uniform(-dr, dr, 3)).as_matrix()
        if joint.get("type") in ("revolute", "continuous"):
            axis = np.array([float(v) for v in joint.find("axis").get("xyz").split()])
            rot = rot @ Rotation.from_rotvec(axis / np.linalg.norm(axis) * rng.uniform(-doff, doff)).as_matrix()
        origin.set("xyz", " ".join(repr(float(v)) for v in xyz))
        origin.set("rpy", " ".join(repr(float(v)) for v in Rotation.from_matrix(rot).as_euler("xyz")))
    return etree.tostring(root)


def real_arm(robot, tmp_path: Path, seed: int):
    path = tmp_path / f"real_{seed}.urdf"
    path.write_bytes(perturbed_urdf(robot, seed))
    return load_robot(path, base_link=robot.base_link, end_link=robot.end_link)


def uniform(robot, n: int, seed: int) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    lo, hi = robot.joint_limits.unbind(-1)
    return lo + (hi - lo) * torch.rand(n, robot.dof, generator=g, dtype=F64)


def deflected(real, theta: torch.Tensor, c: float = math.radians(0.05)) -> torch.Tensor:
    """Poses of the real arm whose joints 2 and 3 sag under gravity: δq2 = c cos(q2) + c/2 cos(q2 + q3),
    δq3 = c/2 cos(q2 + q3) (the classic shoulder/elbow compliance)."""
    q = theta.clone()
    q[:, 1] = q[:, 1] + c * torch.cos(theta[:, 1]) + 0.5 * c * torch.cos(theta[:, 1] + theta[:, 2])
    q[:, 2] = q[:, 2] + 0.5 * c * torch.cos(theta[:, 1] + theta[:, 2])
    return real.fk_pose(q)


@pytest.fixture(scope="module")
def puma_case(tmp_path_factory):
    nominal = load_robot("puma560")
    real = real_arm(nominal, tmp_path_factory.mktemp("puma"), 3)
    theta = uniform(nominal, 600, 0)
    cal = calibrate(nominal, theta, real.fk_pose(theta), residual=None, holdout=0.25)
    return nominal, real, cal


@pytest.fixture(scope="module")
def deflection_case(tmp_path_factory):
    nominal = load_robot("urdf/ur5.urdf") if (ROOT / "urdf/ur5.urdf").is_file() else load_robot("hp6")
    real = real_arm(nominal, tmp_path_factory.mktemp("ur5"), 5)
    theta = uniform(nominal, 1500, 1)
    poses = deflected(real, theta)
    g = torch.Generator().manual_seed(2)
    poses[:, :3, 3] += 20e-6 * torch.randn(poses.shape[0], 3, generator=g, dtype=F64)
    geometric = calibrate(nominal, theta, poses, residual=None)
    full = calibrate(nominal, theta, poses)
    return nominal, real, geometric, full


def test_geometric_recovers_exact_arm(puma_case):
    nominal, real, cal = puma_case
    assert isinstance(cal, CalibratedRobot) and cal.residual is None
    theta = uniform(nominal, 300, 9)
    before = (nominal.fk_pose(theta) - real.fk_pose(theta))[:, :3, 3].norm(dim=-1)
    after = (cal.fk_pose(theta) - real.fk_pose(theta))[:, :3, 3].norm(dim=-1)
    rot = (cal.fk_pose(theta)[:, :3, :3] - real.fk_pose(theta)[:, :3, :3]).abs().amax()
    assert float(before.median()) > 1e-3  # the nominal arm is off by millimetres
    assert float(after.max()) < 1e-8 and float(rot) < 1e-8  # noise-free data: the same kinematics
    assert cal.report.n_holdout == 150 and cal.report.stats("holdout/calibrated")["max"] < 1e-8
    assert 0 < cal.report.n_identifiable < len(cal.report.names)
    assert np.all((cal.report.identifiability >= -1e-12) & (cal.report.identifiability <= 1 + 1e-12))


def test_corrected_urdf_and_file_round_trip(puma_case, tmp_path):
    nominal, real, cal = puma_case
    theta = uniform(nominal, 50, 4)
    exported = cal.export_urdf(tmp_path / "cal.urdf")
    again = load_robot(exported)
    assert torch.allclose(again.fk_pose(theta), cal.fk_pose(theta), atol=1e-12)
    with pytest.raises(ValueError, match="exists"):
        cal.export_urdf(exported)
    cal.save(tmp_path / "cal.pt")
    loaded = load_calibration(tmp_path / "cal.pt")
    assert torch.equal(loaded.fk_pose(theta), cal.fk_pose(theta))
    assert loaded.report.summary() == cal.report.summary()
    assert loaded.parameters == cal.parameters
    with pytest.raises(ValueError, match="not a torchik calibration"):
        torch.save({"x": 1}, tmp_path / "other.pt")
        load_calibration(tmp_path / "other.pt")


def test_exported_urdf_keeps_visuals(tmp_path):
    nominal = load_robot("urdf/ur5.urdf")
    text = Path(nominal.urdf_path).read_bytes()
    theta = uniform(nominal, 200, 5)
    real = real_arm(nominal, tmp_path, 1)
    cal = calibrate(nominal, theta, real.fk_pose(theta), residual=None)
    out = cal.export_urdf(tmp_path / "ur5_cal.urdf").read_bytes()
    assert out.count(b"<visual") == text.count(b"<visual") and out.count(b"<link") == text.count(b"<link")


def test_learned_residual_beats_geometry_under_deflection(deflection_case):
    nominal, real, geometric, full = deflection_case
    assert full.residual is not None
    theta = uniform(nominal, 400, 11)
    truth = deflected(real, theta)[:, :3, 3]
    err = {name: (r.fk_pose(theta)[:, :3, 3] - truth).norm(dim=-1) for name, r in
           (("nominal", nominal), ("geometric", geometric), ("full", full))}
    assert float(err["nominal"].median()) > 2e-3
    assert float(err["full"].median()) < 0.5 * float(err["geometric"].median())
    assert float(err["full"].median()) < 1e-4


def test_residual_survives_the_file(deflection_case, tmp_path):
    _, _, _, cal = deflection_case
    cal.save(tmp_path / "full.pt")
    loaded = load_calibration(tmp_path / "full.pt")
    theta = uniform(cal, 30, 14)
    assert loaded.residual is not None
    assert torch.allclose(loaded.fk_pose(theta), cal.fk_pose(theta), atol=1e-14)
    assert loaded.report.residual["model"] == "LMN"
    far = theta.clone()
    far[:, 0] += 3.0  # partly outside the measured box: the NumPy path clips the same way
    for t in (theta, far):
        assert torch.allclose(torch.from_numpy(cal.residual.numpy_forward(t.numpy())), cal.residual(t), atol=1e-15)


def test_calibrated_jacobian_and_gradient(deflection_case):
    _, _, _, cal = deflection_case
    theta = uniform(cal, 5, 12)
    pose, jac = cal.pose_and_jacobian(theta)
    h = 1e-6
    for j in range(cal.dof):
        d = torch.zeros(cal.dof, dtype=F64)
        d[j] = h
        dp = (cal.fk_pose(theta + d)[:, :3, 3] - cal.fk_pose(theta - d)[:, :3, 3]) / (2 * h)
        assert torch.allclose(jac[:, :3, j], dp, atol=1e-6)
    t = theta.clone().requires_grad_(True)
    cal.fk(t).sum().backward()
    assert torch.allclose(t.grad, jac[:, :3].sum(1), atol=1e-6)


def test_residual_is_bounded_outside_the_measured_box(deflection_case):
    _, _, _, cal = deflection_case
    res = cal.residual
    inside = (res.lower + res.upper)[None] / 2
    far = inside.clone()
    far[0, 1] = res.upper[1] + 2.0  # beyond the measured box
    clipped = far.clone()
    clipped[0, 1] = res.upper[1]
    assert torch.allclose(res(far), res(clipped))
    assert bool(res.in_region(inside)) and not bool(res.in_region(far))


@pytest.mark.parametrize("backend", ["compiled", "torch"])
def test_pose_ik_on_calibrated_robot(deflection_case, backend):
    from torchik._numba import ENV_ENABLED

    if backend == "compiled" and not ENV_ENABLED:
        pytest.skip("needs numba (and TORCHIK_NUMBA not 0)")
    nominal, real, _, cal = deflection_case
    solver = PoseIK(cal, seed=0, backend=backend, prototypes=256, samples=4096).fit()
    theta = uniform(nominal, 40, 13)
    target = cal.fk_pose(theta)
    sol = solver.solve(target)
    assert float(sol.converged.float().mean()) >= 0.95
    ok = sol.converged
    reached = cal.fk_pose(sol.theta[ok])
    assert float((reached[:, :3, 3] - target[ok][:, :3, 3]).norm(dim=-1).max()) <= 1.001e-6
    assert torch.allclose(sol.pos_err[ok], (reached[:, :3, 3] - target[ok][:, :3, 3]).norm(dim=-1), atol=1e-9)
    near = solver.solve(target, near=theta)
    assert float(near.converged.float().mean()) >= 0.95
    assert float((near.theta - theta)[near.converged].abs().max()) < 1e-4
    path = solver.solve_path(target[:5], theta[0])
    assert path.theta.shape == (5, cal.dof)
    every = solver.solve_all(target[:4])
    valid = every.converged
    assert bool(valid.any(-1).all())
    got = cal.fk_pose(every.theta[valid])
    goal = target[:4, None].expand(-1, every.theta.shape[1], 4, 4)[valid]
    assert float((got[:, :3, 3] - goal[:, :3, 3]).norm(dim=-1).max()) <= 1.001e-6


def test_update_refines_without_starting_over(deflection_case):
    nominal, real, geometric, _ = deflection_case
    theta = uniform(nominal, 300, 21)
    more = update(geometric, theta, deflected(real, theta))
    assert isinstance(more, CalibratedRobot) and more.report.n_train == geometric.report.n_train + 300
    assert more.report.iterations <= geometric.report.iterations
    assert more.report.held_out_label.startswith("new samples")
    assert more.report.stats("holdout/calibrated")["n"] == 300


def test_positions_only(puma_case):
    nominal, real, _ = puma_case
    theta = uniform(nominal, 400, 30)
    cal = calibrate(nominal, theta, real.fk_pose(theta)[:, :3, 3], residual=None)
    test = uniform(nominal, 100, 31)
    err = (cal.fk(test) - real.fk(test)).norm(dim=-1)
    assert float(err.max()) < 1e-7 and not cal.report.full_pose


def test_bad_input_is_refused(puma_case):
    nominal, real, _ = puma_case
    theta = uniform(nominal, 100, 40)
    poses = real.fk_pose(theta)
    bad = poses.clone()
    bad[3, 0, 0] = float("nan")
    with pytest.raises(ValueError, match="NaN or inf"):
        calibrate(nominal, theta, bad)
    skew = poses.clone()
    skew[2, :3, :3] *= 1.01
    with pytest.raises(ValueError, match="rigid"):
        calibrate(nominal, theta, skew)
    with pytest.raises(ValueError, match="one pose per reading"):
        calibrate(nominal, theta[:50], poses)
    outside = theta.clone()
    outside[7, 0] = nominal.joint_limits[0, 1] + 0.5
    with pytest.raises(ValueError, match="outside the joint limits"):
        calibrate(nominal, outside, poses)
    with pytest.raises(ValueError, match="samples are needed"):
        calibrate(nominal, theta[:3], poses[:3])
    alike = theta[:1].expand(100, -1) + 1e-9 * torch.randn(100, nominal.dof, dtype=F64)
    with pytest.raises(ValueError, match="too much alike"):
        calibrate(nominal, alike, real.fk_pose(alike))
    with pytest.raises(TypeError, match="torchik Robot"):
        calibrate("puma560", theta, poses)
    from torchik.models import LMN, RBFN

    with pytest.raises(ValueError, match="affine torchik LMN"):
        calibrate(nominal, theta, poses, residual=RBFN(4))
    with pytest.raises(ValueError, match="residual must be"):
        calibrate(nominal, theta, poses, residual="rbfn")
    given = calibrate(nominal, theta, poses, residual=LMN(2, seed=0))
    assert given.residual is not None and given.report.residual["reason"] == "given"


def test_measurement_files_round_trip(puma_case, tmp_path):
    nominal, real, _ = puma_case
    theta = uniform(nominal, 20, 50)
    poses = real.fk_pose(theta)
    for name in ("m.csv", "m.npz"):
        write_measurements(tmp_path / name, nominal, theta, poses)
        th, ps = read_measurements(tmp_path / name, nominal)
        assert torch.allclose(th, theta, atol=1e-15) and torch.allclose(ps, poses, atol=1e-12)
    (tmp_path / "bad.csv").write_text("a,b,c\n1,2,3\n")
    with pytest.raises(ValueError, match="lacks columns"):
        read_measurements(tmp_path / "bad.csv", nominal)


def test_cli_calibrate(puma_case, tmp_path, capsys):
    from torchik.cli import main

    nominal, real, _ = puma_case
    theta = uniform(nominal, 300, 60)
    write_measurements(tmp_path / "m.csv", nominal, theta, real.fk_pose(theta))
    code = main(["calibrate", "--robot", "puma560", "--data", str(tmp_path / "m.csv"), "--out", str(tmp_path / "c.pt"),
                 "--urdf", str(tmp_path / "c.urdf"), "--figure", str(tmp_path / "c.png"), "--residual", "none"])
    out = capsys.readouterr().out
    assert code == 0 and "holdout calibrated" in out and (tmp_path / "c.png").stat().st_size > 0
    cal = load_calibration(tmp_path / "c.pt")
    test = uniform(nominal, 20, 61)
    assert float((cal.fk(test) - real.fk(test)).norm(dim=-1).max()) < 1e-7
    code = main(["calibrate", "--robot", "puma560", "--data", str(tmp_path / "m.csv"), "--out", str(tmp_path / "c.pt")])
    assert code == 2 and "exists" in capsys.readouterr().err


def test_every_zero_offset_is_identified():
    """Readings off by a constant per joint (the arm is at θ + δ where it reads θ). On a chain that ends at its last
    joint, nothing after that joint can absorb its offset (a turn about its own axis after its motion), so the fit
    is exact only if the identification carries the zero offsets."""
    nominal = load_robot("puma560", end_link="link6")
    assert nominal.step_names[-1] == "joint6"  # no tool step after the last joint
    delta = torch.tensor([0.01, -0.02, 0.015, 0.01, -0.012, 0.02], dtype=F64)
    theta = uniform(nominal, 300, 80)
    cal = calibrate(nominal, theta, nominal.fk_pose(theta + delta), residual=None)
    report = cal.report
    offsets = {n: u for n, u in zip(report.names, report.units) if n.endswith(".offset")}
    assert offsets == {f"{j}.offset": "rad" for j in nominal.joint_names}
    ident = dict(zip(report.names, report.identifiability))
    value = dict(zip(report.names, report.values))
    # each offset moves the arm (it is seen by the data), and the last one alone explains a turn after the last
    # joint: it is determined by itself and equals that joint's δ
    assert min(ident[n] for n in offsets) > 0.1
    assert ident["joint6.offset"] == pytest.approx(1.0, abs=1e-9)
    assert value["joint6.offset"] == pytest.approx(float(delta[5]), abs=1e-9)
    assert max(abs(v) for v in report.values) < 0.05  # small corrections: no frame flipped by π to mimic an offset
    test = uniform(nominal, 100, 81)
    truth = nominal.fk_pose(test + delta)
    before = (nominal.fk_pose(test) - truth)[:, :3].abs().amax()
    after = (cal.fk_pose(test) - truth)[:, :3].abs().amax()
    assert float(before) > 1e-3 and float(after) < 1e-9


def _force_scores(monkeypatch, gains):
    """Make the validation error of the i-th residual candidate ``gains[i]`` times that of no residual."""
    from torchik.calibration import residual_fit

    original = residual_fit.JointFit.left
    calls = iter(gains)

    def left(self, phi, idx, dz, w):
        base = original(self, None, idx, None, None)
        return base if dz is None else base * next(calls)

    monkeypatch.setattr(residual_fit.JointFit, "left", left)


@pytest.mark.parametrize("gains", [(0.95, 0.92, 0.97, 0.93, 0.99), (0.99, 0.85, 0.80, 0.70, 0.65)])
def test_auto_residual_needs_ten_percent_less_validation_error(puma_case, monkeypatch, gains):
    """``residual="auto"`` keeps a candidate only if it lowers the validation error by at least 10 % against no
    residual and then against the best candidate so far (the rule is written here from the documentation)."""
    nominal, real, _ = puma_case
    theta = uniform(nominal, 1000, 90)
    _force_scores(monkeypatch, gains)
    cal = calibrate(nominal, theta, real.fk_pose(theta))
    scores = dict(cal.report.residual["validation_median_m"])
    none = scores.pop("none")
    assert list(scores.values()) == pytest.approx([g * none for g in gains], rel=1e-12)
    best, expected = none, None
    for name, score in scores.items():
        if score < 0.9 * best:
            best, expected = score, name
    if expected is None:
        assert cal.residual is None and cal.report.residual["model"] is None
        return
    options = cal.report.residual["options"]
    assert cal.residual is not None
    assert f"LMN({options['n_centers']}, width_factor={options['width_factor']:g})" == expected


def _moved(robot, tmp_path: Path, joint: str, dx: float):
    """The robot with ``joint``'s origin moved by ``dx`` (m) along its x axis (a link that grew)."""
    root = etree.fromstring(Path(robot.urdf_path).read_bytes())
    origin = next(j for j in root.iter("joint") if j.get("name") == joint).find("origin")
    xyz = [float(v) for v in origin.get("xyz").split()]
    origin.set("xyz", " ".join(repr(v + d) for v, d in zip(xyz, (dx, 0.0, 0.0))))
    path = tmp_path / "moved.urdf"
    path.write_bytes(etree.tostring(root))
    return load_robot(path)


def test_update_reaches_the_fit_of_all_samples(puma_case, tmp_path):
    """``update`` minimises the same least-squares cost over the old and the new samples as a fresh ``calibrate`` over
    both (from the old optimum): the new arm (a link 1 mm longer) pulls the fit to the same compromise, and the error
    on the new samples falls."""
    nominal, real, _ = puma_case
    old_theta, new_theta = uniform(nominal, 300, 100), uniform(nominal, 300, 101)
    moved = _moved(real, tmp_path, "joint3", 1e-3)
    old_poses, new_poses = real.fk_pose(old_theta), moved.fk_pose(new_theta)
    old = calibrate(nominal, old_theta, old_poses, residual=None)
    more = update(old, new_theta, new_poses)
    fresh = calibrate(nominal, torch.cat([old_theta, new_theta]), torch.cat([old_poses, new_poses]), residual=None)
    test = uniform(nominal, 200, 102)
    assert float((old.fk_pose(test) - fresh.fk_pose(test))[:, :3].abs().max()) > 1e-4
    assert float((more.fk_pose(test) - fresh.fk_pose(test))[:, :3].abs().max()) < 1e-9

    def error(robot):
        return float((robot.fk_pose(new_theta)[:, :3, 3] - new_poses[:, :3, 3]).norm(dim=-1).mean())

    assert error(more) < 0.75 * error(old)


def _writers(cal, nominal, theta, poses):
    return {
        "export_urdf": ("cal.urdf", lambda p: cal.export_urdf(p, overwrite=True)),
        "save": ("cal.pt", lambda p: cal.save(p, overwrite=True)),
        "measurements.csv": ("m.csv", lambda p: write_measurements(p, nominal, theta, poses, overwrite=True)),
        "measurements.npz": ("m.npz", lambda p: write_measurements(p, nominal, theta, poses, overwrite=True)),
        "figure": ("errors.png", lambda p: cal.report.figure(p)),
    }


@pytest.mark.parametrize("writer", ["export_urdf", "save", "measurements.csv", "measurements.npz", "figure"])
def test_files_are_written_atomically(puma_case, tmp_path, monkeypatch, writer):
    """Every calibration file appears in one step: a failure before the rename leaves the old file whole and no
    temporary file behind, and a file that happens to have a temporary-looking name beside the target is not used."""
    import os

    nominal, real, cal = puma_case
    theta = uniform(nominal, 10, 110)
    name, write = _writers(cal, nominal, theta, real.fk_pose(theta))[writer]
    target = tmp_path / name
    target.write_bytes(b"old content")
    bystander = tmp_path / (name + ".tmp")
    bystander.write_bytes(b"not ours")
    before = sorted(p.name for p in tmp_path.iterdir())

    def fail(src, dst):
        raise OSError(28, "No space left on device")

    with monkeypatch.context() as m:
        m.setattr(os, "replace", fail)
        with pytest.raises((ValueError, OSError), match="No space left"):
            write(target)
    assert target.read_bytes() == b"old content" and bystander.read_bytes() == b"not ours"
    assert sorted(p.name for p in tmp_path.iterdir()) == before
    write(target)
    assert target.read_bytes() != b"old content" and bystander.read_bytes() == b"not ours"
    assert sorted(p.name for p in tmp_path.iterdir()) == before
    if writer == "figure":
        import matplotlib.pyplot as plt

        plt.close("all")
