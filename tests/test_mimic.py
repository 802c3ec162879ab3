"""Mimic joints (URDF ``<mimic joint multiplier offset>``) on the chain: loading, FK and Jacobian through the coupling,
IK over the independent joints, and the mimic values (torchik.robots).

References: yourdfpy's forward kinematics (``URDF.update_cfg``, which applies ``q = m q_leader + o`` itself), and the
same URDF with the mimic tags removed (every joint independent), whose Jacobian times the coupling matrix written
here is the coupled Jacobian (chain rule: the leader's column gains ``m`` times the mimic joint's column).
"""

import math

import numpy as np
import pytest
import torch

from torchik.ik import PoseIK
from torchik.robots import load_robot

LIMIT = '<limit lower="{lo}" upper="{hi}" effort="1" velocity="1"/>'


def _joint(name, kind, parent, child, xyz, rpy="0 0 0", axis="0 0 1", lo=-3, hi=3, mimic=""):
    limit = "" if kind == "fixed" else LIMIT.format(lo=lo, hi=hi)
    ax = "" if kind == "fixed" else f'<axis xyz="{axis}"/>'
    return (f'<joint name="{name}" type="{kind}"><parent link="{parent}"/><child link="{child}"/>'
            f'<origin xyz="{xyz}" rpy="{rpy}"/>{ax}{limit}{mimic}</joint>')


def _urdf(name, joints):
    links = sorted({part for j in joints for part in (j[2], j[3])})
    body = "".join(f'<link name="{n}"/>' for n in links) + "".join(_joint(*j[:5], **j[5]) for j in joints)
    return f'<robot name="{name}">{body}</robot>'


def _mimic(leader, m, o):
    return f'<mimic joint="{leader}" multiplier="{m}" offset="{o}"/>'


# a chain with mimic joints in the middle: j3 follows j2 (m = -0.5, o = 0.2), the last joint follows the first
# (m = 2, o = -0.1, so j1's limits narrow to (-1.45, 1.55)); a prismatic joint between
CHAIN = [
    ("j1", "revolute", "base", "l1", "0 0 0.3", {}),
    ("j2", "revolute", "l1", "l2", "0.1 0 0.2", dict(rpy="0.3 0 0", axis="0 1 0", lo=-2, hi=2)),
    ("j3", "revolute", "l2", "l3", "0.4 0 0", dict(rpy="0 0.2 0", axis="0 1 0", lo=-2.5, hi=2.5,
                                                   mimic=_mimic("j2", -0.5, 0.2))),
    ("j4", "prismatic", "l3", "l4", "0.3 0 0", dict(rpy="0 0 0.4", axis="1 0 0", lo=0, hi=0.2)),
    ("j5", "revolute", "l4", "l5", "0.1 0.05 0", dict(axis="0.6 0 0.8", mimic=_mimic("j1", 2.0, -0.1))),
    ("j6", "revolute", "l5", "tool", "0 0 0.1", dict(axis="0 1 0")),
]
COUPLING = {"j3": ("j2", -0.5, 0.2), "j5": ("j1", 2.0, -0.1)}

# a gripper-like tree: an arm, a palm, two knuckles; the right one mirrors the left (m = -1, o = 0.05) and the end
# link is the right finger's tip, so the chain's last joint is the mimic one and its leader lies off the chain
GRIPPER = [
    ("a1", "revolute", "base", "l1", "0 0 0.3", {}),
    ("a2", "revolute", "l1", "l2", "0 0 0.1", dict(axis="0 1 0", lo=-2, hi=2)),
    ("a3", "revolute", "l2", "l3", "0.4 0 0", dict(axis="0 1 0", lo=-2.5, hi=2.5)),
    ("a4", "revolute", "l3", "palm", "0.3 0 0", dict(rpy="0 1.5708 0")),
    ("left_knuckle", "revolute", "palm", "left_finger", "0 0.03 0.05", dict(axis="1 0 0", lo=0, hi=0.8)),
    ("right_knuckle", "revolute", "palm", "right_finger", "0 -0.03 0.05",
     dict(rpy="0 0 0.1", axis="1 0 0", lo=-0.7, hi=0, mimic=_mimic("left_knuckle", -1, 0.05))),
    ("left_tip_joint", "fixed", "left_finger", "left_tip", "0 0 0.06", {}),
    ("right_tip_joint", "fixed", "right_finger", "right_tip", "0 0 0.06", {}),
]


def _write(tmp_path, name, joints):
    path = tmp_path / f"{name}.urdf"
    path.write_text(_urdf(name, joints))
    return path


def _independent(joints):
    return [(*j[:5], {k: v for k, v in j[5].items() if k != "mimic"}) for j in joints]


def _samples(robot, n, seed):
    lo, hi = robot.joint_limits.unbind(-1)
    gen = torch.Generator().manual_seed(seed)
    return lo + (hi - lo) * torch.rand(n, robot.dof, generator=gen, dtype=torch.float64)


def _yourdfpy_pose(path, names, theta, end):
    import yourdfpy

    model = yourdfpy.URDF.load(str(path), build_scene_graph=True, load_meshes=False)
    out = []
    for row in theta.tolist():
        model.update_cfg(dict(zip(names, row)))
        out.append(model.get_transform(end, "base"))
    return torch.tensor(np.array(out))


def test_a_chain_with_mimic_joints_loads_with_its_independent_joints(tmp_path):
    robot = load_robot(_write(tmp_path, "chain", CHAIN))
    assert robot.dof == 4 and robot.joint_names == ["j1", "j2", "j4", "j6"]
    assert robot.joint_types == ("revolute", "revolute", "prismatic", "revolute")
    assert [(m.name, m.leader, m.multiplier, m.offset) for m in robot.mimic] == [
        ("j3", "j2", -0.5, 0.2), ("j5", "j1", 2.0, -0.1)]
    assert robot.full_joint_names == ("j1", "j2", "j3", "j4", "j5", "j6")
    # j1 in [-3, 3] and j5 = 2 j1 - 0.1 in [-3, 3]: j1 in [-1.45, 1.55]; j3 = -0.5 j2 + 0.2 in [-2.5, 2.5] leaves j2's
    assert torch.allclose(robot.joint_limits[0], torch.tensor([-1.45, 1.55], dtype=torch.float64))
    assert torch.equal(robot.joint_limits[1], torch.tensor([-2.0, 2.0], dtype=torch.float64))
    theta = _samples(robot, 8, 0)
    full = robot.full_joints(theta)
    j1, j2, j4, j6 = theta.unbind(-1)
    expected = torch.stack([j1, j2, -0.5 * j2 + 0.2, j4, 2.0 * j1 - 0.1, j6], -1)
    assert torch.allclose(full, expected, rtol=0, atol=1e-15)


@pytest.mark.parametrize("case", ["chain", "gripper"])
def test_forward_kinematics_equals_yourdfpy(tmp_path, case):
    joints, end = (CHAIN, "tool") if case == "chain" else (GRIPPER, "right_tip")
    path = _write(tmp_path, case, joints)
    robot = load_robot(path, end_link=end)
    theta = _samples(robot, 50, 1)
    ref = _yourdfpy_pose(path, robot.joint_names, theta, end)
    assert (robot.fk_pose(theta) - ref).abs().max() <= 1e-12
    assert (robot.fk(theta) - ref[:, :3, 3]).abs().max() <= 1e-12


def test_the_jacobian_is_the_independent_chains_times_the_coupling(tmp_path):
    robot = load_robot(_write(tmp_path, "chain", CHAIN))
    free = load_robot(_write(tmp_path, "free", _independent(CHAIN)))
    assert free.joint_names == list(robot.full_joint_names)
    theta = _samples(robot, 20, 2)
    full = robot.full_joints(theta)
    coupling = torch.zeros(6, 4, dtype=torch.float64)
    for row, name in enumerate(free.joint_names):
        leader, m, _ = COUPLING.get(name, (name, 1.0, 0.0))
        coupling[row, robot.joint_names.index(leader)] = m
    assert torch.allclose(robot.fk_pose(theta), free.fk_pose(full), rtol=0, atol=1e-14)
    expected = free.jacobian(full) @ coupling
    assert torch.allclose(robot.jacobian(theta), expected, rtol=0, atol=1e-13)
    # and the linear rows are the derivative of the position (autograd through the coupled kernel)
    x = theta[0].clone().requires_grad_(True)
    linear = torch.autograd.functional.jacobian(lambda t: robot.fk(t), x)
    assert torch.allclose(robot.jacobian(theta[0])[:3], linear, rtol=0, atol=1e-13)
    pose, jac = robot.pose_and_jacobian(theta.float())
    assert pose.dtype == torch.float32 and torch.allclose(jac.double(), expected, atol=1e-5)


def test_a_mirrored_finger_exports_the_chain_and_solves_on_every_backend(tmp_path):
    robot = load_robot(_write(tmp_path, "gripper", GRIPPER), end_link="right_tip")
    assert robot.joint_names == ["a1", "a2", "a3", "a4", "left_knuckle"]
    assert robot.full_joint_names == ("a1", "a2", "a3", "a4", "left_knuckle", "right_knuckle")
    # left in [0, 0.8], right = 0.05 - left in [-0.7, 0]: left in [0.05, 0.75]
    assert torch.allclose(robot.joint_limits[-1], torch.tensor([0.05, 0.75], dtype=torch.float64))
    assert robot.exports_serial_chain
    origins, joint, axis, prismatic = robot.serial_chain_arrays()
    assert joint.tolist()[-2:] == [4, -1] and not prismatic.any()
    theta = _samples(robot, 30, 3)
    # the arrays' own product (the layout the compiled kernels read): origin, then Rodrigues about the unit axis
    for row in theta[:5].tolist():
        pose = np.eye(4)
        for s, j in enumerate(joint.tolist()):
            pose = pose @ origins[s]
            if j >= 0:
                k = axis[j] / np.linalg.norm(axis[j])
                cross = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
                turn = np.eye(4)
                turn[:3, :3] = np.eye(3) + math.sin(row[j]) * cross + (1 - math.cos(row[j])) * cross @ cross
                pose = pose @ turn
        assert np.abs(pose - robot.fk_pose(torch.tensor(row, dtype=torch.float64)).numpy()).max() <= 1e-12
    target = robot.fk_pose(theta)
    solver = PoseIK(robot, prototypes=256, samples=2000, seed=0).fit()
    for backend in ("auto", "torch"):
        solver.backend = backend
        sol = solver.solve(target, mask=[1, 1, 1, 1, 1, 0])
        assert sol.converged.float().mean() >= 0.9
        pose = robot.fk_pose(sol.theta[sol.converged])
        assert (pose[:, :3, 3] - target[sol.converged, :3, 3]).norm(dim=-1).max() <= 1e-6
        assert robot.within_limits(sol.theta).all()
        full = robot.full_joints(sol.theta)
        assert torch.allclose(full[:, 5], 0.05 - sol.theta[:, 4], rtol=0, atol=1e-15)
        assert ((full[:, 5] >= -0.7) & (full[:, 5] <= 0.0)).all()  # the mimic joint's own limits


def test_ik_runs_over_the_independent_joints_on_the_torch_backend(tmp_path):
    robot = load_robot(_write(tmp_path, "chain", CHAIN))
    assert not robot.exports_serial_chain
    with pytest.raises(ValueError, match="j5"):
        robot.serial_chain_arrays()
    solver = PoseIK(robot, prototypes=256, samples=2000, seed=0, backend="torch").fit()
    theta = _samples(robot, 30, 4)
    target = robot.fk_pose(theta)
    sol = solver.solve(target[:, :3, 3])
    assert sol.theta.shape == (30, 4) and sol.converged.float().mean() >= 0.9
    ok = sol.converged
    assert (robot.fk(sol.theta[ok]) - target[ok, :3, 3]).norm(dim=-1).max() <= 1e-6
    full = robot.full_joints(sol.theta)
    assert torch.allclose(full[:, 4], 2.0 * sol.theta[:, 0] - 0.1, rtol=0, atol=1e-15)
    assert ((full[:, 4] >= -3) & (full[:, 4] <= 3)).all()


def test_auto_takes_torch_for_a_coupling_the_kernels_cannot_run_and_the_file_keeps_it(tmp_path):
    robot = load_robot(_write(tmp_path, "chain", CHAIN))
    with pytest.raises(ValueError, match="backend 'compiled' cannot run"):
        PoseIK(robot, backend="compiled")
    solver = PoseIK(robot, prototypes=128, samples=1000, seed=0)
    assert solver.backend == "torch"
    solver.fit()
    solver.save(tmp_path / "s.pt")
    back = PoseIK.load(tmp_path / "s.pt", robot)
    target = robot.fk(_samples(robot, 10, 5))
    assert torch.equal(back.solve(target).theta, solver.solve(target).theta)
    changed = [(*j[:5], {**j[5], "mimic": _mimic("j1", 1.5, -0.1)}) if j[0] == "j5" else j for j in CHAIN]
    other = load_robot(_write(tmp_path, "chain", changed))     # the same name and joints, another coupling
    with pytest.raises(ValueError, match="mimic joints"):
        PoseIK.load(tmp_path / "s.pt", other)


def test_a_mimic_of_a_mimic_composes(tmp_path):
    """j3 follows j2b, which follows j2: j3 = -0.5 (3 j2 + 0.1) + 0.2 = -1.5 j2 + 0.15, the same pose as that single
    coupling written out."""
    two = [*CHAIN[:2], ("j2b", "revolute", "l2", "l2b", "0 0 0.05", dict(axis="1 0 0", mimic=_mimic("j2", 3, 0.1))),
           ("j3", "revolute", "l2b", "l3", "0.4 0 0", dict(rpy="0 0.2 0", axis="0 1 0", lo=-9, hi=9,
                                                           mimic=_mimic("j2b", -0.5, 0.2))), *CHAIN[3:]]
    robot = load_robot(_write(tmp_path, "two", two))
    assert [(m.name, m.leader) for m in robot.mimic] == [("j2b", "j2"), ("j3", "j2"), ("j5", "j1")]
    j3 = robot.mimic[1]
    assert math.isclose(j3.multiplier, -1.5) and math.isclose(j3.offset, 0.15)
    free = load_robot(_write(tmp_path, "two_free", _independent(two)))
    theta = _samples(robot, 10, 5)
    j1, j2, j4, j6 = theta.unbind(-1)
    full = torch.stack([j1, j2, 3 * j2 + 0.1, -1.5 * j2 + 0.15, j4, 2 * j1 - 0.1, j6], -1)
    assert torch.allclose(robot.full_joints(theta), full, rtol=0, atol=1e-14)
    assert torch.allclose(robot.fk_pose(theta), free.fk_pose(full), rtol=0, atol=1e-14)


@pytest.mark.parametrize("change, message", [
    (("j3", _mimic("nowhere", 1, 0)), "'nowhere', which is not in the file"),
    (("j3", _mimic("j3", 1, 0)), "mimic loop"),
    (("j3", _mimic("j2", "nan", 0)), "non-finite"),
])
def test_bad_mimic_joints_are_refused_naming_the_joint(tmp_path, change, message):
    name, tag = change
    joints = [(*j[:5], {**j[5], "mimic": tag}) if j[0] == name else j for j in CHAIN]
    with pytest.raises(ValueError, match=message):
        load_robot(_write(tmp_path, "bad", joints))


def test_a_continuous_leader_needs_an_integer_multiplier(tmp_path):
    joints = [("c1", "continuous", "base", "l1", "0 0 0.3", {}),
              ("c2", "revolute", "l1", "tool", "0.2 0 0", dict(axis="0 1 0", mimic=_mimic("c1", 0.5, 0)))]
    with pytest.raises(ValueError, match="continuous joint 'c1' with multiplier 0.5"):
        load_robot(_write(tmp_path, "cont", joints))
    joints[1] = (*joints[1][:5], dict(axis="0 1 0", mimic=_mimic("c1", -1, 0)))
    robot = load_robot(_write(tmp_path, "cont", joints))
    theta = torch.tensor([[0.4], [0.4 + 2 * math.pi]], dtype=torch.float64)
    pose = robot.fk_pose(theta)
    assert torch.allclose(pose[0], pose[1], atol=1e-12)


def test_leaders_whose_mimic_limits_leave_nothing_are_refused(tmp_path):
    joints = [*CHAIN[:2], (*CHAIN[2][:5], {**CHAIN[2][5], "lo": 5, "hi": 6}), *CHAIN[3:]]
    with pytest.raises(ValueError, match="'j2'.*mimic joints \\['j3'\\]"):
        load_robot(_write(tmp_path, "empty", joints))
