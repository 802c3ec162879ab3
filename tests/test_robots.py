"""Tests of torchik.robots: FK against closed forms written here, IK round trips, errors, dtypes, gradients."""

import math

import pytest
import torch

from torchik.robots import BUILTIN_ROBOTS, load_robot

# Standard DH tables (d, a, alpha) copied from the spec, study.md section 2.
DH = {
    "puma560": [(0, 0, math.pi / 2), (0, 0.4318, 0), (0.15, 0.0203, -math.pi / 2), (0.4318, 0, math.pi / 2),
                (0, 0, -math.pi / 2), (0, 0, 0)],
    "hp6": [(0, 0.15, -math.pi / 2), (0, 0.57, -math.pi), (0, 0.155, -math.pi / 2), (-0.635, 0, math.pi / 2),
            (0, 0, -math.pi / 2), (-0.095, 0, math.pi)],
}


def dh_product(theta, table):
    """T = prod_i Rz(theta_i) Tz(d_i) Tx(a_i) Rx(alpha_i), one sample at a time."""
    out = []
    for q in theta.tolist():
        t = torch.eye(4, dtype=torch.float64)
        for qi, (d, a, al) in zip(q, table):
            c, s, ca, sa = math.cos(qi), math.sin(qi), math.cos(al), math.sin(al)
            t = t @ torch.tensor([[c, -s * ca, s * sa, a * c], [s, c * ca, -c * sa, a * s], [0, sa, ca, d],
                                  [0, 0, 0, 1]], dtype=torch.float64)
        out.append(t)
    return torch.stack(out)


def random_theta(dof, n=64, seed=0, dtype=torch.float64):
    g = torch.Generator().manual_seed(seed)
    return (torch.rand(n, dof, generator=g, dtype=torch.float64) * 2 - 1).mul(math.pi).to(dtype)


@pytest.mark.parametrize("name", BUILTIN_ROBOTS)
def test_attributes(name):
    robot = load_robot(name)
    assert robot.name == name
    assert robot.dof == (2 if name == "planar2r" else 6)
    assert robot.task_dim == (2 if name == "planar2r" else 3)
    assert len(robot.joint_names) == robot.dof
    assert robot.joint_limits.shape == (robot.dof, 2) and robot.joint_limits.dtype == torch.float64
    assert (robot.joint_limits[:, 0] < robot.joint_limits[:, 1]).all()
    assert robot.end_link == "tool0"
    if name == "planar2r":
        assert robot.orientation is None
    else:
        r = robot.orientation
        assert r.shape == (3, 3)
        torch.testing.assert_close(r @ r.T, torch.eye(3, dtype=torch.float64))
        assert torch.det(r) == pytest.approx(1.0)


def test_urdfs_load_in_yourdfpy():
    import yourdfpy

    from torchik.robots import builtin_urdf_path

    for name in BUILTIN_ROBOTS:
        model = yourdfpy.URDF.load(str(builtin_urdf_path(name)), build_scene_graph=False, load_meshes=False)
        assert len(model.actuated_joints) == (2 if name == "planar2r" else 6)


def test_puma_limits_are_the_manufacturers():
    deg = math.pi / 180
    expected = torch.tensor([[-160, 160], [-45, 225], [-225, 45], [-110, 170], [-100, 100], [-266, 266]],
                            dtype=torch.float64) * deg
    torch.testing.assert_close(load_robot("puma560").joint_limits, expected)


def test_planar_fk_closed_form():
    robot = load_robot("planar2r")
    theta = random_theta(2)
    t1, t2 = theta.unbind(-1)
    expected = torch.stack([0.10 * t1.cos() + 0.07 * (t1 + t2).cos(), 0.10 * t1.sin() + 0.07 * (t1 + t2).sin()], -1)
    torch.testing.assert_close(robot.fk(theta), expected, rtol=0, atol=1e-15)


@pytest.mark.parametrize("name", ["puma560", "hp6"])
def test_fk_pose_equals_standard_dh_product_in_float64(name):
    robot = load_robot(name)
    theta = random_theta(6, seed=1)
    torch.testing.assert_close(robot.fk_pose(theta), dh_product(theta, DH[name]), rtol=0, atol=1e-14)
    torch.testing.assert_close(robot.fk(theta), dh_product(theta, DH[name])[:, :3, 3], rtol=0, atol=1e-14)


@pytest.mark.parametrize("name", BUILTIN_ROBOTS)
def test_batched_equals_per_sample_and_leading_dims(name):
    robot = load_robot(name)
    theta = random_theta(robot.dof, n=12).reshape(3, 4, robot.dof)
    batched = robot.fk(theta)
    assert batched.shape == (3, 4, robot.task_dim)
    single = torch.stack([robot.fk(t) for t in theta.reshape(-1, robot.dof)]).reshape(3, 4, robot.task_dim)
    torch.testing.assert_close(batched, single, rtol=0, atol=1e-15)
    assert robot.fk(theta[0, 0]).shape == (robot.task_dim,)
    assert robot.fk_pose(theta).shape == (3, 4, 4, 4)
    assert robot.jacobian(theta).shape == (3, 4, 6, robot.dof)
    assert robot.position_jacobian(theta).shape == (3, 4, robot.task_dim, robot.dof)


@pytest.mark.parametrize("name", BUILTIN_ROBOTS)
def test_float32_and_gradients(name):
    robot = load_robot(name)
    theta64 = random_theta(robot.dof, n=8)
    theta = theta64.float().requires_grad_(True)
    x = robot.fk(theta)
    assert x.dtype == torch.float32
    torch.testing.assert_close(x.double(), robot.fk(theta64), rtol=0, atol=1e-5)
    x.sum().backward()
    assert theta.grad is not None and torch.isfinite(theta.grad).all()
    # the float32 detour must not spoil later float64 results
    torch.testing.assert_close(robot.fk(theta64), robot.fk(theta64.clone()), rtol=0, atol=0)


@pytest.mark.parametrize("name", BUILTIN_ROBOTS)
def test_jacobian_matches_autograd(name):
    robot = load_robot(name)
    theta = random_theta(robot.dof, n=1)[0]
    auto = torch.autograd.functional.jacobian(robot.fk, theta)
    torch.testing.assert_close(robot.position_jacobian(theta), auto, rtol=0, atol=1e-12)


@pytest.mark.parametrize("name", BUILTIN_ROBOTS)
def test_ik_fk_round_trip_on_random_reachable_points(name):
    robot = load_robot(name)
    if name == "planar2r":
        lim = robot.joint_limits
        theta = lim[:, 0] + torch.rand(200, 2, generator=torch.Generator().manual_seed(3), dtype=torch.float64) * (
            lim[:, 1] - lim[:, 0])
        x = robot.fk(theta)
    else:
        x = torch.tensor([[0.5, 0.1, 0.5], [0.55, -0.2, 0.5], [0.4, 0.0, 0.3]], dtype=torch.float64)
        if name == "hp6":
            x = x + torch.tensor([0.3, 0.0, 0.3], dtype=torch.float64)
    theta, ok = robot.ik(x)
    assert ok.all()
    pose = robot.fk_pose(theta)
    assert (pose[..., : robot.task_dim, 3] - x).norm(dim=-1).max() < 1e-12
    if robot.orientation is not None:
        torch.testing.assert_close(pose[..., :3, :3], robot.orientation.expand_as(pose[..., :3, :3]),
                                   rtol=0, atol=1e-12)


def test_ik_flags_unreachable_points_and_stays_finite():
    robot = load_robot("puma560")
    theta, ok = robot.ik(torch.tensor([[3.0, 0.0, 0.0], [0.5, 0.0, 0.5]], dtype=torch.float64))
    assert ok.tolist() == [False, True]
    assert torch.isfinite(theta).all()


def test_ik_float32_and_gradients():
    robot = load_robot("hp6")
    x = torch.tensor([[0.7, 0.05, 0.7]], dtype=torch.float32, requires_grad=True)
    theta, ok = robot.ik(x)
    assert theta.dtype == torch.float32 and ok.all()
    theta.sum().backward()
    assert torch.isfinite(x.grad).all()


def test_to_moves_attributes_and_keeps_original():
    robot = load_robot("puma560")
    moved = robot.to(dtype=torch.float32)
    assert moved.joint_limits.dtype == torch.float32 and moved.orientation.dtype == torch.float32
    assert robot.joint_limits.dtype == torch.float64
    assert load_robot("hp6", dtype=torch.float32).joint_limits.dtype == torch.float32


def test_load_from_path_and_end_link(tmp_path):
    from torchik.robots import builtin_urdf_path

    robot = load_robot(builtin_urdf_path("puma560"))
    assert robot.dof == 6 and robot.end_link == "tool0" and not robot.has_ik
    with pytest.raises(ValueError, match="no closed-form IK"):
        robot.ik(torch.zeros(1, 3, dtype=torch.float64))
    wrist = load_robot("puma560", end_link="link3")
    assert wrist.dof == 3 and wrist.joint_names == ["joint1", "joint2", "joint3"]


def test_unknown_robot_lists_builtins():
    with pytest.raises(ValueError, match="planar2r.*puma560.*hp6.*ur5.*iiwa14"):
        load_robot("ur10")


def test_malformed_urdf_names_file(tmp_path):
    bad = tmp_path / "bad.urdf"
    bad.write_text("<robot name='x'><link name='a'></robot")
    with pytest.raises(ValueError, match="bad.urdf"):
        load_robot(bad)


def test_missing_end_link_names_file_and_link():
    with pytest.raises(ValueError, match=r"gripper.*hp6\.urdf"):
        load_robot("hp6", end_link="gripper")


@pytest.mark.parametrize("method", ["fk", "fk_pose", "jacobian"])
def test_wrong_theta_width(method):
    robot = load_robot("puma560")
    with pytest.raises(ValueError, match=r"\[\.\.\., 6\].*\(4, 5\)"):
        getattr(robot, method)(torch.zeros(4, 5, dtype=torch.float64))


def test_wrong_x_width_for_ik():
    with pytest.raises(ValueError, match=r"\[\.\.\., 2\].*\(3,\)"):
        load_robot("planar2r").ik(torch.zeros(3, dtype=torch.float64))


def test_serial_chain_export_names_its_steps():
    """The chain export that the compiled kernels and calibration read: one step per URDF joint from the base link to
    the end link, named, actuated steps pointing at their joint's index, and its product is the robot's pose."""
    import numpy as np
    from scipy.spatial.transform import Rotation

    robot = load_robot("puma560")
    origins, joint, axis, prismatic = robot.serial_chain_arrays()
    assert robot.step_names == (*robot.joint_names, "tool0_joint")
    assert joint.tolist() == [0, 1, 2, 3, 4, 5, -1] and not prismatic.any()
    theta = torch.linspace(-1.0, 1.0, robot.dof, dtype=torch.float64)
    pose = np.eye(4)
    for s in range(len(robot.step_names)):
        pose = pose @ origins[s]
        if joint[s] >= 0:
            motion = np.eye(4)
            motion[:3, :3] = Rotation.from_rotvec(axis[joint[s]] * float(theta[joint[s]])).as_matrix()
            pose = pose @ motion
    torch.testing.assert_close(robot.fk_pose(theta), torch.from_numpy(pose), rtol=0, atol=1e-12)
    wrist = load_robot("puma560", end_link="link6")
    assert wrist.step_names == tuple(robot.joint_names)


def test_fk_pose_with_other_origins():
    """Variants of the chain with other step origins (a calibration's corrected chains): the export's own origins
    give the robot's poses bit for bit, a tool origin moved by d in its own frame moves the end by R d, and the
    poses are differentiable with respect to the origins."""
    robot = load_robot("puma560")
    origins = torch.from_numpy(robot.serial_chain_arrays()[0].copy())
    d = torch.tensor([0.01, -0.02, 0.03], dtype=torch.float64)
    moved = origins.clone()
    moved[-1, :3, 3] += moved[-1, :3, :3] @ d
    variants = torch.stack([origins, moved]).requires_grad_(True)
    for n in (3, 300):  # both sides of the kernel's batch switch
        theta = torch.rand(n, robot.dof, generator=torch.Generator().manual_seed(n), dtype=torch.float64)
        pose = robot.fk_pose_with_origins(theta, variants)
        assert pose.shape == (2, n, 4, 4)
        assert torch.equal(pose[0], robot.fk_pose(theta))
        end = robot.fk_pose(theta)
        expected = end[:, :3, 3] + (end[:, :3, :3] @ d)
        torch.testing.assert_close(pose[1, :, :3, 3], expected, rtol=0, atol=1e-14)
    (grad,) = torch.autograd.grad(pose[1, :, 0, 3].sum(), variants)
    assert grad[1].abs().sum() > 0 and grad[0].abs().sum() == 0
    with pytest.raises(ValueError, match="origins"):
        robot.fk_pose_with_origins(theta, origins)
