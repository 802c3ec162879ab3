"""Measurement files for :func:`torchik.calibration.calibrate` and ``torchik calibrate``.

Two formats, one sample (joint readings and the measured end-link pose in the base frame) per row; SI units
(metres, radians):

- **CSV** (UTF-8, with or without the byte-order mark an Excel export starts with), a header row then one row per
  sample: one column per joint, named as the URDF's joints, then ``x, y, z`` (the position) and optionally
  ``qw, qx, qy, qz`` (the orientation as a unit quaternion). Without the quaternion the calibration uses positions
  only. Other columns are refused, as are missing joints and a column named twice. Blank lines are skipped. The file
  is read in blocks of rows straight into the result, so reading takes little more memory than the numbers.
- **NPZ** (``numpy.savez``): ``theta [N, dof]`` and either ``poses [N, 4, 4]`` or ``positions [N, 3]``; an optional
  ``joint_names [dof]`` array is checked against the robot's. Arrays are read with ``allow_pickle=False``: object
  arrays (a pickle, which can run code) are refused.
"""

from __future__ import annotations

import csv
import io
import itertools
import os
import zipfile
from pathlib import Path

import numpy as np
import torch
from torch import Tensor

from torchik._io import atomic_write, check_output_path, write_text
from torchik.robots import Robot

__all__ = ["read_measurements", "write_measurements"]

_POSE_COLUMNS = ("x", "y", "z")
_QUAT_COLUMNS = ("qw", "qx", "qy", "qz")
_BLOCK = 65536
"""Rows parsed at a time by the CSV reader."""


def _quat_to_matrix(q: np.ndarray, out: np.ndarray) -> None:
    """Write the rotation matrices of unit quaternions ``q [N, 4]`` (w, x, y, z) into ``out [N, 3, 3]``."""
    w, x, y, z = q.T
    out[:, 0, 0] = 1 - 2 * (y * y + z * z)
    out[:, 0, 1] = 2 * (x * y - z * w)
    out[:, 0, 2] = 2 * (x * z + y * w)
    out[:, 1, 0] = 2 * (x * y + z * w)
    out[:, 1, 1] = 1 - 2 * (x * x + z * z)
    out[:, 1, 2] = 2 * (y * z - x * w)
    out[:, 2, 0] = 2 * (x * z - y * w)
    out[:, 2, 1] = 2 * (y * z + x * w)
    out[:, 2, 2] = 1 - 2 * (x * x + y * y)


def _matrix_to_quat(rot: np.ndarray) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    xyzw = Rotation.from_matrix(rot).as_quat()
    return np.concatenate([xyzw[:, 3:], xyzw[:, :3]], 1)


def read_measurements(path: str | os.PathLike, robot: Robot) -> tuple[Tensor, Tensor]:
    """Read ``(theta [N, dof], poses [N, 4, 4] or positions [N, 3])`` (float64) from a CSV or NPZ file.

    Raises:
        ValueError: For a missing file, another extension, missing, unknown or repeated columns, a row with too many
            or too few values or a value that is not a number (the message names its row, file line and column), a
            quaternion that is not unit length (1e-6), an NPZ array that is not numeric (object arrays included), or
            joint names that are not the robot's.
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


def _npz_array(data, key: str, where: str, kinds: str) -> np.ndarray:
    """``data[key]``, read without pickles, of a dtype kind in ``kinds``."""
    try:
        value = data[key]
    except ValueError as err:
        if "allow_pickle" not in str(err):
            raise ValueError(f"read_measurements: cannot read array {key!r} of {where!r}: {err}") from None
        raise ValueError(
            f"read_measurements: array {key!r} of {where!r} holds Python objects (dtype=object), which an NPZ file "
            "stores as a pickle; torchik reads NPZ files with allow_pickle=False because loading a pickle can run "
            f"code. Save plain arrays instead, e.g. np.savez(path, theta=np.asarray(theta, dtype=float), ...)"
        ) from None
    except (OSError, EOFError, zipfile.BadZipFile) as err:
        raise ValueError(f"read_measurements: cannot read array {key!r} of {where!r}: {err}") from None
    if value.dtype.kind not in kinds:
        expected = "strings" if kinds == "U" else "numbers"
        raise ValueError(f"read_measurements: array {key!r} of {where!r} has dtype {value.dtype}; expected {expected}")
    return value


def _read_npz(p: Path, robot: Robot) -> tuple[Tensor, Tensor]:
    where = str(p)
    try:
        data = np.load(p, allow_pickle=False)
    except Exception as err:
        raise ValueError(f"read_measurements: cannot read {where!r} as NPZ: {err}") from None
    if not isinstance(data, np.lib.npyio.NpzFile):
        raise ValueError(f"read_measurements: {where!r} is a single .npy array, not an NPZ archive (numpy.savez)")
    with data:
        keys = set(data.files)
        if "theta" not in keys or not ({"poses", "positions"} & keys):
            raise ValueError(
                f"read_measurements: {where!r} must hold 'theta' and 'poses' (or 'positions'); it holds {sorted(keys)}"
            )
        if "joint_names" in keys:
            names = [str(n) for n in _npz_array(data, "joint_names", where, "U").reshape(-1)]
            if names != list(robot.joint_names):
                raise ValueError(
                    f"read_measurements: {where!r} has joints {names}; the robot's are {list(robot.joint_names)}"
                )
        theta = torch.from_numpy(np.asarray(_npz_array(data, "theta", where, "fiu"), dtype=np.float64))
        key = "poses" if "poses" in keys else "positions"
        target = torch.from_numpy(np.asarray(_npz_array(data, key, where, "fiu"), dtype=np.float64))
    return theta, target


def _header(fh, where: str, robot: Robot) -> tuple[list[str], bool]:
    first = fh.readline()
    if not first.strip():
        raise ValueError(f"read_measurements: {where!r} is empty; expected a header row and one row per sample")
    header = [h.strip() for h in next(csv.reader([first]))]
    repeated = sorted({h for h in header if header.count(h) > 1})
    if repeated:
        raise ValueError(f"read_measurements: {where!r} names columns {repeated} more than once; name each once")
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
    return header, has_quat


def _where_bad(rows: list[tuple[int, int, str]], header: list[str], where: str) -> ValueError:
    """The error naming the first row of a block that is not one number per column (``rows``: data row, file line,
    text)."""
    for row, line, text in rows:
        values = next(csv.reader([text]))
        if len(values) != len(header):
            return ValueError(
                f"read_measurements: {where!r} row {row} (line {line}) has {len(values)} values; the header has "
                f"{len(header)} columns {header}"
            )
        for name, value in zip(header, values):
            try:
                float(value)
            except ValueError:
                return ValueError(
                    f"read_measurements: {where!r} row {row} (line {line}), column {name!r}: {value.strip()!r} is "
                    "not a number"
                )
    return ValueError(f"read_measurements: {where!r} holds a value that is not a number in rows "
                      f"{rows[0][0]}-{rows[-1][0]} (lines {rows[0][1]}-{rows[-1][1]})")


def _count_lines(p: Path) -> int:
    count, last = 0, b"\n"
    with open(p, "rb") as fh:
        while block := fh.read(1 << 22):
            count += block.count(b"\n")
            last = block[-1:]
    return count + (last != b"\n")


def _read_csv(p: Path, robot: Robot) -> tuple[Tensor, Tensor]:
    where = str(p)
    capacity = _count_lines(p)
    try:
        with open(p, encoding="utf-8-sig") as fh:
            header, has_quat = _header(fh, where, robot)
            col = {h: i for i, h in enumerate(header)}
            joints = [col[n] for n in robot.joint_names]
            xyz_cols = [col[c] for c in _POSE_COLUMNS]
            quat_cols = [col[c] for c in _QUAT_COLUMNS] if has_quat else []
            theta = np.empty((capacity, robot.dof))
            target = np.empty((capacity, 4, 4)) if has_quat else np.empty((capacity, 3))
            n, line = 0, 1
            while True:
                texts = list(itertools.islice(fh, _BLOCK))
                if not texts:
                    break
                rows = []
                for text in texts:
                    line += 1
                    if text.strip():
                        rows.append((n + len(rows) + 1, line, text))
                try:
                    block = np.loadtxt([r[2] for r in rows], delimiter=",", comments=None, quotechar='"', ndmin=2)
                except ValueError:
                    raise _where_bad(rows, header, where) from None
                if block.shape[1] != len(header):
                    raise _where_bad(rows, header, where)
                end = n + len(rows)
                theta[n:end] = block[:, joints]
                if has_quat:
                    _fill_poses(block[:, xyz_cols], block[:, quat_cols], target[n:end], rows, where)
                else:
                    target[n:end] = block[:, xyz_cols]
                n = end
    except UnicodeDecodeError as err:
        raise ValueError(f"read_measurements: {where!r} is not UTF-8 text: {err}") from None
    if n == 0:
        raise ValueError(f"read_measurements: {where!r} has a header but no samples; expected one row per sample")
    return torch.from_numpy(theta[:n]), torch.from_numpy(target[:n])


def _fill_poses(xyz: np.ndarray, quat: np.ndarray, out: np.ndarray, rows: list, where: str) -> None:
    norm = np.linalg.norm(quat, axis=1)
    bad = np.abs(norm - 1.0) > 1e-6
    if bad.any():
        i = int(np.argmax(bad))
        raise ValueError(
            f"read_measurements: {where!r}: {int(bad.sum())} quaternions in rows {rows[0][0]}-{rows[-1][0]} are not "
            f"unit length within 1e-6 (row {rows[i][0]}, line {rows[i][1]}, has norm {norm[i]:.8g})"
        )
    out[:] = 0.0
    _quat_to_matrix(quat / norm[:, None], out[:, :3, :3])
    out[:, :3, 3] = xyz
    out[:, 3, 3] = 1.0


def write_measurements(path: str | os.PathLike, robot: Robot, theta: Tensor, poses: Tensor, *,
                       overwrite: bool = False) -> Path:
    """Write measurements in the format :func:`read_measurements` reads (by the extension, ``.csv`` or ``.npz``),
    atomically (a temporary file beside ``path``, then renamed over it).

    Args:
        path: The file to write.
        robot: The robot measured (its joint names head the columns).
        theta: Joint readings ``[N, dof]``.
        poses: Measured poses ``[N, 4, 4]`` or positions ``[N, 3]``.
        overwrite: Whether an existing file may be replaced.

    Raises:
        ValueError: If ``path`` ends in neither ``.csv`` nor ``.npz``, exists and ``overwrite`` is False, or the file
            cannot be written.
    """
    owner = "write_measurements"
    p = Path(os.fspath(path))
    if p.suffix.lower() not in (".csv", ".npz"):
        raise ValueError(f"write_measurements: {str(p)!r} must end in .csv or .npz")
    check_output_path(p, overwrite, owner)
    theta_np = theta.detach().cpu().double().numpy()
    target = poses.detach().cpu().double().numpy()
    if p.suffix.lower() == ".npz":
        key = "poses" if target.ndim == 3 else "positions"
        arrays = {"theta": theta_np, key: target, "joint_names": np.array(robot.joint_names)}
        return atomic_write(p, lambda f: np.savez(f, **arrays), owner=owner)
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
