"""The records that cross the study's module borders, as frozen dataclasses: the per-run splits
(:class:`Splits`), one fitted grid point (:class:`CellResult`), one model's selection (:class:`Selection`),
its test (:class:`ModelTest`), what a run fitted and read back (:class:`StudyStats`) and the whole study
(:class:`StudyResult`, the one argument of :func:`torchik.study.report.write_outputs`).

This module sits at the bottom of :mod:`torchik.study`: it imports nothing of the study but the grids'
:class:`~torchik.study.grids.FitPoint`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from torch import Tensor

from torchik.study.grids import FitPoint

__all__ = ["Splits", "CellResult", "Selection", "ModelTest", "StudyStats", "StudyResult"]


@dataclass(frozen=True)
class Splits:
    """The study's data for every run: the pool re-split per run around one fixed test set.

    Attributes:
        train_x: Training inputs of each run, ``runs`` tensors of shape ``[N_train, m]``.
        train_theta: Training joint angles of each run, ``runs`` tensors of shape ``[N_train, n]``.
        val_x: Validation inputs of each run, ``runs`` tensors of shape ``[N_val, m]``.
        val_theta: Validation joint angles of each run, ``runs`` tensors of shape ``[N_val, n]``.
        test_x: Test inputs (the same in every run). Shape ``[N_test, m]``.
        test_theta: Test joint angles. Shape ``[N_test, n]``.
        n_samples: Size of the whole data set.
        sizes: ``{"train": N_train, "val": N_val, "test": N_test}``.
        fingerprint: Digest of a sampled (non-grid) data set, part of the cache key; ``""`` for the study's
            fixed grids.
    """

    train_x: list[Tensor]
    train_theta: list[Tensor]
    val_x: list[Tensor]
    val_theta: list[Tensor]
    test_x: Tensor
    test_theta: Tensor
    n_samples: int
    sizes: dict
    fingerprint: str = ""


@dataclass(frozen=True)
class CellResult:
    """One fitted grid point: ``runs`` models of one fit point, every variant scored on validation.

    Attributes:
        val_mse: Validation MSE ξ of every run and variant, inf where a fit failed. Shape ``[runs, V]``.
        shown: ``shown[r][v]``: what the report shows for variant v of run r (e.g. LWR's cutoff).
        states: The fitted ``state_dict`` of every run (empty when the fit failed).
        seconds: Wall-clock time of the fit.
        error: ``"ExceptionName: message"`` when the fit failed, else ``None``.
        seeds: The model seed of every run.
        warnings: Up to five distinct warning messages raised while fitting and scoring.
    """

    val_mse: Tensor
    shown: list[list[dict]]
    states: list[dict[str, Any]]
    seconds: float
    error: str | None
    seeds: list[int]
    warnings: list[str]


@dataclass(frozen=True)
class Selection:
    """One model's selection over its grid (§6 of the reference) and the selected, fitted model.

    Attributes:
        points: The model's fit points, in grid order.
        columns: The ξ-matrix columns, ``(fit point index, variant index, hyper-parameters)``.
        xi: Validation MSE of every column and run. Shape ``[J, R]``.
        mu: Mean over the finite runs of every column (NaN where none is finite). Shape ``[J]``.
        sigma: Standard deviation over the finite runs of every column. Shape ``[J]``.
        j_star: The selected column.
        i_star: The selected run.
        seed: The selected model's seed.
        selected: The hyper-parameters shown for the selected cell.
        model: The selected fitted model.
        point: The selected fit point.
        variant: The selected variant's hyper-parameters.
        fit_seconds: Sum of the fit times of the model's grid points.
        failed: ``fit point key -> error`` of the grid points that failed to fit.
        selected_fit_seconds: The selected fit point's fit time per run (its cell's time over its runs).
    """

    points: list[FitPoint]
    columns: list[tuple[int, int, dict]]
    xi: Tensor
    mu: Tensor
    sigma: Tensor
    j_star: int
    i_star: int
    seed: int
    selected: dict
    model: Any
    point: FitPoint
    variant: dict
    fit_seconds: float
    failed: dict[str, str]
    selected_fit_seconds: float = float("nan")


@dataclass(frozen=True)
class ModelTest:
    """The selected model on the test set and along the trajectories.

    Attributes:
        pred: Test predictions. Shape ``[N_test, n]``.
        residuals: ``pred - test_theta``. Shape ``[N_test, n]``.
        joint_mse: Test MSE per joint. Shape ``[n]``.
        ms: Test selection metric MS (mean of ``joint_mse``).
        d: Trajectory distance per kind.
        in_domain: Share of each trajectory's points inside the model's domain.
        flagged: Indices of each trajectory's points flagged out of the domain.
        far: Share of each trajectory's points flagged once shifted far from the training region.
        traj_pred: Predicted joint angles along each trajectory, ``[T, n]`` per kind.
        traj_x: Forward kinematics of ``traj_pred``, ``[T, m]`` per kind.
        ms_traj: Mean of ``d`` over the kinds (``None`` without trajectories).
        warnings: Up to five distinct warning messages raised while testing.
    """

    pred: Tensor
    residuals: Tensor
    joint_mse: Tensor
    ms: float
    d: dict[str, float]
    in_domain: dict[str, float]
    flagged: dict[str, list[int]]
    far: dict[str, float]
    traj_pred: dict[str, Tensor]
    traj_x: dict[str, Tensor]
    ms_traj: float | None
    warnings: list[str]


@dataclass
class StudyStats:
    """What a study run did: fit points fitted now and fit points read from the cache (appended as it runs)."""

    fitted: list[tuple[str, str]] = field(default_factory=list)
    cached: list[tuple[str, str]] = field(default_factory=list)


@dataclass(frozen=True)
class StudyResult:
    """Everything one study run produced for one robot.

    Attributes:
        summary: The content of ``results.json``.
        selections: Model name -> its selection, in the run's model order.
        tests: Model name -> the selected model's test.
        splits: The run's data.
        trajs: ``kind -> (x_desired [T, m], theta_desired [T, n] or None)``.
        robot: The :class:`~torchik.robots.Robot`.
        curves: Model name -> per-step ``(train MSE, validation MSE)`` of the selected cell (iterative models;
            empty without TensorBoard).
        stats: Which fit points were fitted and which were read from the cache.
        root: The folder the outputs were written to.
        figures: Whether to write the PNG figures.
        tensorboard: Whether to write TensorBoard event files.
        tuned_selections: Tuned record name (``"RBFN-tuned"``) -> its selection; empty without tuned variants.
        tuned_tests: Tuned record name -> the selected tuned model's test.
    """

    summary: dict
    selections: dict[str, Selection]
    tests: dict[str, ModelTest]
    splits: Splits
    trajs: dict[str, tuple[Tensor, Tensor | None]]
    robot: Any
    curves: dict[str, list[tuple[float, float]]]
    stats: StudyStats
    root: Path
    figures: bool = True
    tensorboard: bool = True
    tuned_selections: dict[str, Selection] = field(default_factory=dict)
    tuned_tests: dict[str, ModelTest] = field(default_factory=dict)
