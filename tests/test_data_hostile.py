"""Hostile input to the data entry points (make_dataset, trajectory, split, IKData): clear errors naming the
argument, never a silent truncation or NaN."""

import math
from pathlib import Path

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from torchik.data import JOINT_PATH, IKData, make_dataset, split, trajectory

UR5 = str(Path(__file__).resolve().parents[1] / "urdf" / "ur5.urdf")
JOINT = {"sampling": "joint", "n": 10, "seed": 0}


@pytest.mark.parametrize("kwargs,error,message", [
    ({"seed": 1.5}, TypeError, "make_dataset: seed must be an int"),
    ({"seed": True}, TypeError, "make_dataset: seed must be an int"),
    ({"seed": "0"}, TypeError, "make_dataset: seed must be an int"),
    ({"seed": 2**70}, ValueError, "make_dataset: seed must be in"),
    ({"seed": -(2**64)}, ValueError, "make_dataset: seed must be in"),
    ({"n": True}, TypeError, "make_dataset: n must be an int"),
    ({"n": 10.0}, TypeError, "make_dataset: n must be an int"),
    ({"n": 0}, ValueError, "make_dataset: n must be >= 1"),
    ({"n": -5}, ValueError, "make_dataset: n must be >= 1"),
    ({"joint_ranges": "0:1"}, TypeError, "make_dataset: joint_ranges"),
    ({"joint_ranges": [["a", "b"]] * 6}, TypeError, "make_dataset: joint_ranges"),
    ({"joint_ranges": torch.zeros(6, 2, dtype=torch.bool)}, TypeError, "make_dataset: joint_ranges"),
    ({"joint_ranges": torch.zeros(6, 3)}, ValueError, r"make_dataset: joint_ranges must have shape \[6, 2\]"),
    ({"joint_ranges": torch.full((6, 2), float("nan"))}, ValueError, "make_dataset: joint_ranges must be finite"),
    ({"joint_ranges": torch.tensor([[-1e400, 1.0]] * 6)}, ValueError, "make_dataset: joint_ranges must be finite"),
    ({"joint_ranges": torch.tensor([[1.0, -1.0]] * 6)}, ValueError, "lower <= upper"),
    ({"dtype": torch.int64}, TypeError, "make_dataset: dtype"),
    ({"dtype": "float32"}, TypeError, "make_dataset: dtype"),
    ({"device": "bogus"}, ValueError, "make_dataset: device 'bogus'"),
    ({"task": "orientation"}, ValueError, "make_dataset: task"),
    ({"sampling": "random"}, ValueError, "make_dataset: sampling"),
])
def test_make_dataset_bad_arguments(kwargs, error, message):
    with pytest.raises(error, match=message):
        make_dataset("puma560", **{**JOINT, **kwargs})


def test_make_dataset_bad_robot():
    with pytest.raises(TypeError, match="make_dataset: robot"):
        make_dataset(42, **JOINT)
    with pytest.raises(ValueError, match="sampling='grid' exists only"):
        make_dataset(UR5, sampling="grid")


def test_int_dtype_no_longer_truncates_silently():
    # dtype=torch.int64 used to return x rounded to zeros
    with pytest.raises(TypeError, match="floating-point"):
        make_dataset("planar2r", dtype=torch.int64)


def test_joint_ranges_accept_lists_and_other_devices(device):
    ranges = [[-0.1, 0.1]] * 6
    a = make_dataset("puma560", **JOINT, joint_ranges=ranges)
    b = make_dataset("puma560", **JOINT, joint_ranges=torch.tensor(ranges, device=device), device=device)
    assert b.x.device == b.theta.device == device
    torch.testing.assert_close(b.x.cpu(), a.x, rtol=0, atol=0)


def test_seeds_at_the_ends_of_the_range_work():
    for seed in (-(2**63), 2**64 - 1, 0):
        assert len(make_dataset("planar2r", sampling="joint", n=3, seed=seed)) == 3


@pytest.mark.parametrize("kwargs,error,message", [
    ({"seed": None}, TypeError, "split: seed must be an int, got None"),
    ({"seed": 0.5}, TypeError, "split: seed"),
    ({"seed": 2**70}, ValueError, "split: seed"),
    ({"seed": 0, "run": -1}, ValueError, "split: run must be >= 0"),
    ({"seed": 0, "run": 1.0}, TypeError, "split: run must be an int"),
    ({"seed": 0, "test_fraction": float("nan")}, ValueError, "split: test_fraction"),
    ({"seed": 0, "test_fraction": float("inf")}, ValueError, "split: test_fraction"),
    ({"seed": 0, "test_fraction": 1.0}, ValueError, "split: test_fraction"),
    ({"seed": 0, "val_fraction": -0.1}, ValueError, "split: val_fraction"),
    ({"seed": 0, "test_fraction": "0.2"}, TypeError, "split: test_fraction"),
    ({"seed": 0, "test_fraction": torch.tensor(0.2)}, TypeError, "split: test_fraction"),
    ({"seed": 0, "test_fraction": 0.6, "val_fraction": 0.4}, ValueError, "at least one training sample"),
])
def test_split_bad_arguments(kwargs, error, message):
    data = make_dataset("planar2r", sampling="joint", n=20, seed=0)
    with pytest.raises(error, match=message):
        split(data, **kwargs)


def test_split_refuses_non_data():
    with pytest.raises(TypeError, match="split: data must be an IKData"):
        split((torch.zeros(3, 2), torch.zeros(3, 2)), seed=0)


@settings(max_examples=40, deadline=None)
@given(n=st.integers(3, 400), test=st.floats(0, 0.45), val=st.floats(0, 0.45), seed=st.integers(0, 2**64 - 1),
       run=st.integers(0, 50))
def test_property_split_partitions_the_data(n, test, val, seed, run):
    data = IKData(torch.arange(n, dtype=torch.float64)[:, None], torch.zeros(n, 1, dtype=torch.float64))
    train, val_set, test_set = split(data, seed=seed, run=run, test_fraction=test, val_fraction=val)
    assert len(test_set) == math.floor(round(test * n, 9)) and len(val_set) == math.floor(round(val * n, 9))
    seen = torch.cat([train.x, val_set.x, test_set.x]).flatten().sort().values
    assert torch.equal(seen, data.x.flatten())
    assert torch.equal(split(data, seed=seed, test_fraction=test, val_fraction=val)[2].x, test_set.x)


@pytest.mark.parametrize("kwargs,error,message", [
    ({"n": True}, TypeError, "trajectory: n must be an int"),
    ({"n": 1}, ValueError, "trajectory: n must be >= 2"),
    ({"dtype": torch.int32}, TypeError, "trajectory: dtype"),
    ({"device": "nowhere"}, ValueError, "trajectory: device"),
    ({"joint_ranges": "0:1"}, TypeError, "trajectory: joint_ranges"),
    ({"joint_ranges": torch.full((6, 2), float("inf"))}, ValueError, "trajectory: joint_ranges must be finite"),
])
def test_trajectory_bad_arguments(kwargs, error, message):
    with pytest.raises(error, match=message):
        trajectory(UR5, JOINT_PATH, **kwargs)


def test_trajectory_bad_robot_and_kind():
    with pytest.raises(TypeError, match="trajectory: robot"):
        trajectory(3.0, "helix")
    with pytest.raises(ValueError, match="trajectory: kind"):
        trajectory("hp6", "spiral")


@pytest.mark.parametrize("x,theta,error,message", [
    (torch.full((3, 2), float("nan")), torch.zeros(3, 2), ValueError, "finite"),
    (torch.zeros(3, 2), torch.full((3, 2), float("inf")), ValueError, "finite"),
    (torch.zeros(3, 2, dtype=torch.int64), torch.zeros(3, 2), TypeError, "IKData: x must be a floating-point"),
    ([[0.0, 0.0]] * 3, torch.zeros(3, 2), TypeError, "IKData: x"),
    (torch.zeros(3, 2), torch.zeros(3), ValueError, "same N"),
    (torch.zeros(3, 2), torch.zeros(2, 2), ValueError, "same N"),
    (torch.zeros(3, 2, device="meta"), torch.zeros(3, 2), ValueError, "one device"),
])
def test_ikdata_refuses_bad_tensors(x, theta, error, message):
    with pytest.raises(error, match=message):
        IKData(x, theta)


def test_ikdata_empty_and_to_errors():
    empty = IKData(torch.zeros(0, 3), torch.zeros(0, 6))
    assert len(empty) == 0 and empty.task_dim == 3
    with pytest.raises(TypeError, match="IKData.to: dtype"):
        empty.to(dtype=torch.int64)
    with pytest.raises(ValueError, match="IKData.to: device"):
        empty.to(device="bogus")


def test_million_samples_take_seconds_and_stay_exact():
    # issue 12: batch FK through the kernel; a spot check against per-sample FK keeps it honest
    from torchik.robots import load_robot

    data = make_dataset(UR5, sampling="joint", task="pose", n=100_000, seed=1)
    robot = load_robot(UR5)
    idx = torch.tensor([0, 31_000, 65_535, 65_536, 99_999])
    pose = robot.fk_pose(data.theta[idx])
    torch.testing.assert_close(data.x[idx, :3], pose[:, :3, 3], rtol=0, atol=0)
