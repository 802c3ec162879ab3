"""Pose data sets: the pose feature from its definition, joint-uniform samples within the limits, the task field."""

import math
from pathlib import Path

import pytest
import torch

from torchik.data import IKData, make_dataset, pose_feature, split
from torchik.robots import load_robot

UR5 = Path(__file__).resolve().parents[1] / "urdf" / "ur5.urdf"


def rz(t):
    c, s = math.cos(t), math.sin(t)
    return torch.tensor([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]], dtype=torch.float64)


def test_pose_feature_is_position_then_scaled_rotation_columns():
    pose = torch.eye(4, dtype=torch.float64).repeat(2, 1, 1)
    pose[0, :3, :3] = rz(0.3)
    pose[:, :3, 3] = torch.tensor([[0.1, 0.2, 0.3], [-1.0, 0.0, 2.0]], dtype=torch.float64)
    feature = pose_feature(pose, 0.5)
    c, s = math.cos(0.3), math.sin(0.3)
    expected0 = torch.tensor([0.1, 0.2, 0.3, 0.5 * c, 0.5 * s, 0, -0.5 * s, 0.5 * c, 0], dtype=torch.float64)
    expected1 = torch.tensor([-1.0, 0.0, 2.0, 0.5, 0, 0, 0, 0.5, 0], dtype=torch.float64)
    torch.testing.assert_close(feature, torch.stack([expected0, expected1]), rtol=0, atol=1e-15)
    # the rotation part moves by about length * angle for a small rotation
    turned = pose.clone()
    turned[1, :3, :3] = rz(1e-4)
    moved = (pose_feature(turned, 0.5)[1, 3:] - feature[1, 3:]).norm()
    assert moved == pytest.approx(0.5 * math.sqrt(2) * 1e-4, rel=1e-4)


@pytest.mark.parametrize("bad,error", [(torch.zeros(3, 3), ValueError), (torch.zeros(4, 4, dtype=torch.int64), TypeError),
                                       ("pose", TypeError)])
def test_pose_feature_bad_pose(bad, error):
    with pytest.raises(error, match="pose_feature: pose"):
        pose_feature(bad, 1.0)


@pytest.mark.parametrize("length", [0.0, -1.0, float("nan"), float("inf")])
def test_pose_feature_bad_length(length):
    with pytest.raises(ValueError, match="length"):
        pose_feature(torch.eye(4), length)


def test_pose_data_set_matches_fk_and_limits():
    ur5 = load_robot(UR5)
    data = make_dataset(ur5, sampling="joint", task="pose", n=400, seed=2)
    assert data.task == "pose" and data.name == "joint" and data.x.shape == (400, 9) and data.theta.shape == (400, 6)
    lim = ur5.joint_limits
    assert ((data.theta >= lim[:, 0]) & (data.theta <= lim[:, 1])).all()
    # the whole range is used, not one branch
    assert (data.theta.min(0).values < lim[:, 0] + 0.1 * (lim[:, 1] - lim[:, 0])).all()
    pose = ur5.fk_pose(data.theta)
    torch.testing.assert_close(data.x[:, :3], pose[:, :3, 3], rtol=0, atol=0)
    torch.testing.assert_close(data.x[:, 3:6] / ur5.reach, pose[:, :3, 0], rtol=0, atol=1e-15)
    torch.testing.assert_close(data.x[:, 6:] / ur5.reach, pose[:, :3, 1], rtol=0, atol=1e-15)
    # same seed, same samples as the position task
    position = make_dataset(ur5, sampling="joint", n=400, seed=2)
    assert position.task == "position" and torch.equal(position.theta, data.theta)
    torch.testing.assert_close(position.x, data.x[:, :3], rtol=0, atol=0)


def test_continuous_and_prismatic_sampling_windows(tmp_path):
    urdf = tmp_path / "cp.urdf"
    urdf.write_text("""<robot name="cp"><link name="a"/><link name="b"/><link name="c"/>
      <joint name="spin" type="continuous"><parent link="a"/><child link="b"/><origin xyz="0 0 0.2"/>
        <axis xyz="0 0 1"/></joint>
      <joint name="slide" type="prismatic"><parent link="b"/><child link="c"/><origin xyz="0.1 0 0"/>
        <axis xyz="1 0 0"/><limit lower="0.05" upper="0.4" effort="1" velocity="1"/></joint></robot>""")
    robot = load_robot(urdf)
    data = make_dataset(robot, task="pose", n=2000, seed=0)
    assert data.name == "joint" and robot.reach == pytest.approx(0.2 + 0.1 + 0.4)
    assert data.theta[:, 0].min() >= -math.pi and data.theta[:, 0].max() <= math.pi
    assert data.theta[:, 0].min() < -3.0 and data.theta[:, 0].max() > 3.0
    assert data.theta[:, 1].min() >= 0.05 and data.theta[:, 1].max() <= 0.4
    # the tool point: radius 0.1 + slide from the spin axis, at height 0.2
    q, d = data.theta.unbind(-1)
    expected = torch.stack([(0.1 + d) * q.cos(), (0.1 + d) * q.sin(), torch.full_like(q, 0.2)], -1)
    torch.testing.assert_close(data.x[:, :3], expected, rtol=0, atol=1e-15)


def test_split_and_indexing_keep_the_task():
    data = make_dataset("puma560", sampling="joint", task="pose", n=100, seed=0)
    train, val, test = split(data, seed=0)
    assert train.task == val.task == test.task == "pose"
    assert data[:5].task == "pose" and data.to(dtype=torch.float32).task == "pose"
    assert make_dataset("planar2r").task == "position"


def test_grid_pose_data_set_of_a_builtin():
    data = make_dataset("hp6", task="pose")
    robot = load_robot("hp6")
    assert data.name == "grid" and len(data) == 1272 and data.x.shape == (1272, 9)
    torch.testing.assert_close(data.x[:, 3:6], robot.reach * robot.orientation[:, 0].expand(1272, 3), rtol=0,
                               atol=1e-12)


def test_ikdata_task_checks():
    with pytest.raises(ValueError, match="task"):
        IKData(torch.zeros(3, 3), torch.zeros(3, 2), task="orientation")
    with pytest.raises(ValueError, match=r"\[N, 9\]"):
        IKData(torch.zeros(3, 3), torch.zeros(3, 2), task="pose")
    with pytest.raises(ValueError, match="task"):
        make_dataset("puma560", sampling="joint", task="poses", n=10, seed=0)
