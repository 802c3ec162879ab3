"""Hostile input to load_robot and every Robot method: refused with a clear error naming what is wrong."""

import math

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from torchik.robots import load_robot

METHODS = ["fk", "fk_pose", "jacobian", "pose_and_jacobian", "position_jacobian"]


def one_joint(joint_type="revolute", body="", name="r"):
    return (f'<?xml version="1.0"?><robot name="{name}"><link name="a"/><link name="b"/>'
            f'<joint name="j1" type="{joint_type}"><parent link="a"/><child link="b"/>{body}</joint></robot>')


LIMIT = '<limit lower="-1" upper="1" effort="1" velocity="1"/>'
BAD_JOINTS = {
    "zero axis": (one_joint(body='<origin xyz="0 0 0.1"/><axis xyz="0 0 0"/>' + LIMIT), r"j1.*axis"),
    "nan axis": (one_joint(body='<axis xyz="nan 0 1"/>' + LIMIT), r"j1.*axis"),
    "nan origin": (one_joint(body='<origin xyz="nan 0 0.1"/><axis xyz="0 0 1"/>' + LIMIT), r"j1.*origin"),
    "inf rpy": (one_joint(body='<origin xyz="0 0 0" rpy="0 inf 0"/><axis xyz="0 0 1"/>' + LIMIT), r"j1.*origin"),
    "lower > upper": (one_joint(body='<axis xyz="0 0 1"/><limit lower="1" upper="-1" effort="1" velocity="1"/>'),
                      r"j1.*lower limit 1\.0 > upper limit -1\.0"),
    "nan limit": (one_joint(body='<axis xyz="0 0 1"/><limit lower="nan" upper="1" effort="1" velocity="1"/>'),
                  r"j1.*non-finite limit"),
    "inf limit": (one_joint(body='<axis xyz="0 0 1"/><limit lower="-1" upper="inf" effort="1" velocity="1"/>'),
                  r"j1.*non-finite limit"),
    "mimic": (one_joint(body='<axis xyz="0 0 1"/>' + LIMIT + '<mimic joint="j0" multiplier="2"/>'),
              r"j1.*mimics joint 'j0'"),
    "prismatic without limit": (one_joint("prismatic", '<axis xyz="1 0 0"/>'), r"j1.*prismatic without <limit"),
    "floating": (one_joint("floating"), r"j1.*unsupported type 'floating'"),
    "planar": (one_joint("planar"), r"j1.*unsupported type 'planar'"),
}


@pytest.mark.parametrize("case", list(BAD_JOINTS))
def test_bad_joints_are_refused_naming_the_joint(case, tmp_path):
    text, message = BAD_JOINTS[case]
    path = tmp_path / "bad.urdf"
    path.write_text(text)
    with pytest.raises(ValueError, match=message):
        load_robot(path)


BAD_FILES = {
    "malformed": ("<robot name='x'><link name='a'></robot", "not valid XML"),
    "empty": ("", "not valid XML"),
    "plain text": ("hello", "not valid XML"),
    "wrong root": ("<model><link name='a'/></model>", "root element <model>"),
    "no joints": ("<robot name='x'><link name='a'/></robot>", "has no joints"),
    "xxe": ('<?xml version="1.0"?><!DOCTYPE r [<!ENTITY x SYSTEM "file:///etc/passwd">]><robot name="&x;"/>',
            "entit"),
    "internal entity": ('<?xml version="1.0"?><!DOCTYPE r [<!ENTITY x "y">]><robot name="r">&x;</robot>',
                        "entit"),
    "entity bomb": ('<?xml version="1.0"?><!DOCTYPE b [<!ENTITY a "aaaaaaaaaa">'
                    + "".join(f'<!ENTITY a{i} "{("&a;" if i == 0 else f"&a{i - 1};") * 10}">' for i in range(8))
                    + ']><robot name="&a7;"/>', "entit"),
    "loop": ('<robot name="x"><link name="a"/><link name="b"/>'
             '<joint name="j1" type="revolute"><parent link="a"/><child link="b"/>' + LIMIT + '</joint>'
             '<joint name="j2" type="revolute"><parent link="b"/><child link="a"/>' + LIMIT + '</joint></robot>',
             "(loop|leaf)"),
}


@pytest.mark.parametrize("case", list(BAD_FILES))
def test_bad_files_are_refused_naming_the_file(case, tmp_path, capfd):
    text, message = BAD_FILES[case]
    path = tmp_path / "hostile.urdf"
    path.write_text(text)
    with pytest.raises(ValueError, match=message) as err:
        load_robot(path)
    assert "hostile.urdf" in str(err.value)
    out, errs = capfd.readouterr()
    assert out == "" and errs == ""


def test_loop_with_end_link_is_refused(tmp_path):
    path = tmp_path / "loop.urdf"
    path.write_text(BAD_FILES["loop"][0])
    with pytest.raises(ValueError, match="loop"):
        load_robot(path, end_link="b")


def test_parser_noise_stays_quiet_and_extra_elements_are_ignored(tmp_path, capfd):
    path = tmp_path / "noisy.urdf"
    path.write_text(
        '<?xml version="1.0"?><robot name="noisy"><material name="m"/>'
        '<link name="a"><visual><geometry><mesh filename="package://nowhere/x.stl"/></geometry></visual></link>'
        '<link name="b"/><gazebo reference="a"><material>Gazebo/Blue</material></gazebo><unknown foo="1"/>'
        '<transmission name="t"><type>x</type><joint name="j1"/></transmission>'
        '<joint name="j1" type="revolute" odd="1"><parent link="a"/><child link="b"/><origin xyz="0 0 0.3"/>'
        '<axis xyz="0 0 1"/>' + LIMIT + '<dynamics damping="0.1"/><calibration rising="0"/></joint></robot>')
    robot = load_robot(path)
    assert robot.dof == 1 and robot.reach == pytest.approx(0.3)
    torch.testing.assert_close(robot.fk(torch.zeros(1, dtype=torch.float64)),
                               torch.tensor([0.0, 0.0, 0.3], dtype=torch.float64))
    out, errs = capfd.readouterr()
    assert out == "" and errs == ""


@pytest.mark.parametrize("name", ["../../../tmp/x", "/abs/dir", "a/../../../b", "puma560", "con", "name with spaces"])
def test_path_like_robot_names_are_just_names(name, tmp_path):
    path = tmp_path / "named.urdf"
    path.write_text(one_joint(body='<axis xyz="0 0 1"/>' + LIMIT, name=name))
    robot = load_robot(path)
    assert robot.name == name and not robot.has_ik
    assert sorted(p.name for p in tmp_path.iterdir()) == ["named.urdf"]


@pytest.mark.parametrize("kwargs,error,message", [
    ({"device": "bogus"}, ValueError, "load_robot: device 'bogus'"),
    ({"device": 3}, TypeError, "load_robot: device"),
    ({"dtype": torch.int64}, TypeError, "load_robot: dtype"),
    ({"dtype": "float64"}, TypeError, "load_robot: dtype"),
    ({"end_link": 5}, TypeError, "load_robot: end_link"),
])
def test_load_robot_bad_arguments(kwargs, error, message):
    with pytest.raises(error, match=message):
        load_robot("planar2r", **kwargs)


def test_load_robot_bad_name_type():
    with pytest.raises(TypeError, match="name_or_path"):
        load_robot(3)
    with pytest.raises(ValueError, match="neither a shipped robot"):
        load_robot("no/such/file.urdf")


@pytest.fixture(scope="module")
def puma():
    return load_robot("puma560")


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("value", [float("nan"), float("inf"), -float("inf")])
def test_non_finite_theta_is_refused(puma, method, value):
    theta = torch.zeros(3, 6, dtype=torch.float64)
    theta[1, 2] = value
    with pytest.raises(ValueError, match=rf"Robot\.{method}: theta must be finite"):
        getattr(puma, method)(theta)


def test_check_finite_false_propagates_nan(puma):
    theta = torch.zeros(2, 6, dtype=torch.float64)
    theta[1, 0] = float("nan")
    pose, jac = puma.pose_and_jacobian(theta, check_finite=False)
    assert torch.isfinite(pose[0]).all() and torch.isnan(pose[1, :3]).any()


@pytest.mark.parametrize("method", [*METHODS, "wrap", "within_limits"])
@pytest.mark.parametrize("theta,error,message", [
    (torch.zeros(4, 5, dtype=torch.float64), ValueError, r"\[\.\.\., 6\].*\(4, 5\)"),
    (torch.tensor(0.0, dtype=torch.float64), ValueError, r"\[\.\.\., 6\].*\(\)"),
    (torch.zeros(6, dtype=torch.int64), TypeError, "floating-point"),
    (torch.zeros(6, dtype=torch.bool), TypeError, "floating-point"),
    ([0.0] * 6, TypeError, "torch.Tensor"),
])
def test_wrong_theta(puma, method, theta, error, message):
    with pytest.raises(error, match=rf"Robot\.{method}: theta.*{message}"):
        getattr(puma, method)(theta)


@pytest.mark.parametrize("x,error,message", [
    (torch.zeros(2, 3, dtype=torch.int64), TypeError, "floating-point"),
    (torch.tensor([[float("nan"), 0.0, 0.5]], dtype=torch.float64), ValueError, "finite"),
    (torch.tensor([[float("inf"), 0.0, 0.5]], dtype=torch.float64), ValueError, "finite"),
    (torch.zeros(2, 2, dtype=torch.float64), ValueError, r"\[\.\.\., 3\]"),
    ("0.5 0 0.5", TypeError, "torch.Tensor"),
])
def test_ik_bad_input(puma, x, error, message):
    with pytest.raises(error, match=rf"Robot\.ik: x.*{message}"):
        puma.ik(x)


def test_ik_empty_batch(puma):
    theta, ok = puma.ik(torch.zeros(0, 3, dtype=torch.float64))
    assert theta.shape == (0, 6) and ok.shape == (0,)


def test_robot_to_bad_arguments(puma):
    with pytest.raises(ValueError, match="Robot.to: device 'bogus'"):
        puma.to(device="bogus")
    with pytest.raises(TypeError, match="Robot.to: dtype"):
        puma.to(dtype=torch.int32)


def test_extreme_magnitudes_stay_finite(puma):
    theta = torch.tensor([[1e300, -1e300, 1e15, 0.0, 1e-300, 5e-324]], dtype=torch.float64)
    pose, jac = puma.pose_and_jacobian(theta)
    assert torch.isfinite(pose).all() and torch.isfinite(jac).all()
    rotation = pose[0, :3, :3]
    torch.testing.assert_close(rotation @ rotation.T, torch.eye(3, dtype=torch.float64), rtol=0, atol=1e-12)


finite_angles = st.floats(min_value=-50.0, max_value=50.0, allow_nan=False)


@settings(max_examples=40, deadline=None)
@given(angles=st.lists(finite_angles, min_size=6, max_size=6))
def test_property_positions_lie_within_reach_and_rotations_are_orthonormal(puma, angles):
    theta = torch.tensor(angles, dtype=torch.float64)
    pose = puma.fk_pose(theta)
    assert pose[:3, 3].norm() <= puma.reach + 1e-12
    torch.testing.assert_close(pose[:3, :3] @ pose[:3, :3].T, torch.eye(3, dtype=torch.float64), rtol=0, atol=1e-12)
    torch.testing.assert_close(pose[3], torch.tensor([0.0, 0.0, 0.0, 1.0], dtype=torch.float64), rtol=0, atol=0)


@pytest.fixture(scope="module")
def spin(tmp_path_factory):
    path = tmp_path_factory.mktemp("spin") / "spin.urdf"
    path.write_text(one_joint("continuous", '<origin xyz="0 0 0.1"/><axis xyz="0 0 1"/>'))
    return load_robot(path)


@settings(max_examples=40, deadline=None)
@given(angle=st.floats(min_value=-1e6, max_value=1e6, allow_nan=False))
def test_property_wrap_lands_in_the_window_and_keeps_the_direction(spin, angle):
    robot = spin
    theta = torch.tensor([angle], dtype=torch.float64)
    wrapped = robot.wrap(theta)
    assert -math.pi < wrapped.item() <= math.pi
    assert math.cos(wrapped.item()) == pytest.approx(math.cos(angle), abs=1e-9)
    assert math.sin(wrapped.item()) == pytest.approx(math.sin(angle), abs=1e-9)
    assert robot.within_limits(theta).item()


@pytest.mark.parametrize("method", METHODS)
def test_a_meta_theta_is_one_clear_error(puma, method):
    with pytest.raises(ValueError, match=rf"Robot\.{method}: theta is a 'meta' tensor"):
        getattr(puma, method)(torch.zeros(3, 6, dtype=torch.float64, device="meta"))
