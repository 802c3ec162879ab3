"""URDF trees: several root links, sub-chains between a base and an end link, and the chain-shape warnings.

The reference kinematics is composed here from the joint origins and axes written in the test's own URDF
(Rodrigues' rotation about the unit axis, the translation along it for a prismatic joint).
"""

from __future__ import annotations

import math
import warnings

import pytest
import torch

from torchik.robots import load_robot

LIMIT = '<limit lower="-3" upper="3" effort="1" velocity="1"/>'


def joint(name, parent, child, xyz, rpy, axis=None, kind="revolute", limit=LIMIT):
    body = f'<origin xyz="{" ".join(map(str, xyz))}" rpy="{" ".join(map(str, rpy))}"/>'
    if axis is not None:
        body += f'<axis xyz="{" ".join(map(str, axis))}"/>' + limit
    return f'<joint name="{name}" type="{kind}"><parent link="{parent}"/><child link="{child}"/>{body}</joint>'


# A torso on a waist joint carrying two 3R arms, each ending in a gripper finger; joint origins with
# rotations and oblique axes, so a swapped product order or a dropped origin rotation changes the pose.
TORSO = [
    ("waist", "base", "torso", (0.0, 0.0, 0.4), (0.0, 0.0, 0.3), (0, 0, 1), "revolute"),
    ("l1", "torso", "l_upper", (0.0, 0.2, 0.3), (0.2, 0.0, 0.0), (0, 1, 0), "revolute"),
    ("l2", "l_upper", "l_fore", (0.25, 0.0, 0.0), (0.0, 0.1, -0.2), (1, 1, 0), "revolute"),
    ("l3", "l_fore", "l_hand", (0.2, 0.05, 0.0), (0.0, 0.0, 0.0), (0, 0, 1), "revolute"),
    ("l_finger", "l_hand", "l_tip", (0.05, 0.0, 0.0), (0.0, 0.0, 0.0), (0, 1, 0), "prismatic"),
    ("r1", "torso", "r_upper", (0.0, -0.2, 0.3), (-0.2, 0.0, 0.0), (0, 1, 0), "revolute"),
    ("r2", "r_upper", "r_fore", (0.25, 0.0, 0.0), (0.3, 0.0, 0.0), (0, 2, 1), "revolute"),
    ("r3", "r_fore", "r_hand", (0.2, -0.05, 0.0), (0.0, 0.0, 0.5), (1, 0, 0), "revolute"),
    ("r_tool", "r_hand", "r_tcp", (0.1, 0.0, 0.02), (0.0, 0.0, 0.0), None, "fixed"),
    ("r_finger", "r_tcp", "r_tip", (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0, 0, 1), "prismatic"),
]
# An unconnected sensor tree listed first: its root is the first root a parser meets.
SENSOR = [("cam_mount", "sensor_base", "camera", (0.1, 0.0, 0.0), (0.0, 0.0, 0.0), None, "fixed")]


def urdf(joints, links_first=("sensor_base", "camera")):
    links = list(links_first)
    for _, parent, child, *_ in joints:
        for name in (parent, child):
            if name not in links:
                links.append(name)
    body = "".join(f'<link name="{n}"/>' for n in links)
    for name, parent, child, xyz, rpy, axis, kind in joints:
        limit = '<limit lower="0" upper="0.04" effort="1" velocity="1"/>' if kind == "prismatic" else LIMIT
        body += joint(name, parent, child, xyz, rpy, axis, kind, limit)
    return f'<?xml version="1.0"?><robot name="torso">{body}</robot>'


def rpy_matrix(r, p, y):
    def axis_rot(i, a):
        c, s = math.cos(a), math.sin(a)
        m = torch.eye(3, dtype=torch.float64)
        j, k = [(1, 2), (0, 2), (0, 1)][i]
        m[j, j], m[k, k] = c, c
        m[j, k], m[k, j] = (-s, s) if i != 1 else (s, -s)
        return m

    return axis_rot(2, y) @ axis_rot(1, p) @ axis_rot(0, r)


def rodrigues(axis, q):
    k = torch.tensor(axis, dtype=torch.float64)
    k = k / k.norm()
    cross = torch.tensor([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]], dtype=torch.float64)
    return math.cos(q) * torch.eye(3, dtype=torch.float64) + math.sin(q) * cross + (1 - math.cos(q)) * torch.outer(k, k)


def transform(rot=None, p=(0.0, 0.0, 0.0)):
    t = torch.eye(4, dtype=torch.float64)
    if rot is not None:
        t[:3, :3] = rot
    t[:3, 3] = torch.tensor(p, dtype=torch.float64)
    return t


def reference_pose(joints, names, q):
    """Product of origin and motion transforms along ``names`` (base to tip), q for the actuated ones."""
    table = {j[0]: j for j in joints}
    t, k = torch.eye(4, dtype=torch.float64), 0
    for name in names:
        _, _, _, xyz, rpy, axis, kind = table[name]
        t = t @ transform(rpy_matrix(*rpy), xyz)
        if kind == "revolute":
            t = t @ transform(rodrigues(axis, q[k]))
            k += 1
        elif kind == "prismatic":
            a = torch.tensor(axis, dtype=torch.float64)
            t = t @ transform(p=(q[k] * a / a.norm()).tolist())
            k += 1
    return t


@pytest.fixture
def torso_file(tmp_path):
    path = tmp_path / "torso.urdf"
    path.write_text(urdf(SENSOR + TORSO))
    return path


def configurations(dof, n=5, seed=0):
    g = torch.Generator().manual_seed(seed)
    return (torch.rand(n, dof, generator=g, dtype=torch.float64) - 0.5) * 2.0


@pytest.mark.parametrize("base,end,names", [
    ("torso", "l_hand", ["l1", "l2", "l3"]),
    ("base", "l_hand", ["waist", "l1", "l2", "l3"]),
    ("l_upper", "l_hand", ["l2", "l3"]),
    ("torso", "r_tcp", ["r1", "r2", "r3", "r_tool"]),
    (None, "r_tcp", ["waist", "r1", "r2", "r3", "r_tool"]),
])
def test_sub_chain_fk_equals_the_product_of_origins_and_joint_motions(torso_file, base, end, names):
    robot = load_robot(torso_file, base_link=base, end_link=end)
    actuated = [n for n in names if dict((j[0], j[6]) for j in TORSO)[n] != "fixed"]
    assert robot.joint_names == actuated
    assert robot.base_link == (base or "base") and robot.end_link == end
    theta = configurations(robot.dof)
    pose = robot.fk_pose(theta)
    for i in range(theta.shape[0]):
        torch.testing.assert_close(pose[i], reference_pose(TORSO, names, theta[i].tolist()), rtol=0, atol=1e-14)


def test_a_sensor_tree_listed_first_does_not_hide_the_arm(torso_file):
    robot = load_robot(torso_file, end_link="l_hand")
    assert robot.base_link == "base" and robot.joint_names == ["waist", "l1", "l2", "l3"]


def test_the_sensor_tree_itself_has_nothing_to_move(torso_file):
    with pytest.raises(ValueError, match="no actuated joint between 'sensor_base' and 'camera'"):
        load_robot(torso_file, end_link="camera")


def test_no_end_link_in_a_file_with_several_trees_lists_leaves_and_roots(torso_file):
    with pytest.raises(ValueError, match=r"leaf links .*root links \['sensor_base', 'base'\].*pass end_link"):
        load_robot(torso_file)


def test_base_link_picks_the_only_leaf_below_it(tmp_path):
    path = tmp_path / "one_arm.urdf"
    path.write_text(urdf(SENSOR + TORSO[:4]))
    robot = load_robot(path, base_link="torso")
    assert robot.end_link == "l_hand" and robot.joint_names == ["l1", "l2", "l3"]


@pytest.mark.parametrize("kwargs,message", [
    ({"base_link": "r_upper", "end_link": "l_hand"},
     r"base_link 'r_upper' is not on the path from end_link 'l_hand' up to its root link 'base'"),
    ({"base_link": "sensor_base", "end_link": "l_hand"}, r"root links \['sensor_base', 'base'\]"),
    ({"base_link": "nowhere", "end_link": "l_hand"}, r"base_link 'nowhere' not found in URDF file"),
    ({"end_link": "nowhere"}, r"end_link 'nowhere' not found in URDF file"),
    ({"base_link": "l_hand", "end_link": "l_hand"}, r"end_link 'l_hand' of URDF file .* is base_link"),
    ({"base_link": "torso"}, r"leaf links below base_link 'torso'"),
])
def test_bad_base_and_end_links_are_refused_naming_them(torso_file, kwargs, message):
    with pytest.raises(ValueError, match=message):
        load_robot(torso_file, **kwargs)


def test_base_link_of_the_wrong_type_is_a_type_error(torso_file):
    with pytest.raises(TypeError, match="load_robot: base_link must be a str or None, got int"):
        load_robot(torso_file, base_link=3, end_link="l_hand")


def test_a_chain_ending_in_a_finger_warns_naming_the_joints(torso_file):
    with pytest.warns(UserWarning, match="ends in prismatic joint 'l_finger' after revolute joint 'l3'"):
        load_robot(torso_file, base_link="torso", end_link="l_tip")
    # A fixed tool frame between the wrist and the finger does not hide it.
    with pytest.warns(UserWarning, match="ends in prismatic joint 'r_finger' after revolute joint 'r3'"):
        load_robot(torso_file, base_link="torso", end_link="r_tip")


def test_an_arm_without_its_finger_loads_silently(torso_file):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        load_robot(torso_file, base_link="torso", end_link="l_hand")


def test_more_than_seven_joints_warns_naming_them(tmp_path):
    chain = [(f"j{i}", f"a{i}", f"a{i + 1}", (0.1, 0.0, 0.0), (0.0, 0.0, 0.0), (0, 0, 1), "revolute")
             for i in range(8)]
    path = tmp_path / "long.urdf"
    path.write_text(urdf(chain, links_first=()))
    with pytest.warns(UserWarning, match=r"8 actuated joints \['j0', 'j1', .*'j7'\]"):
        robot = load_robot(path)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert load_robot(path, base_link="a1").dof == 7


def test_builtin_with_a_base_link_has_no_closed_form_ik():
    robot = load_robot("puma560", base_link="link1")
    assert not robot.has_ik and robot.dof == 5
    assert load_robot("puma560").base_link == "base_link"
