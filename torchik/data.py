"""The study's data sets, trajectories and train/validation/test splits (pure torch).

* :func:`make_dataset`: the three data sets of the reference study (planar joint grid, PUMA 560 and HP6
  Cartesian grids through closed-form IK), or joint-uniform samples of any robot through forward kinematics,
  with positions or full poses (:func:`pose_feature`) as inputs x.
* :func:`trajectory`: the study's test trajectories in the task space, with the desired joint angles.
* :func:`split`: the 60/20/20 protocol, a test set fixed by ``seed`` and a train/validation re-split per run.
* :func:`plot_datasets`: figures of the data sets and trajectories (matplotlib is imported only there).

Grids are built from integer indices times the step, so the counts are exact: planar 2016 samples, PUMA 560
1066 (the study's count), HP6 1272 with our fixed orientation (the study reports 1018 with an unstated one).
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path

import torch

from torchik import geometry
from torchik._checks import check_float_dtype, check_int, check_number, check_seed, resolve_device
from torchik._io import atomic_write
from torchik.robots import BUILTIN_ROBOTS, Robot, load_robot

__all__ = [
    "GRID_STEP",
    "IKData",
    "JOINT_PATH",
    "TRAJECTORIES",
    "TASKS",
    "make_dataset",
    "plot_datasets",
    "pose_feature",
    "split",
    "trajectory",
    "trajectory_kinds",
]

GRID_STEP = 0.05
"""Step of the study's grids: rad for the planar joint grid, m for the Cartesian grids."""

# Cartesian grid bounds (lower, upper) per axis, in metres, from the spec (study.md, section 3).
_CARTESIAN_GRID = {
    "puma560": ((0.25, 0.75), (-0.25, 0.25), (0.25, 0.75)),
    "hp6": ((0.5, 1.25), (-0.25, 0.25), (0.5, 1.25)),
}

TRAJECTORIES: dict[str, tuple[str, ...]] = {"planar2r": ("circle", "spiral"), "puma560": ("helix", "sine"),
                                           "hp6": ("helix", "sine")}
"""Trajectory kinds per built-in robot."""

JOINT_PATH = "joint_path"
"""The trajectory kind of robots without a study trajectory (any URDF): a smooth closed joint-space path."""

TASKS: tuple[str, ...] = ("position", "pose")
"""What the inputs x of a data set are: end-effector positions, or poses as :func:`pose_feature`."""

POSE_FEATURE_DIM = 9
"""Width of :func:`pose_feature`: position (3) and two scaled rotation columns (3 + 3)."""



def _required_seed(owner: str, seed) -> int:
    # Data sets and splits are reproducible by contract: unlike the models, they take no fresh seed.
    if seed is None:
        raise TypeError(f"{owner}: seed must be an int, got None")
    return check_seed(owner, "seed", seed)


def pose_feature(pose: torch.Tensor, length: float) -> torch.Tensor:
    """The pose feature that pose data sets use as inputs x: position and two scaled rotation columns.

    ``[p; length * r1; length * r2]`` with p the translation and r1, r2 the first two columns of the rotation R
    of ``pose``. The two columns are a continuous and unique representation of the rotation (the "6-D"
    representation: R follows back from them by Gram-Schmidt, r3 = r1 x r2), unlike Euler angles or
    quaternions, which jump or are two-valued; a smooth inverse map stays smooth in it. Multiplying them by a
    length (the robot's :attr:`~torchik.robots.Robot.reach`) makes the rotation part metres, so that distances
    between features weigh position and orientation alike: an orientation error of e rad moves the rotation
    part by about ``length * e``, as much as the tool tip at distance ``length`` moves.

    Args:
        pose: Homogeneous transforms (only the top three rows are read).
        length: Scale of the rotation columns, in metres (> 0).

    Returns:
        The features.

    Shape:
        - pose: ``[..., 4, 4]``
        - output: ``[..., 9]``

    Raises:
        TypeError: If ``pose`` is not a floating-point tensor or ``length`` is not a real number.
        ValueError: If ``pose`` is not ``[..., 4, 4]`` or ``length`` is not finite and > 0.
    """
    if not isinstance(pose, torch.Tensor) or not pose.is_floating_point():
        raise TypeError(f"pose_feature: pose must be a floating-point tensor, got {_describe(pose)}")
    if pose.ndim < 2 or tuple(pose.shape[-2:]) != (4, 4):
        raise ValueError(f"pose_feature: pose must have shape [..., 4, 4], got {tuple(pose.shape)}")
    return geometry.pose_feature(pose, check_number("pose_feature", "length", length))


def _describe(value) -> str:
    return f"{value.dtype} tensor" if isinstance(value, torch.Tensor) else type(value).__name__


def trajectory_kinds(robot: str | Robot) -> tuple[str, ...]:
    """Trajectory kinds available for a robot: the study's for the built-ins, ``("joint_path",)`` otherwise."""
    name = robot.name if isinstance(robot, Robot) else str(robot)
    if name in TRAJECTORIES and (not isinstance(robot, Robot) or robot.has_ik):
        return TRAJECTORIES[name]
    return (JOINT_PATH,)


@dataclass
class IKData:
    """Samples (x, theta) of an inverse kinematic map.

    Attributes:
        x: Inputs: end-effector positions in metres (``task="position"``), or pose features
            ``pose_feature(pose, robot.reach)`` (``task="pose"``, see :func:`pose_feature`).
        theta: Joint values (radians, metres for prismatic joints).
        robot: Name of the robot the samples belong to.
        name: What the samples are (``"grid"``, ``"joint"``, ``"circle"``, ``"train"``, ...).
        task: What x is: ``"position"`` or ``"pose"`` (one of :data:`TASKS`).

    Shape:
        - x: ``[N, task_dim]`` (``task_dim`` = 9 for poses)
        - theta: ``[N, dof]``

    Raises:
        TypeError: If x or theta is not a floating-point tensor.
        ValueError: If the shapes do not match, x and theta live on different devices, a value is NaN or inf,
            or ``task`` is unknown (or ``"pose"`` with x not 9 wide).
    """

    x: torch.Tensor
    theta: torch.Tensor
    robot: str = ""
    name: str = ""
    task: str = "position"

    def __post_init__(self) -> None:
        for arg, value in (("x", self.x), ("theta", self.theta)):
            if not isinstance(value, torch.Tensor) or not value.is_floating_point():
                raise TypeError(f"IKData: {arg} must be a floating-point tensor, got {_describe(value)}")
        if self.x.ndim != 2 or self.theta.ndim != 2 or self.x.shape[0] != self.theta.shape[0]:
            raise ValueError(
                f"IKData: x and theta must have shapes [N, task_dim] and [N, dof] with the same N, "
                f"got {tuple(self.x.shape)} and {tuple(self.theta.shape)}"
            )
        if self.x.device != self.theta.device:
            raise ValueError(f"IKData: x and theta must be on one device, got {self.x.device} and {self.theta.device}")
        if self.task not in TASKS:
            raise ValueError(f"IKData: task must be one of {list(TASKS)}, got {self.task!r}")
        if self.task == "pose" and self.x.shape[1] != POSE_FEATURE_DIM:
            raise ValueError(f"IKData: task='pose' needs x of shape [N, {POSE_FEATURE_DIM}], got {tuple(self.x.shape)}")
        if not (bool(torch.isfinite(self.x).all()) and bool(torch.isfinite(self.theta).all())):
            raise ValueError("IKData: x and theta must be finite, got NaN or inf")

    def __len__(self) -> int:
        return self.x.shape[0]

    def __getitem__(self, index) -> IKData | tuple[torch.Tensor, torch.Tensor]:
        """``data[i]`` gives ``(x[i], theta[i])``; a slice, index tensor or mask gives an :class:`IKData`."""
        if isinstance(index, int):
            return self.x[index], self.theta[index]
        return IKData(self.x[index], self.theta[index], self.robot, self.name, self.task)

    @property
    def task_dim(self) -> int:
        """Dimension of x."""
        return self.x.shape[1]

    @property
    def dof(self) -> int:
        """Dimension of theta."""
        return self.theta.shape[1]

    def to(self, dtype: torch.dtype | None = None, device: torch.device | str | None = None) -> IKData:
        """Return a copy with ``x`` and ``theta`` in ``dtype`` / on ``device`` (``None`` keeps them).

        Raises:
            TypeError: If ``dtype`` is not a floating-point dtype.
            ValueError: If ``device`` is not available.
        """
        if dtype is not None:
            check_float_dtype("IKData.to", "dtype", dtype)
        if device is not None:
            device = resolve_device("IKData.to", "device", device)
        return IKData(self.x.to(dtype=dtype, device=device), self.theta.to(dtype=dtype, device=device),
                      self.robot, self.name, self.task)


def _as_robot(robot: str | os.PathLike | Robot, owner: str) -> Robot:
    if isinstance(robot, Robot):
        return robot
    if not isinstance(robot, (str, os.PathLike)):
        raise TypeError(f"{owner}: robot must be a Robot, a built-in name or a URDF path, got {type(robot).__name__}")
    return load_robot(robot)


def _cartesian_grid(bounds, dtype, device) -> torch.Tensor:
    axes = []
    for lo, hi in bounds:
        n = round((hi - lo) / GRID_STEP) + 1
        axes.append(lo + torch.arange(n, dtype=torch.float64) * GRID_STEP)
    grid = torch.stack(torch.meshgrid(*axes, indexing="ij"), dim=-1).reshape(-1, len(bounds))
    return grid.to(dtype=dtype, device=device)


def make_dataset(
    robot: str | os.PathLike | Robot,
    *,
    sampling: str | None = None,
    task: str = "position",
    n: int | None = None,
    seed: int | None = None,
    joint_ranges: torch.Tensor | None = None,
    dtype: torch.dtype = torch.float64,
    device: torch.device | str = "cpu",
) -> IKData:
    """Build a data set of (x, theta) samples.

    ``sampling="grid"`` (default for the built-ins) gives the study's sets:

    * planar2r: joint grid theta1 in [0, pi/2], theta2 in [0, pi], step 0.05 rad -> 2016 samples;
    * puma560: Cartesian grid x in [0.25, 0.75], y in [-0.25, 0.25], z in [0.25, 0.75] m, step 0.05, through
      :meth:`Robot.ik` at the fixed orientation, unreachable points removed -> 1066 samples;
    * hp6: grid x in [0.5, 1.25], y in [-0.25, 0.25], z in [0.5, 1.25] m, step 0.05 (2816 points) -> 1272.

    Samples are in grid order (the first coordinate varies slowest).

    ``sampling="joint"`` (default for other URDFs) draws ``n`` joint vectors uniformly within
    ``joint_ranges`` (default: the robot's ``joint_limits``; continuous joints over their window (-pi, pi),
    prismatic joints over their travel in metres) and maps them through forward kinematics. Restrict
    ``joint_ranges`` to one IK branch for a position map to be a function.

    ``task="position"`` makes x the end-effector position; ``task="pose"`` makes it the pose feature
    ``pose_feature(fk_pose(theta), robot.reach)`` (position and the first two rotation columns scaled by the
    robot's reach; see :func:`pose_feature`), which pose IK over the whole joint space learns from.

    Samples are computed in float64 on the CPU (so they do not depend on ``dtype`` or ``device``), through the
    batched forward kinematics of :class:`Robot`; a million joint samples take about a second.

    Args:
        robot: A built-in name, a URDF path or a :class:`Robot`.
        sampling: ``"grid"`` or ``"joint"``.
        task: ``"position"`` or ``"pose"`` (one of :data:`TASKS`).
        n: Number of samples (``"joint"`` only), >= 1.
        seed: Seed of the ``torch.Generator`` (``"joint"`` only), an int in [-2**63, 2**64 - 1].
        joint_ranges: Tensor ``[dof, 2]`` of finite (lower, upper) bounds (``"joint"`` only).
        dtype: Floating-point dtype of the returned tensors.
        device: device of the returned tensors.

    Returns:
        The data set; ``name`` is the sampling and ``task`` the task.

    Shape:
        - joint_ranges: ``[dof, 2]``
        - x: ``[n, task_dim]`` for positions, ``[n, 9]`` for poses
        - theta: ``[n, dof]``

    Raises:
        TypeError: For arguments of the wrong type (``seed=1.5``, ``n=True``, ``joint_ranges="0:1"``, an
            integer ``dtype``, ...).
        ValueError: For an unknown sampling or task, ``"grid"`` on a robot without one, missing ``n``/``seed``,
            ``n < 1``, a seed out of range, a ``joint_ranges`` of the wrong shape, non-finite or with
            lower > upper, a pose task on a robot of zero reach, or a device that is not available.

    Example:
        >>> data = make_dataset("puma560", sampling="joint", task="pose", n=100, seed=0)
        >>> data.x.shape, data.task
        (torch.Size([100, 9]), 'pose')
    """
    robot = _as_robot(robot, "make_dataset")
    dtype = check_float_dtype("make_dataset", "dtype", dtype)
    device = resolve_device("make_dataset", "device", device)
    if task not in TASKS:
        raise ValueError(f"make_dataset: task must be one of {list(TASKS)}, got {task!r}")
    builtin = robot.name in BUILTIN_ROBOTS and robot.has_ik
    if sampling is None:
        sampling = "grid" if builtin else "joint"
    if sampling == "grid":
        if not builtin:
            raise ValueError(
                f"make_dataset: sampling='grid' exists only for {list(BUILTIN_ROBOTS)}, got robot {robot.name!r}"
            )
        x, theta = _grid_dataset(robot)
    elif sampling == "joint":
        theta = _joint_samples(robot, n, seed, joint_ranges)
        x = None
    else:
        raise ValueError(f"make_dataset: sampling must be 'grid' or 'joint', got {sampling!r}")
    if task == "pose":
        if not robot.reach > 0:
            raise ValueError(f"make_dataset: task='pose' needs a robot of positive reach, {robot.name!r} has 0")
        x = pose_feature(robot.fk_pose(theta), robot.reach)
    elif x is None:
        x = robot.fk(theta)
    return IKData(x.to(dtype=dtype, device=device), theta.to(dtype=dtype, device=device), robot.name, sampling,
                  task)


def _grid_dataset(robot: Robot) -> tuple[torch.Tensor, torch.Tensor]:
    if robot.name == "planar2r":
        theta = _cartesian_grid(((0.0, 1.55), (0.0, 3.10)), torch.float64, "cpu")
        return robot.fk(theta), theta
    x = _cartesian_grid(_CARTESIAN_GRID[robot.name], torch.float64, "cpu")
    theta, reachable = robot.ik(x)
    return x[reachable], theta[reachable]


def _joint_samples(robot: Robot, n, seed, joint_ranges) -> torch.Tensor:
    if n is None or seed is None:
        raise ValueError(f"make_dataset: sampling='joint' needs n and seed, got n={n!r}, seed={seed!r}")
    n = check_int("make_dataset", "n", n, minimum=1)
    seed = _required_seed("make_dataset", seed)
    ranges = _check_joint_ranges(robot, joint_ranges, "make_dataset")
    generator = torch.Generator().manual_seed(seed)
    u = torch.rand(n, robot.dof, generator=generator, dtype=torch.float64)
    return ranges[:, 0] + u * (ranges[:, 1] - ranges[:, 0])


def trajectory(robot: str | os.PathLike | Robot, kind: str, *, joint_ranges: torch.Tensor | None = None,
               n: int = 100, dtype: torch.dtype = torch.float64, device: torch.device | str = "cpu") -> IKData:
    """A test trajectory of the study, with the desired joint angles from closed-form IK.

    Robots without a study trajectory (any URDF) have ``kind="joint_path"``: a closed Lissajous path in joint
    space, ``theta_j(s) = mid_j + 0.8 half_j sin(2 pi s + 2 pi j / dof)`` for ``s`` in [0, 1] over ``n`` points
    (mid and half-width of ``joint_ranges``, default the joint limits; joints with a zero-width range stay
    fixed), mapped through forward kinematics. It lies inside the ranges a joint-space data set samples, so
    it is reachable and inside the training region on the same branch.

    Open parameters are fixed here (all points lie inside the training grid and are reachable on the
    data set's branch; tests check it):

    * planar2r ``"circle"``: centre (0.005, 0.10) m, radius 0.02 m, 1001 points, counter-clockwise from angle 0,
      first point = last point.
    * planar2r ``"spiral"``: Archimedes spiral r = 0.015 m * phi / (4 pi) centred (0, 0.10) m, two turns
      (phi in [0, 4 pi]), 501 points, counter-clockwise.
    * puma560 / hp6 ``"helix"``: vertical axis through the centre ((0.5, 0, 0.5) / (0.65, 0, 0.65) m), radius
      0.125 m, pitch 0.1 m per turn, two turns from centre z - 0.1 to z + 0.1 starting at angle 0 (+x side),
      100 points.
    * puma560 ``"sine"``: along y in [-0.2, 0.2] m at x = 0.5, z = 0.5 + 0.1 sin(2 pi y / 0.2), 28 points (the
      study's "30 rad/s" has no spatial meaning; wavelength 0.2 m is ours).
    * hp6 ``"sine"``: along y in [-0.15, 0.15] m at x = 0.65, z = 0.65 + 0.1 sin(2 pi y / 0.3), 28 points
      (one wavelength of 0.3 m).

    Args:
        robot: ``"planar2r"``, ``"puma560"``, ``"hp6"``, a URDF path (``"joint_path"``) or a :class:`Robot`.
        kind: One of :func:`trajectory_kinds` of the robot.
        joint_ranges: ``"joint_path"`` only: tensor ``[dof, 2]`` of (lower, upper) joint bounds.
        n: ``"joint_path"`` only: number of points, >= 2.
        dtype: Floating-point dtype of the returned tensors.
        device: device of the returned tensors.

    Returns:
        The trajectory; ``name`` is ``kind``.

    Shape:
        - joint_ranges: ``[dof, 2]``
        - x: ``[N, task_dim]``
        - theta: ``[N, dof]``

    Raises:
        TypeError: For arguments of the wrong type.
        ValueError: For an unknown robot or kind, bad ``joint_ranges`` or ``n``, or a device that is not
            available.
    """
    dtype = check_float_dtype("trajectory", "dtype", dtype)
    device = resolve_device("trajectory", "device", device)
    if kind == JOINT_PATH:
        return _joint_path(_as_robot(robot, "trajectory"), joint_ranges, n, dtype, device)
    if not isinstance(robot, (str, os.PathLike, Robot)):
        raise TypeError(f"trajectory: robot must be a Robot, a built-in name or a URDF path, got {type(robot).__name__}")
    name = robot.name if isinstance(robot, Robot) else str(robot)
    if name not in TRAJECTORIES:
        raise ValueError(
            f"trajectory: robot must be one of {list(TRAJECTORIES)} or use kind={JOINT_PATH!r}, got {name!r}"
        )
    if kind not in TRAJECTORIES[name]:
        raise ValueError(f"trajectory: kind for {name!r} must be one of {list(TRAJECTORIES[name])}, got {kind!r}")
    robot = _as_robot(robot, "trajectory")
    f64 = torch.float64
    if kind == "circle":
        t = 2 * math.pi * torch.arange(1001, dtype=f64) / 1000
        x = torch.stack([0.005 + 0.02 * torch.cos(t), 0.10 + 0.02 * torch.sin(t)], dim=-1)
    elif kind == "spiral":
        phi = 4 * math.pi * torch.arange(501, dtype=f64) / 500
        r = 0.015 * phi / (4 * math.pi)
        x = torch.stack([r * torch.cos(phi), 0.10 + r * torch.sin(phi)], dim=-1)
    elif kind == "helix":
        cx, cy, cz = (0.5, 0.0, 0.5) if name == "puma560" else (0.65, 0.0, 0.65)
        turns = 2.0
        s = torch.arange(100, dtype=f64) / 99
        phi = 2 * math.pi * turns * s
        z = cz - 0.1 * turns / 2 + 0.1 * turns * s
        x = torch.stack([cx + 0.125 * torch.cos(phi), cy + 0.125 * torch.sin(phi), z], dim=-1)
    else:
        x0, half, wavelength = (0.5, 0.2, 0.2) if name == "puma560" else (0.65, 0.15, 0.3)
        y = -half + 2 * half * torch.arange(28, dtype=f64) / 27
        z = x0 + 0.1 * torch.sin(2 * math.pi * y / wavelength)
        x = torch.stack([torch.full_like(y, x0), y, z], dim=-1)
    theta, _ = robot.ik(x)
    return IKData(x.to(dtype=dtype, device=device), theta.to(dtype=dtype, device=device), name, kind)


def _check_joint_ranges(robot: Robot, joint_ranges, owner: str) -> torch.Tensor:
    """``joint_ranges`` (default: the joint limits) as a float64 CPU tensor ``[dof, 2]``, checked."""
    if joint_ranges is None:
        return robot.joint_limits.to(dtype=torch.float64, device="cpu")
    if isinstance(joint_ranges, (str, bytes)):
        raise TypeError(f"{owner}: joint_ranges must be a tensor [{robot.dof}, 2] of numbers, got a string")
    try:
        ranges = torch.as_tensor(joint_ranges)
    except (TypeError, ValueError, RuntimeError) as err:
        raise TypeError(f"{owner}: joint_ranges must be a tensor [{robot.dof}, 2] of numbers: {err}") from None
    if ranges.dtype == torch.bool or ranges.is_complex():
        raise TypeError(f"{owner}: joint_ranges must hold real numbers, got {ranges.dtype}")
    ranges = ranges.to(dtype=torch.float64, device="cpu")
    if tuple(ranges.shape) != (robot.dof, 2):
        raise ValueError(f"{owner}: joint_ranges must have shape [{robot.dof}, 2], got {tuple(ranges.shape)}")
    if not torch.isfinite(ranges).all() or (ranges[:, 1] < ranges[:, 0]).any():
        raise ValueError(f"{owner}: joint_ranges must be finite with lower <= upper, got {ranges.tolist()}")
    return ranges


def _joint_path(robot: Robot, joint_ranges, n: int, dtype, device) -> IKData:
    n = check_int("trajectory", "n", n, minimum=2)
    ranges = _check_joint_ranges(robot, joint_ranges, "trajectory")
    mid, half = ranges.mean(dim=-1), (ranges[:, 1] - ranges[:, 0]) / 2
    s = torch.arange(n, dtype=torch.float64)[:, None] / (n - 1)
    phase = 2 * math.pi * torch.arange(robot.dof, dtype=torch.float64) / robot.dof
    theta = mid + 0.8 * half * torch.sin(2 * math.pi * s + phase)
    return IKData(robot.fk(theta).to(dtype=dtype, device=device), theta.to(dtype=dtype, device=device),
                  robot.name, JOINT_PATH)


def _fraction_count(n: int, fraction: float) -> int:
    # floor(fraction * n) without the float surprise of e.g. 0.2 * 1015 = 202.99999999999997
    return math.floor(round(fraction * n, 9))


def _run_seed(seed: int, run: int) -> int:
    # A fixed injective-enough mix of (seed, run) so each run's re-split is reproducible and distinct.
    return (seed * 1_000_003 + 7919 * (run + 1)) % (2**63 - 1)


def split(
    data: IKData,
    *,
    seed: int,
    run: int | None = None,
    test_fraction: float = 0.2,
    val_fraction: float = 0.2,
) -> tuple[IKData, IKData, IKData]:
    """Train / validation / test split of the study's protocol (60 / 20 / 20).

    The test set (⌊test_fraction N⌋ samples) depends on ``seed`` only and stays fixed across runs. Validation
    has ⌊val_fraction N⌋ samples, training the rest (planar: 1210 / 403 / 403; PUMA: 640 / 213 / 213).
    With ``run=None`` the remaining pool is split in the order of the same permutation; with ``run=r`` the
    pool (train + validation) is reshuffled by a generator seeded from ``(seed, r)`` and re-split, as in the
    study's repeated runs. Everything is a deterministic function of ``(seed, run)``.

    Args:
        data: The data set.
        seed: Seed of the ``torch.Generator``, an int in [-2**63, 2**64 - 1].
        run: Run index (int >= 0) for the per-run re-split of the pool, or ``None``.
        test_fraction: Fraction of samples in the test set, in [0, 1).
        val_fraction: Fraction of samples in the validation set, in [0, 1).

    Returns:
        ``(train, val, test)`` with ``name`` set to ``"train"``, ``"val"``, ``"test"`` (``task`` kept).

    Raises:
        TypeError: If ``data`` is not an :class:`IKData`, or ``seed``, ``run`` or a fraction has the wrong type.
        ValueError: If the seed is out of range, ``run`` is negative, or the fractions are not in [0, 1) or
            leave no training sample.
    """
    if not isinstance(data, IKData):
        raise TypeError(f"split: data must be an IKData, got {type(data).__name__}")
    seed = _required_seed("split", seed)
    if run is not None:
        run = check_int("split", "run", run, minimum=0)
    test_fraction = check_number("split", "test_fraction", test_fraction, positive=False, below=1)
    val_fraction = check_number("split", "val_fraction", val_fraction, positive=False, below=1)
    n = len(data)
    n_test, n_val = _fraction_count(n, test_fraction), _fraction_count(n, val_fraction)
    if n_test + n_val >= n:
        raise ValueError(
            f"split: need 0 <= fractions < 1 and at least one training sample, got test_fraction={test_fraction}, "
            f"val_fraction={val_fraction} for N={n}"
        )
    perm = torch.randperm(n, generator=torch.Generator().manual_seed(seed))
    test_idx, pool = perm[:n_test], perm[n_test:]
    if run is not None:
        pool = pool[torch.randperm(len(pool), generator=torch.Generator().manual_seed(_run_seed(seed, run)))]
    device = data.x.device
    val_idx, train_idx = pool[:n_val].to(device), pool[n_val:].to(device)
    test_idx = test_idx.to(device)
    parts = []
    for idx, part in ((train_idx, "train"), (val_idx, "val"), (test_idx, "test")):
        parts.append(IKData(data.x[idx], data.theta[idx], data.robot, part, data.task))
    return parts[0], parts[1], parts[2]


def plot_datasets(out_dir: str | Path, *, robots: tuple[str, ...] = BUILTIN_ROBOTS) -> list[Path]:
    """Draw each built-in data set with its trajectories in the task space into PNG files.

    Like the study's Figures 19-21: a 2-D scatter for the planar arm, 3-D scatters for the 6R arms, the
    trajectories overlaid as lines. Uses matplotlib's Agg backend, imported here only.

    Args:
        out_dir: Output folder (created if missing).
        robots: Built-in robot names to draw.

    Returns:
        The paths of the written files, ``<out_dir>/dataset_<robot>.png``.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    colours = ("tab:red", "tab:green")
    for name in robots:
        data = make_dataset(name)
        fig = plt.figure(figsize=(6.4, 5.6))
        if data.task_dim == 2:
            ax = fig.add_subplot()
            ax.scatter(data.x[:, 0] * 100, data.x[:, 1] * 100, s=3, c="tab:blue", label=f"data set ({len(data)})")
            for colour, kind in zip(colours, TRAJECTORIES[name]):
                traj = trajectory(name, kind)
                ax.plot(traj.x[:, 0] * 100, traj.x[:, 1] * 100, c=colour, lw=1.5, label=f"{kind} ({len(traj)})")
            ax.set_xlabel("x (cm)")
            ax.set_ylabel("y (cm)")
            ax.set_aspect("equal")
        else:
            ax = fig.add_subplot(projection="3d")
            ax.scatter(*data.x.T.numpy(), s=4, c="tab:blue", alpha=0.5, label=f"data set ({len(data)})")
            for colour, kind in zip(colours, TRAJECTORIES[name]):
                traj = trajectory(name, kind)
                ax.plot(*traj.x.T.numpy(), c=colour, lw=2, marker=".", ms=4, label=f"{kind} ({len(traj)})")
            ax.set_xlabel("x (m)")
            ax.set_ylabel("y (m)")
            ax.set_zlabel("z (m)")
        ax.set_title(f"{name}: data set and trajectories")
        ax.legend(loc="upper left", fontsize=8)
        path = out / f"dataset_{name}.png"
        atomic_write(path, lambda f, fig=fig: fig.savefig(f, format="png", dpi=120, bbox_inches="tight"))
        plt.close(fig)
        paths.append(path)
    return paths
