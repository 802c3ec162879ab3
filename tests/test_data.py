"""Tests of torchik.data: the study's data sets, trajectories and splits."""

import math
import subprocess
import sys

import pytest
import torch

from torchik.data import IKData, TRAJECTORIES, make_dataset, split, trajectory
from torchik.robots import BUILTIN_ROBOTS, load_robot

COUNTS = {"planar2r": 2016, "puma560": 1066, "hp6": 1272}
TRAJ_SIZES = {"circle": 1001, "spiral": 501, "helix": 100, "sine": 28}


@pytest.fixture(scope="module", params=BUILTIN_ROBOTS)
def dataset(request):
    return request.param, make_dataset(request.param)


def test_sizes(dataset):
    name, data = dataset
    robot = load_robot(name)
    assert len(data) == COUNTS[name]
    assert data.x.shape == (COUNTS[name], robot.task_dim) and data.theta.shape == (COUNTS[name], robot.dof)
    assert data.robot == name and data.name == "grid" and data.x.dtype == torch.float64


def test_every_sample_round_trips(dataset):
    name, data = dataset
    robot = load_robot(name)
    pose = robot.fk_pose(data.theta)
    assert (pose[:, : robot.task_dim, 3] - data.x).norm(dim=-1).max() < 1e-6
    theta, ok = robot.ik(data.x)
    assert ok.all()
    assert (robot.fk(theta) - data.x).norm(dim=-1).max() < 1e-6
    if robot.orientation is not None:
        assert (pose[:, :3, :3] - robot.orientation).abs().max() < 1e-9
        # the wrist stays away from its singularity
        assert data.theta[:, 4].sin().abs().min() > 0.4


def test_grid_neighbours_are_continuous(dataset):
    name, data = dataset
    coords = data.theta if name == "planar2r" else data.x
    index = torch.round(coords / 0.05).long()
    lookup = {tuple(i): k for k, i in enumerate(index.tolist())}
    jumps = []
    for k, i in enumerate(index.tolist()):
        for axis in range(len(i)):
            j = list(i)
            j[axis] += 1
            if tuple(j) in lookup:
                jumps.append((data.theta[lookup[tuple(j)]] - data.theta[k]).abs().max())
    assert len(jumps) > len(data)
    assert max(jumps) < 1.0


def test_planar_grid_is_the_joint_grid():
    data = make_dataset("planar2r")
    assert data.theta[:, 0].unique().numel() == 32 and data.theta[:, 1].unique().numel() == 63
    assert data.theta.min() == 0 and data.theta[:, 0].max() <= math.pi / 2 and data.theta[:, 1].max() <= math.pi


def test_cartesian_grid_points_lie_on_the_grid():
    data = make_dataset("hp6")
    assert (data.x.min(0).values >= torch.tensor([0.5, -0.25, 0.5], dtype=torch.float64) - 1e-12).all()
    assert (data.x.max(0).values <= torch.tensor([1.25, 0.25, 1.25], dtype=torch.float64) + 1e-12).all()
    torch.testing.assert_close(data.x / 0.05, torch.round(data.x / 0.05), rtol=0, atol=1e-9)


@pytest.mark.parametrize("name,kind", [(r, k) for r, ks in TRAJECTORIES.items() for k in ks])
def test_trajectories(name, kind):
    traj = trajectory(name, kind)
    data = make_dataset(name)
    robot = load_robot(name)
    assert len(traj) == TRAJ_SIZES[kind] and traj.name == kind
    theta, ok = robot.ik(traj.x)
    assert ok.all()
    assert (robot.fk(traj.theta) - traj.x).norm(dim=-1).max() < 1e-6
    # inside the training region: task-space box for the 6R arms, joint grid for the planar arm
    inside = data.theta if name == "planar2r" else data.x
    probe = traj.theta if name == "planar2r" else traj.x
    assert (probe >= inside.min(0).values - 1e-12).all() and (probe <= inside.max(0).values + 1e-12).all()
    # joint path continuous
    assert traj.theta.diff(dim=0).abs().max() < 0.5


def test_trajectory_geometry():
    circle = trajectory("planar2r", "circle").x
    torch.testing.assert_close((circle - torch.tensor([0.005, 0.10], dtype=torch.float64)).norm(dim=-1),
                               torch.full((1001,), 0.02, dtype=torch.float64))
    helix = trajectory("hp6", "helix").x
    torch.testing.assert_close((helix[:, :2] - torch.tensor([0.65, 0.0], dtype=torch.float64)).norm(dim=-1),
                               torch.full((100,), 0.125, dtype=torch.float64))
    assert helix[:, 2].max() - helix[:, 2].min() == pytest.approx(0.2)


def test_bad_trajectory_kind():
    with pytest.raises(ValueError, match="helix"):
        trajectory("puma560", "circle")


@pytest.mark.parametrize("name,sizes", [("planar2r", (1210, 403, 403)), ("puma560", (640, 213, 213)),
                                        ("hp6", (764, 254, 254))])
def test_split_sizes(name, sizes):
    data = make_dataset(name)
    train, val, test = split(data, seed=0)
    assert (len(train), len(val), len(test)) == sizes
    assert len(test) == math.floor(0.2 * len(data))
    all_x = torch.cat([train.x, val.x, test.x])
    assert torch.unique(all_x, dim=0).shape[0] == len(data)


def test_split_test_fixed_and_runs_reshuffle_deterministically():
    data = make_dataset("planar2r")
    _, _, test0 = split(data, seed=5)
    train1, val1, test1 = split(data, seed=5, run=1)
    train2, val2, test2 = split(data, seed=5, run=2)
    torch.testing.assert_close(test0.x, test1.x)
    torch.testing.assert_close(test1.x, test2.x)
    assert not torch.equal(val1.x, val2.x)
    again = split(data, seed=5, run=1)
    torch.testing.assert_close(again[1].x, val1.x)
    assert not torch.equal(split(data, seed=6)[2].x, test0.x)


def test_joint_sampling():
    a = make_dataset("puma560", sampling="joint", n=50, seed=1)
    b = make_dataset("puma560", sampling="joint", n=50, seed=1)
    torch.testing.assert_close(a.x, b.x)
    robot = load_robot("puma560")
    assert (a.theta >= robot.joint_limits[:, 0]).all() and (a.theta <= robot.joint_limits[:, 1]).all()
    ranges = torch.tensor([[0.0, 0.1]] * 6, dtype=torch.float64)
    c = make_dataset("puma560", sampling="joint", n=10, seed=0, joint_ranges=ranges)
    assert c.theta.max() <= 0.1
    with pytest.raises(ValueError, match=r"\[6, 2\]"):
        make_dataset("puma560", sampling="joint", n=10, seed=0, joint_ranges=torch.zeros(5, 2))
    with pytest.raises(ValueError, match="n and seed"):
        make_dataset("puma560", sampling="joint")


def test_ikdata_indexing_and_to():
    data = make_dataset("planar2r")
    x0, t0 = data[0]
    assert x0.shape == (2,) and t0.shape == (2,)
    part = data[:10]
    assert isinstance(part, IKData) and len(part) == 10
    f32 = data.to(dtype=torch.float32)
    assert f32.x.dtype == torch.float32 and f32.theta.dtype == torch.float32 and data.x.dtype == torch.float64
    assert make_dataset("hp6", dtype=torch.float32).x.dtype == torch.float32
    with pytest.raises(ValueError, match="same N"):
        IKData(torch.zeros(3, 2), torch.zeros(4, 2))


def test_import_does_not_pull_matplotlib():
    code = "import sys, torchik.data, torchik.robots; print('matplotlib' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_figures_and_cli(tmp_path, capsys):
    from torchik.cli import main

    assert main(["figures", "--out", str(tmp_path)]) == 0
    assert sorted(p.name for p in tmp_path.glob("*.png")) == [f"dataset_{n}.png" for n in sorted(BUILTIN_ROBOTS)]
    assert main(["data"]) == 0
    out = capsys.readouterr().out
    assert "1066" in out and "1210/403/403" in out


# sha256 (first 16 hex digits) of x then theta rounded to 1e-10 (m, rad), as float64 bytes: the study's data
# sets must not change. Raw bytes are not compared: the last bits of a matrix product depend on the CPU's
# vector instructions (the same code gave other bytes on another machine of this kind), and the rounding keeps
# the digest free of them while any real change (1e-10 and up) still changes it.
STUDY_DATA_DIGESTS = {
    ("grid", "planar2r"): "d55b9e790478dde3",
    ("grid", "puma560"): "bc72ab87bfccb1cd",
    ("grid", "hp6"): "a59bacc8303ea978",
    ("circle", "planar2r"): "139d6a40140605a0",
    ("helix", "hp6"): "e1159e4338c2a3e6",
    ("joint", "puma560"): "47bdda4d80f011de",
    ("joint", "ur5"): "c83b600b577923cf",
    ("joint_path", "ur5"): "655095b01299ae3b",
}


@pytest.mark.parametrize("kind,name", list(STUDY_DATA_DIGESTS))
def test_study_data_sets_are_bit_for_bit_unchanged(kind, name):
    import hashlib
    from pathlib import Path

    from torchik.data import JOINT_PATH

    robot = str(Path(__file__).resolve().parents[1] / "urdf" / "ur5.urdf") if name == "ur5" else name
    if kind == "grid":
        data = make_dataset(robot)
    elif kind == "joint":
        data = make_dataset(robot, sampling="joint", n=2000, seed=0)
    elif kind == JOINT_PATH:
        data = trajectory(load_robot(robot), JOINT_PATH)
    else:
        data = trajectory(robot, kind)
    digest = hashlib.sha256()
    for t in (data.x, data.theta):
        digest.update((t.double().numpy().round(10) + 0.0).tobytes())
    assert digest.hexdigest()[:16] == STUDY_DATA_DIGESTS[(kind, name)]
