"""The reference study's comparative protocol: the models it runs, how it fits and selects them, its report.

Run it from the command line (``torchik study --robot planar2r --quick``, :mod:`torchik.cli.study`) or from
Python::

    from torchik.study.config import StudyConfig
    from torchik.study.runner import run_study

    result = run_study(StudyConfig(robot="planar2r", quick=True))  # -> results/planar2r/

Modules:

* :mod:`torchik.study.registry`: the models the study runs, one record each (class, grid, variants, seed
  family, diagnostic, report notes); add a model to the study here.
* :mod:`torchik.study.tuned`: the extended grids of the models' tuned variants (``RBFN-tuned``, ...).
* :mod:`torchik.study.runner`: the protocol (fitting, selection, testing, ``run_study``).
* :mod:`torchik.study.cells`: one (model, fit point) cell, fitted by a pure function.
* :mod:`torchik.study.backends`: where the cells are fitted (this process, worker processes, Ray tasks).
* :mod:`torchik.study.selection`: the selection rule, :func:`select`.
* :mod:`torchik.study.config`: the settings (``StudyConfig``) and the seed derivation.
* :mod:`torchik.study.records`: the frozen records that cross module borders.
* :mod:`torchik.study.grids`: the building blocks of the hyper-parameter grids.
* :mod:`torchik.study.splits`: the data set, the per-run splits, the noisy training inputs, the trajectories.
* :mod:`torchik.study.cache`: the per-fit-point cache files and their keys.
* :mod:`torchik.study.diagnostics`: the measurements behind the report's discussion of gaps.
* :mod:`torchik.study.baselines`: the GP and MLP baselines, each fitted once on run 0's split.
* :mod:`torchik.study.compare`: every measured model of one study's results as rows of one shape.
* :mod:`torchik.study.report`: ``results.json`` and ``report.md``.
* :mod:`torchik.study.figures`: the PNG figures and TensorBoard event files; :mod:`torchik.study.grid_figures`:
  the validation-MSE figure of one model's grid.
* :mod:`torchik.study.reference`: the reference study's published numbers.
* :mod:`torchik.study.outputs`: the robot's folder under ``--out``, its settings file.
* :mod:`torchik.study.options`: the values the command line offers, importable without torch.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:  # documented and type-checked here; imported on first use (it needs torch)
    from torchik.study.selection import select

__all__ = ["select"]


def __getattr__(name: str):
    if name == "select":  # the selection rule, re-exported without importing torch at ``import torchik.study``
        from torchik.study.selection import select

        return select
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
