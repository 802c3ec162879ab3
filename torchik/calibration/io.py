"""Measurement files for :func:`torchik.calibration.calibrate` and ``torchik calibrate``.

Two formats, one sample (joint readings and the measured end-link pose in the base frame) per row; SI units
(metres, radians):

- **CSV**, a header row then one row per sample: one column per joint, named as the URDF's joints, then
  ``x, y, z`` (the position) and optionally ``qw, qx, qy, qz`` (the orientation as a unit quaternion). Without
  the quaternion the calibration uses positions only. Other columns are refused, as are missing joints.
- **NPZ** (``numpy.savez``): ``theta [N, dof]`` and either ``poses [N, 4, 4]`` or ``positions [N, 3]``; an optional
  ``joint_names [dof]`` array is checked against the robot's.
"""

from __future__ import annotations

import csv
import io
import os
from pathlib import Path

import numpy as np
import torch
from torch import Tensor

from torchik._io import atomic_write, write_text
from torchik.robots import Robot

__all__ = ["read_measurements", "write_measurements"]

_POSE_COLUMNS = ("x", "y", "z")
_QUAT_COLUMNS = ("qw", "qx", "qy", "qz")


def _quat_to_matrix(q: np.ndarray) -> np.ndarray:
    w, x, y, z = q.T
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
        np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
        np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1),
    ], -2)


def _matrix_to_quat(rot: np.ndarray) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    xyzw = Rotation.from_matrix(rot).as_quat()
    return np.concatenate([xyzw[:, 3:], xyzw[:, :3]], 1)


def read_measurements(path: str | os.PathLike, robot: Robot) -> tuple[Tensor, Tensor]:
    """Read ``(theta [N, dof], poses [N, 4, 4] or positions [N, 3])`` (float64) from a CSV or NPZ file.

    Raises:
        ValueError: For a missing file, another extension, missing or unknown columns, non-numbers, a quaternion
            that is not unit length (1e-6), or joint names that are not the robot's.
    """
    where = os.fspath(path)
    p = Path(where)
    if not p.is_file():
        raise ValueError(f"read_measurements: no such file {where!r}")
    suffix = p.suffix.lower()
    if suffix == ".npz":
        return _read_npz(p, robot)
    if suffix == ".csv":
        return _read_csv(p, robot)
    raise ValueError(f"read_measurements: {where!r} must be a .csv or .npz file (see torchik.calibration.io)")


def _read_npz(p: Path, robot: Robot) -> tuple[Tensor, Tensor]:
    where = str(p)
    try:
        data = np.load(p, allow_pickle=False)
    except Exception as err:
        raise ValueError(f"read_measurements: cannot read {where!r} as NPZ: {err}") from None
    with data:
        keys = set(data.files)
        if "theta" not in keys or not ({"poses", "positions"} & keys):
            raise ValueError(
                f"read_measurements: {where!r} must hold 'theta' and 'poses' (or 'positions'); it holds {sorted(keys)}"
            )
        if "joint_names" in keys:
            names = [str(n) for n in data["joint_names"]]
            if names != list(robot.joint_names):
                raise ValueError(
                    f"read_measurements: {where!r} has joints {names}; the robot's are {list(robot.joint_names)}"
                )
        theta = torch.from_numpy(np.asarray(data["theta"], dtype=np.float64))
        key = "poses" if "poses" in keys else "positions"
        target = torch.from_numpy(np.asarray(data[key], dtype=np.float64))
    return theta, target


def _read_csv(p: Path, robot: Robot) -> tuple[Tensor, Tensor]:
    where = str(p)
    with open(p, newline="") as fh:
        rows = list(csv.reader(fh))
    if not rows:
        raise ValueError(f"read_measurements: {where!r} is empty; expected a header row and one row per sample")
    header = [h.strip() for h in rows[0]]
    missing = [n for n in (*robot.joint_names, *_POSE_COLUMNS) if n not in header]
    if missing:
        raise ValueError(
            f"read_measurements: {where!r} lacks columns {missing}; expected one per joint "
            f"{list(robot.joint_names)}, then x, y, z and optionally qw, qx, qy, qz"
        )
    has_quat = any(q in header for q in _QUAT_COLUMNS)
    if has_quat and not all(q in header for q in _QUAT_COLUMNS):
        raise ValueError(f"read_measurements: {where!r} has only some of qw, qx, qy, qz; give all four or none")
    known = {*robot.joint_names, *_POSE_COLUMNS, *(_QUAT_COLUMNS if has_quat else ())}
    unknown = [h for h in header if h not in known]
    if unknown:
        raise ValueError(f"read_measurements: {where!r} has unknown columns {unknown} (joints: {list(robot.joint_names)})")
    try:
        values = np.array([[float(v) for v in row] for row in rows[1:] if row], dtype=np.float64)
    except ValueError as err:
        raise ValueError(f"read_measurements: {where!r} holds a value that is not a number: {err}") from None
    if values.ndim != 2 or values.shape[0] == 0 or values.shape[1] != len(header):
        raise ValueError(f"read_measurements: {where!r} needs one value per column in every row")
    col = {h: i for i, h in enumerate(header)}
    theta = values[:, [col[n] for n in robot.joint_names]]
    xyz = values[:, [col[c] for c in _POSE_COLUMNS]]
    if not has_quat:
        return torch.from_numpy(theta), torch.from_numpy(xyz)
    quat = values[:, [col[c] for c in _QUAT_COLUMNS]]
    norm = np.linalg.norm(quat, axis=1)
    bad = np.abs(norm - 1.0) > 1e-6
    if bad.any():
        raise ValueError(
            f"read_measurements: {where!r}: {int(bad.sum())} quaternions are not unit length within 1e-6 "
            f"(row {int(np.argmax(bad)) + 2} has norm {norm[np.argmax(bad)]:.8g})"
        )
    poses = np.tile(np.eye(4), (len(theta), 1, 1))
    poses[:, :3, :3] = _quat_to_matrix(quat / norm[:, None])
    poses[:, :3, 3] = xyz
    return torch.from_numpy(theta), torch.from_numpy(poses)


def write_measurements(path: str | os.PathLike, robot: Robot, theta: Tensor, poses: Tensor) -> Path:
    """Write measurements in the format :func:`read_measurements` reads (by the extension, ``.csv`` or ``.npz``),
    atomically (a temporary file beside ``path``, then renamed over it).

    Raises:
        ValueError: If ``path`` ends in neither ``.csv`` nor ``.npz``, or the file cannot be written.
    """
    owner = "write_measurements"
    p = Path(os.fspath(path))
    theta_np = theta.detach().cpu().double().numpy()
    target = poses.detach().cpu().double().numpy()
    if p.suffix.lower() == ".npz":
        key = "poses" if target.ndim == 3 else "positions"
        arrays = {"theta": theta_np, key: target, "joint_names": np.array(robot.joint_names)}
        return atomic_write(p, lambda f: np.savez(f, **arrays), owner=owner)
    if p.suffix.lower() != ".csv":
        raise ValueError(f"write_measurements: {str(p)!r} must end in .csv or .npz")
    header = [*robot.joint_names, *_POSE_COLUMNS]
    if target.ndim == 3:
        header += list(_QUAT_COLUMNS)
        cols = np.concatenate([theta_np, target[:, :3, 3], _matrix_to_quat(target[:, :3, :3])], 1)
    else:
        cols = np.concatenate([theta_np, target], 1)
    text = io.StringIO(newline="")
    w = csv.writer(text)
    w.writerow(header)
    w.writerows([[repr(float(v)) for v in row] for row in cols])
    return write_text(p, text.getvalue(), owner=owner)
