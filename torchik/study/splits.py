"""The study's data: its data set (the reference grid of a built-in robot, or joint-uniform samples of any
other), the per-run re-splits of the train+validation pool around one fixed test set
(:class:`~torchik.study.records.Splits`), the noisy copies of the training inputs used by ``input_noise``
(:func:`noisy_training_inputs`) and the desired trajectories the selected models are tested on. Pure torch,
through :mod:`torchik.data`.
"""

from __future__ import annotations

import hashlib
from dataclasses import replace

import torch
from torch import Tensor

from torchik import data as tdata
from torchik.study.config import StudyConfig, derive_seed
from torchik.study.records import Splits

__all__ = ["Splits", "has_study_grid", "config_joint_ranges", "make_dataset", "data_set_info", "joint_structure",
           "make_splits", "multi_valued_note", "noisy_training_inputs", "trajectories"]


def has_study_grid(robot) -> bool:
    """Whether ``robot`` is a built-in with the study's grid data set and trajectories."""
    return robot.name in tdata.TRAJECTORIES and robot.has_ik


def config_joint_ranges(cfg: StudyConfig) -> Tensor | None:
    """The configured joint ranges as a float64 tensor, ``None`` for the URDF limits.

    Shape:
        - output: ``[dof, 2]`` (lower, upper)
    """
    return None if cfg.joint_ranges is None else torch.tensor(cfg.joint_ranges, dtype=torch.float64)


def make_dataset(robot, cfg: StudyConfig) -> tuple[tdata.IKData, str]:
    """The study's data set of ``robot`` and its fingerprint (``""`` for the study's fixed grids)."""
    if has_study_grid(robot):
        return tdata.make_dataset(robot), ""
    dataset = tdata.make_dataset(robot, sampling="joint", n=cfg.samples, seed=cfg.seed,
                                 joint_ranges=config_joint_ranges(cfg))
    digest = hashlib.blake2b(digest_size=8)
    for t in (dataset.x, dataset.theta):
        digest.update(t.contiguous().numpy().tobytes())
    return dataset, digest.hexdigest()


def multi_valued_note(robot, cfg: StudyConfig) -> str | None:
    """The warning of a position-only study over a URDF's full joint limits, ``None`` where it does not apply.

    Over its full limits an arm reaches most positions with several joint vectors (elbow up and down, wrist
    flips, and a continuum of them for more joints than task dimensions): the inverse map the study learns
    is multi-valued, a local model averages the branches and its joint errors say little.
    """
    if has_study_grid(robot) or cfg.joint_ranges is not None:
        return None
    return (f"the position-only inverse of {robot.name} over its full URDF joint limits is multi-valued (several "
            "joint vectors reach the same position), so each model averages IK branches and its joint errors are "
            "large; pass --joint-ranges to restrict the study to one branch, or use `torchik ik fit` for full-pose "
            "IK with every branch")


def data_set_info(robot, cfg: StudyConfig, trajs: dict) -> dict:
    """How the data set was made, for ``results.json``."""
    if has_study_grid(robot):
        return {"sampling": "grid", "trajectories": list(trajs)}
    ranges = config_joint_ranges(cfg)
    return {"sampling": "joint", "samples": cfg.samples,
            "joint_ranges": (robot.joint_limits if ranges is None else ranges).tolist(),
            "ranges_from": "urdf" if ranges is None else "user", "trajectories": list(trajs),
            "urdf": str(robot.urdf_path), "end_link": robot.end_link}


def make_splits(dataset, runs: int, seed: int, fingerprint: str = "") -> Splits:
    """``runs`` re-splits of ``dataset`` (:func:`torchik.data.split` with ``run=r``) around one test set."""
    per_run = [tdata.split(dataset, seed=seed, run=r) for r in range(runs)]
    train, val, test = per_run[0]
    return Splits(
        train_x=[t.x for t, _, _ in per_run],
        train_theta=[t.theta for t, _, _ in per_run],
        val_x=[v.x for _, v, _ in per_run],
        val_theta=[v.theta for _, v, _ in per_run],
        test_x=test.x,
        test_theta=test.theta,
        n_samples=int(dataset.x.shape[0]),
        sizes={"train": int(train.x.shape[0]), "val": int(val.x.shape[0]), "test": int(test.x.shape[0])},
        fingerprint=fingerprint,
    )


def noisy_training_inputs(splits: Splits, sigma: float, seed: int) -> Splits:
    """The splits with Gaussian noise of std ``sigma`` (metres) added to every run's training inputs.

    Only the training positions x change: the training targets θ, the validation sets (used to apply a
    variant such as LWR's cutoff) and the test set stay clean, so the test MS measures how noise in the
    *training* data degrades the learned map. The noise of run r is drawn from a generator seeded by
    ``(seed, sigma, r)``, the same for every model.

    Args:
        splits: The clean splits.
        sigma: Standard deviation of the noise, in metres (> 0).
        seed: The study seed.

    Returns:
        A new splits record; the untouched tensors are shared with ``splits``.
    """
    noisy = []
    for r, x in enumerate(splits.train_x):
        g = torch.Generator().manual_seed(derive_seed(seed, "noise", sigma, r))
        noisy.append(x + sigma * torch.randn(x.shape, generator=g, dtype=x.dtype).to(x.device))
    return replace(splits, train_x=noisy, sizes=dict(splits.sizes))


def trajectories(robot, joint_ranges: Tensor | None = None) -> dict[str, tuple[Tensor, Tensor]]:
    """``kind -> (x_desired, theta_desired)``: the study's two trajectories of a built-in robot, the
    ``joint_path`` inside ``joint_ranges`` of any other.

    Shape:
        - joint_ranges: ``[dof, 2]``
        - x_desired: ``[T, m]``
        - theta_desired: ``[T, n]``
    """
    if not has_study_grid(robot):
        traj = tdata.trajectory(robot, tdata.JOINT_PATH, joint_ranges=joint_ranges)
        return {tdata.JOINT_PATH: (traj.x, traj.theta)}
    out = {}
    for kind in tdata.TRAJECTORIES[robot.name]:
        traj = tdata.trajectory(robot, kind)
        out[kind] = (traj.x, traj.theta)
    return out


def joint_structure(theta: Tensor, *, tol: float = 1e-9, tracking: float = 0.999) -> dict:
    """Joints that carry no information of their own over a data set.

    Args:
        theta: Joint angles of the whole data set. Shape ``[N, n]``.
        tol: A joint whose range is at most ``tol`` rad is constant.
        tracking: A joint whose correlation with an earlier, non-constant joint reaches ``tracking`` in absolute
            value tracks it.

    Returns:
        ``constant_joints`` (1-based), ``tracking_joints`` (``[joint, tracked joint, correlation]``) and
        ``distinct_joints``, the number of joints left.
    """
    span = theta.amax(0) - theta.amin(0)
    varying = [k for k in range(theta.shape[1]) if float(span[k]) > tol]
    constant = [k + 1 for k in range(theta.shape[1]) if k not in varying]
    tracks = []
    if len(varying) > 1:
        corr = torch.corrcoef(theta[:, varying].t().double())
        for b in range(1, len(varying)):
            for a in range(b):
                if abs(float(corr[a, b])) >= tracking:
                    tracks.append([varying[b] + 1, varying[a] + 1, float(corr[a, b])])
                    break
    return {"constant_joints": constant, "tracking_joints": tracks,
            "distinct_joints": theta.shape[1] - len(constant) - len(tracks)}
