"""The serial-chain kernel behind Robot.fk_pose / jacobian / pose_and_jacobian: against URDF kinematics written
here from the equations, against pytorch-kinematics (bit for bit for axis-aligned joints), joint types, wrap,
limits, reach, gradients and devices."""

import math
from pathlib import Path

import pytest
import torch

from torchik.robots import BUILTIN_ROBOTS, load_robot

URDF_DIR = Path(__file__).resolve().parents[1] / "urdf"
SHIPPED = [*BUILTIN_ROBOTS, str(URDF_DIR / "ur5.urdf")]

# A 5-joint tree: a branch off link1 (ignored), then continuous, prismatic, a fixed bend, revolute and a
# prismatic joint with a skew axis; origins with all three rpy angles.
TREE = """<?xml version="1.0"?>
<robot name="mixed">
  <link name="base"/><link name="l1"/><link name="l2"/><link name="l3"/><link name="l4"/><link name="l5"/>
  <link name="tip"/><link name="side"/>
  <joint name="c1" type="continuous"><parent link="base"/><child link="l1"/>
    <origin xyz="0.1 -0.05 0.3" rpy="0.2 -0.3 0.4"/><axis xyz="0.3 0.5 0.8"/></joint>
  <joint name="branch" type="revolute"><parent link="l1"/><child link="side"/>
    <origin xyz="0 0.4 0"/><axis xyz="1 0 0"/><limit lower="-1" upper="1" effort="1" velocity="1"/></joint>
  <joint name="p2" type="prismatic"><parent link="l1"/><child link="l2"/>
    <origin xyz="0.2 0 0.1" rpy="-0.5 0.1 1.2"/><axis xyz="0 0 1"/>
    <limit lower="-0.1" upper="0.3" effort="1" velocity="1"/></joint>
  <joint name="bend" type="fixed"><parent link="l2"/><child link="l3"/><origin xyz="0 0.15 0" rpy="0.7 0 -0.2"/></joint>
  <joint name="r4" type="revolute"><parent link="l3"/><child link="l4"/>
    <origin xyz="0.25 0.05 -0.02" rpy="0 1.1 0.3"/><axis xyz="-0.6 0.0 0.8"/>
    <limit lower="-2" upper="2.5" effort="1" velocity="1"/></joint>
  <joint name="p5" type="prismatic"><parent link="l4"/><child link="l5"/>
    <origin xyz="0.05 0 0.1" rpy="0.3 0.2 0.1"/><axis xyz="1 1 0"/>
    <limit lower="-0.2" upper="0.05" effort="1" velocity="1"/></joint>
  <joint name="tool" type="fixed"><parent link="l5"/><child link="tip"/><origin xyz="0 0 0.12"/></joint>
</robot>
"""
# (type, xyz, rpy, axis) along the path base -> tip, copied from TREE.
TREE_PATH = [
    ("continuous", (0.1, -0.05, 0.3), (0.2, -0.3, 0.4), (0.3, 0.5, 0.8)),
    ("prismatic", (0.2, 0, 0.1), (-0.5, 0.1, 1.2), (0, 0, 1)),
    ("fixed", (0, 0.15, 0), (0.7, 0, -0.2), None),
    ("revolute", (0.25, 0.05, -0.02), (0, 1.1, 0.3), (-0.6, 0.0, 0.8)),
    ("prismatic", (0.05, 0, 0.1), (0.3, 0.2, 0.1), (1, 1, 0)),
    ("fixed", (0, 0, 0.12), (0, 0, 0), None),
]


def rot(axis, angle):
    """Rodrigues: rotation by ``angle`` about the unit vector along ``axis``."""
    k = torch.tensor(axis, dtype=torch.float64)
    k = k / k.norm()
    kx = torch.tensor([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]], dtype=torch.float64)
    return torch.eye(3, dtype=torch.float64) + math.sin(angle) * kx + (1 - math.cos(angle)) * kx @ kx


def homogeneous(r=None, p=(0.0, 0.0, 0.0)):
    t = torch.eye(4, dtype=torch.float64)
    if r is not None:
        t[:3, :3] = r
    t[:3, 3] = torch.tensor(p, dtype=torch.float64)
    return t


def urdf_origin(xyz, rpy):
    """URDF <origin>: translation, then R = Rz(yaw) Ry(pitch) Rx(roll)."""
    roll, pitch, yaw = rpy
    return homogeneous(rot((0, 0, 1), yaw) @ rot((0, 1, 0), pitch) @ rot((1, 0, 0), roll), xyz)


def reference_fk(path, q):
    """End pose and geometric Jacobian of one configuration, one joint at a time."""
    t = torch.eye(4, dtype=torch.float64)
    columns, k = [], 0
    for kind, xyz, rpy, axis in path:
        t = t @ urdf_origin(xyz, rpy)
        if kind == "fixed":
            continue
        a = torch.tensor(axis, dtype=torch.float64)
        a = a / a.norm()
        columns.append((kind, t[:3, :3] @ a, t[:3, 3].clone()))
        motion = homogeneous(p=(q[k] * a).tolist()) if kind == "prismatic" else homogeneous(rot(axis, q[k]))
        t = t @ motion
        k += 1
    jac = torch.zeros(6, len(columns), dtype=torch.float64)
    for j, (kind, z, p) in enumerate(columns):
        jac[:, j] = torch.cat([z, torch.zeros(3, dtype=torch.float64)]) if kind == "prismatic" else torch.cat(
            [torch.linalg.cross(z, t[:3, 3] - p), z])
    return t, jac


@pytest.fixture(scope="module")
def tree(tmp_path_factory):
    path = tmp_path_factory.mktemp("urdf") / "mixed.urdf"
    path.write_text(TREE)
    return load_robot(path, end_link="tip")


def random_joints(robot, n, seed=0, dtype=torch.float64):
    lim = robot.joint_limits.to(torch.float64)
    u = torch.rand(n, robot.dof, generator=torch.Generator().manual_seed(seed), dtype=torch.float64)
    return (lim[:, 0] + u * (lim[:, 1] - lim[:, 0])).to(dtype)


def pk_pose_and_jacobian(robot, theta):
    chain = robot.chain
    transforms = chain.forward_kinematics_tensor(theta)
    jac = chain.jacobian_tensor(theta, all_transforms=transforms)
    return transforms[chain.frame_to_idx[robot.end_link]], jac


def test_tree_path_joint_types_limits_and_reach(tree):
    assert tree.dof == 4 and tree.joint_names == ["c1", "p2", "r4", "p5"]
    assert tree.joint_types == ("continuous", "prismatic", "revolute", "prismatic")
    expected = torch.tensor([[-math.pi, math.pi], [-0.1, 0.3], [-2.0, 2.5], [-0.2, 0.05]], dtype=torch.float64)
    torch.testing.assert_close(tree.joint_limits, expected, rtol=0, atol=0)
    lengths = sum(math.dist(xyz, (0, 0, 0)) for _, xyz, _, _ in TREE_PATH)
    assert tree.reach == pytest.approx(lengths + 0.3 + 0.2, rel=1e-12)


def test_tree_kinematics_equal_the_urdf_equations(tree):
    theta = random_joints(tree, 16, seed=1)
    theta[:, 0] = torch.linspace(-7, 7, 16, dtype=torch.float64)  # continuous: any angle
    pose, jac = tree.pose_and_jacobian(theta)
    for q, p, j in zip(theta, pose, jac):
        ref_pose, ref_jac = reference_fk(TREE_PATH, q.tolist())
        torch.testing.assert_close(p, ref_pose, rtol=0, atol=1e-13)
        torch.testing.assert_close(j, ref_jac, rtol=0, atol=1e-13)
    torch.testing.assert_close(tree.fk_pose(theta), pose, rtol=0, atol=0)
    torch.testing.assert_close(tree.jacobian(theta), jac, rtol=0, atol=0)
    torch.testing.assert_close(tree.fk(theta), pose[:, :3, 3], rtol=0, atol=0)


@pytest.mark.parametrize("batch", [1, 7])
def test_compiled_kernel_equals_the_urdf_equations(tree, batch):
    from torchik import _numba

    if not _numba.ENV_ENABLED:
        pytest.skip("numba is not installed (the 'fast' extra)")
    from torchik.ik import IKSettings, _compiled
    from torchik.ik.backends import compiled_arm

    theta = random_joints(tree, batch, seed=3)
    theta[:, 0] = torch.linspace(-7, 7, batch, dtype=torch.float64)
    pose, jac = _compiled.fk_jacobian(theta.numpy(), compiled_arm(tree, IKSettings())[0])
    assert pose.shape == (batch, 4, 4) and jac.shape == (batch, 6, tree.dof)
    for q, p, j in zip(theta, pose, jac):
        ref_pose, ref_jac = reference_fk(TREE_PATH, q.tolist())
        torch.testing.assert_close(torch.from_numpy(p), ref_pose, rtol=0, atol=1e-13)
        torch.testing.assert_close(torch.from_numpy(j), ref_jac, rtol=0, atol=1e-13)


def test_prismatic_columns_are_the_axis_and_zero(tree):
    theta = random_joints(tree, 8, seed=2)
    pose, jac = tree.pose_and_jacobian(theta)
    for j in (1, 3):
        assert jac[:, 3:, j].abs().max() == 0
        torch.testing.assert_close(jac[:, :3, j].norm(dim=-1), torch.ones(8, dtype=torch.float64))
        # moving a prismatic joint by h moves the tool by h along the column
        h = 1e-6
        moved = theta.clone()
        moved[:, j] += h
        torch.testing.assert_close((tree.fk(moved) - pose[:, :3, 3]) / h, jac[:, :3, j], rtol=0, atol=1e-8)


@pytest.mark.parametrize("name", SHIPPED)
@pytest.mark.parametrize("batch", [1, 5, 150, 300])
@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_shipped_robots_equal_pytorch_kinematics_bit_for_bit(name, batch, dtype):
    robot = load_robot(name)
    theta = (torch.rand(batch, robot.dof, generator=torch.Generator().manual_seed(batch), dtype=torch.float64)
             - 0.5) * 4 * math.pi
    chain_pose, chain_jac = pk_pose_and_jacobian(robot, theta)
    pose, jac = robot.pose_and_jacobian(theta)
    assert torch.equal(pose[:, :3], chain_pose[:, :3])
    torch.testing.assert_close(jac, chain_jac, rtol=0, atol=1e-12)
    if dtype == torch.float32:
        import copy

        chain32 = copy.deepcopy(robot.chain).to(dtype=torch.float32)
        ref = chain32.forward_kinematics_tensor(theta.float())[chain32.frame_to_idx[robot.end_link]]
        assert torch.equal(robot.fk_pose(theta.float())[:, :3], ref[:, :3])


def test_tree_equals_pytorch_kinematics(tree):
    theta = random_joints(tree, 64, seed=3)
    pose, jac = tree.pose_and_jacobian(theta)
    chain_pose, chain_jac = pk_pose_and_jacobian(tree, theta)
    torch.testing.assert_close(pose, chain_pose, rtol=0, atol=1e-12)
    torch.testing.assert_close(jac, chain_jac, rtol=0, atol=1e-12)


@pytest.mark.parametrize("name", [*SHIPPED, "tree"])
def test_autograd_jacobian_equals_analytic(name, tree):
    robot = tree if name == "tree" else load_robot(name)
    theta = random_joints(robot, 1, seed=4)[0]
    pose, jac = robot.pose_and_jacobian(theta)
    d_position = torch.autograd.functional.jacobian(lambda q: robot.fk_pose(q)[:3, 3], theta)
    torch.testing.assert_close(jac[:3], d_position, rtol=0, atol=1e-12)
    # angular rows: dR/dq_j R^T is the skew matrix of column j
    d_rot = torch.autograd.functional.jacobian(lambda q: robot.fk_pose(q)[:3, :3], theta)
    skew = torch.einsum("abj,cb->acj", d_rot, pose[:3, :3])
    omega = torch.stack([skew[2, 1], skew[0, 2], skew[1, 0]])
    torch.testing.assert_close(jac[3:], omega, rtol=0, atol=1e-12)


def test_float32_follows_input_and_keeps_float64_exact(tree):
    theta = random_joints(tree, 10, seed=5)
    pose64 = tree.fk_pose(theta)
    pose32, jac32 = tree.pose_and_jacobian(theta.float())
    assert pose32.dtype == jac32.dtype == torch.float32
    torch.testing.assert_close(pose32.double(), pose64, rtol=0, atol=1e-5)
    assert torch.equal(tree.fk_pose(theta), pose64)


def test_batched_equals_per_sample_and_chunks(tree):
    from torchik.robots import kinematics

    theta = random_joints(tree, 2 * kinematics.CHUNK + 7, seed=6).reshape(-1, 1, tree.dof)
    pose, jac = tree.pose_and_jacobian(theta)
    assert pose.shape == (theta.shape[0], 1, 4, 4) and jac.shape == (theta.shape[0], 1, 6, 4)
    for i in (0, kinematics.CHUNK - 1, kinematics.CHUNK, theta.shape[0] - 1):
        single, single_jac = tree.pose_and_jacobian(theta[i, 0])
        torch.testing.assert_close(pose[i, 0], single, rtol=0, atol=1e-15)
        torch.testing.assert_close(jac[i, 0], single_jac, rtol=0, atol=1e-15)


def test_empty_batches(tree):
    pose, jac = tree.pose_and_jacobian(torch.zeros(0, 4, dtype=torch.float64))
    assert pose.shape == (0, 4, 4) and jac.shape == (0, 6, 4)
    assert tree.fk(torch.zeros(2, 0, 4, dtype=torch.float64)).shape == (2, 0, 3)
    assert tree.within_limits(torch.zeros(0, 4, dtype=torch.float64)).shape == (0,)


def test_wrap_only_continuous_joints(tree):
    theta = torch.tensor([[3 * math.pi, 3.0, 2.4, 0.01], [-math.pi, -7.0, -1.0, 0.0],
                          [math.pi + 1e-17, 0.0, 0.0, 0.0], [-2.5 * math.pi, 0.0, 0.0, 0.0]], dtype=torch.float64)
    wrapped = tree.wrap(theta)
    torch.testing.assert_close(wrapped[:, 1:], theta[:, 1:], rtol=0, atol=0)
    torch.testing.assert_close(wrapped[:, 0], torch.tensor([math.pi, math.pi, math.pi, -0.5 * math.pi],
                                                           dtype=torch.float64), rtol=0, atol=1e-15)
    assert ((wrapped[:, 0] > -math.pi) & (wrapped[:, 0] <= math.pi)).all()
    torch.testing.assert_close(tree.fk_pose(wrapped), tree.fk_pose(theta), rtol=0, atol=1e-12)
    ur5 = load_robot(URDF_DIR / "ur5.urdf")
    theta6 = torch.full((2, 6), 9.0, dtype=torch.float64)
    assert torch.equal(ur5.wrap(theta6), theta6)


def test_within_limits(tree):
    inside = torch.tensor([100.0, 0.3, -2.0, 0.0], dtype=torch.float64)
    assert tree.within_limits(inside).item()
    outside = inside.clone()
    outside[1] = 0.3 + 1e-6
    assert not tree.within_limits(outside).item()
    assert tree.within_limits(outside, tol=1e-5).item()
    batch = torch.stack([inside, outside, inside.clone().fill_(float("nan")), torch.tensor(
        [float("inf"), 0.0, 0.0, 0.0], dtype=torch.float64)]).reshape(2, 2, 4)
    assert tree.within_limits(batch).tolist() == [[True, False], [False, False]]
    with pytest.raises(ValueError, match="tol"):
        tree.within_limits(inside, tol=-1.0)
    with pytest.raises(TypeError, match="tol"):
        tree.within_limits(inside, tol="0.1")


def test_builtin_joint_types_and_reach():
    planar = load_robot("planar2r")
    assert planar.joint_types == ("revolute", "revolute")
    assert planar.reach == pytest.approx(0.17)
    puma = load_robot("puma560")
    # sum of |(a, d)| per DH link, d3 = 0.15, a2 = 0.4318, a3 = 0.0203, d4 = 0.4318
    assert puma.reach == pytest.approx(0.4318 + math.hypot(0.15, 0.0203) + 0.4318)
    theta = random_joints(puma, 2000, seed=7)
    assert puma.fk(theta).norm(dim=-1).max() <= puma.reach


def test_device_follows_input(device, tree):
    theta = random_joints(tree, 5, seed=8).to(device)
    pose, jac = tree.pose_and_jacobian(theta)
    assert pose.device == jac.device == theta.device
    torch.testing.assert_close(pose.cpu(), tree.fk_pose(theta.cpu()), rtol=0, atol=1e-12)
    assert tree.within_limits(theta).device == theta.device and tree.wrap(theta).device == theta.device


@pytest.mark.parametrize("batch", [7, 250])
def test_gradients_of_both_paths_equal_the_jacobian(tree, batch):
    from torchik.robots import kinematics

    assert (batch > kinematics.WIDE) == (batch == 250)
    theta = random_joints(tree, batch, seed=9).requires_grad_(True)
    pose, jac = tree.pose_and_jacobian(theta)
    pose[:, :3, 3].sum().backward()
    torch.testing.assert_close(theta.grad, jac[:, :3].sum(1).detach(), rtol=0, atol=1e-12)
