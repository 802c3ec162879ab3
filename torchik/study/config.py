"""The settings of one study run (:class:`StudyConfig`) and the study's seed derivation (:func:`derive_seed`),
below every module that uses them."""

from __future__ import annotations

import hashlib
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from torchik.study.grids import FitPoint
from torchik.study.options import MAX_SEED
from torchik.study.registry import MODEL_NAMES

__all__ = ["StudyConfig", "derive_seed", "MAX_SEED"]

@dataclass(frozen=True)
class StudyConfig:
    """Settings of one study run (see :mod:`torchik.cli.study` for the command line).

    ``robot`` is a built-in name or a URDF path. A robot without the study's grid data set (any URDF, or a
    built-in with another ``end_link``) gets ``samples`` joint vectors drawn uniformly in ``joint_ranges``
    (``[dof, 2]`` radians, default its joint limits) and the ``joint_path`` trajectory inside those ranges.

    Attributes:
        robot: A built-in robot name or the path of a URDF file.
        samples: Joint-uniform samples of a robot without the study's grid data set.
        joint_ranges: ``(lo, hi)`` per joint in radians for those samples, ``None`` for the URDF limits.
        end_link: The end-effector link of a URDF (``None``: the chain's leaf).
        models: The models to run, names of :data:`torchik.study.registry.REGISTRY`.
        runs: Runs (re-splits) per grid point.
        quick: Small grids and short SOM training, for smoke runs.
        seed: The study seed; every (model, fit point, run) seed derives from it.
        out: The output directory; the robot's outputs go to a folder under it.
        input_noise: Standard deviations (metres) of the noise added to the training inputs, one refit each.
        progress: Show a progress bar.
        status: Print one status line on stderr at each stage that runs after the progress bar (selection and
            test, the tuned grids, each baseline, the figures), so that a long stage is never silent.
        jobs: Worker processes of the local backend (1: everything in this process).
        backend: Where the cells are fitted: ``"local"`` (this machine, ``jobs`` processes) or ``"ray"`` (one
            Ray task per cell; :mod:`torchik.study.backends`). Every fit runs torch single-threaded on both.
        address: The Ray cluster's address (``"HEAD:6379"``); ``None`` starts a Ray instance on this machine
            with every socket on 127.0.0.1. Ray backend only.
        tensorboard: Write TensorBoard event files.
        figures: Write the PNG figures.
        baselines: Also fit the baselines of :data:`torchik.study.registry.BASELINES` (GP, MLP) once, on run 0's
            split, and report them beside the study's models (``torchik study`` does unless ``--no-baselines``).
        tuned: Also run the tuned variants of ``models`` (:data:`torchik.study.registry.TUNED`) through the same
            protocol on their extended grids and report them beside the study's models (``torchik study`` does
            unless ``--no-tuned``). The study's own columns and numbers do not change.
        metric_variants: Also fit the local models with a per-dimension input metric (ARD weights) that
            ``scripts/bench_local_vs_mlp.py`` selected on validation data (:mod:`torchik.study.metric_variants`)
            once, on run 0's split, and report them beside the tuned variants (``torchik study`` does unless
            ``--no-ard``). Only the study's own data sets of the robots the selection names get them.
        metric_selection: The selection file (``None``: the shipped ``torchik/study/tuned_ard.yaml``, the same file
            as ``configs/tuned_ard.yaml``).
        grid_override: Replaces the grid of the named models (tests use tiny grids).
        overwrite: Replace the results of other settings in the robot's folder instead of refusing to.
        on_cell: Called after every finished fit point as ``on_cell(model, key, cached)``; tests raise in it to
            simulate an interruption.
    """

    robot: str
    samples: int = 2000
    joint_ranges: tuple[tuple[float, float], ...] | None = None
    end_link: str | None = None
    models: tuple[str, ...] = MODEL_NAMES
    runs: int = 10
    quick: bool = False
    seed: int = 0
    out: Path = Path("results")
    input_noise: tuple[float, ...] = ()
    progress: bool = True
    status: bool = False
    jobs: int = 1
    backend: str = "local"
    address: str | None = None
    tensorboard: bool = True
    figures: bool = True
    baselines: bool = False
    tuned: bool = False
    metric_variants: bool = False
    metric_selection: Path | None = None
    grid_override: dict[str, list[FitPoint]] = field(default_factory=dict)
    overwrite: bool = False
    on_cell: Callable[[str, str, bool], None] | None = None


def derive_seed(seed: int, *parts: object) -> int:
    """A deterministic 31-bit seed from the study seed and the parts naming a cell.

    The parts are joined with the seed as text (``"seed|part|part..."``) and hashed with BLAKE2b (8 bytes,
    little-endian), reduced modulo 2³¹ − 1; a cell's seed is ``derive_seed(seed, seed_family, key, run)``.

    Args:
        seed: The study seed.
        *parts: What names the cell, e.g. ``("KMEANS", "Q025", 3)`` or ``("noise", 0.001, 0)``.

    Returns:
        A seed in ``[0, 2**31 - 2]``.
    """
    text = "|".join([str(seed), *map(str, parts)])
    return int.from_bytes(hashlib.blake2b(text.encode(), digest_size=8).digest(), "little") % (2**31 - 1)
