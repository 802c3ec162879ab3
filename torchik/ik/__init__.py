"""Inverse kinematics: learned seeds refined to machine-level accuracy.

* :class:`PoseIK`: pose IK for any serial arm. A K-means quantizer fitted on joint-space samples supplies seeds on
  every branch; bounded Levenberg-Marquardt refines them within the joint limits. One algorithm
  (:mod:`torchik.ik.spec`), two backends: compiled (numba, the ``fast`` extra) and torch (CPU, CUDA, autograd).
* :class:`HybridIK`: the study's position solver, a fitted local model's estimate refined by :func:`refine`.
* :func:`refine_pose` and :func:`refine`: the refinements alone, from given joint values.

Every solver returns an :class:`IKSolution`.
"""

from __future__ import annotations

import warnings

from torchik.ik.hybrid import HybridIK
from torchik.ik.backends import BACKENDS
from torchik.ik.pose import PoseIK
from torchik.ik.refine import refine, refine_pose
from torchik.ik.solution import IKSolution, PathSolution
from torchik.ik.spec import IKSettings, default_prototypes

__all__ = ["BACKENDS", "HybridIK", "IKSettings", "IKSolution", "LearnedIK", "PathSolution", "PoseIK", "default_prototypes",
           "refine", "refine_pose"]


class LearnedIK:
    """Deprecated: ``LearnedIK(model, robot)`` is :class:`HybridIK`, ``LearnedIK.fit(robot)`` is ``PoseIK(robot).fit()``
    and ``LearnedIK.load`` is :meth:`PoseIK.load`. Kept for one release; each use warns."""

    def __new__(cls, model, robot, **kwargs):
        _deprecated("LearnedIK(model, robot)", "HybridIK(model, robot)")
        return HybridIK(model, robot, **kwargs)

    @staticmethod
    def fit(robot, *, task="pose", n_samples=None, seed=0, model=None, **kwargs):
        _deprecated("LearnedIK.fit(robot)", "PoseIK(robot, samples=..., seed=...).fit()")
        if task not in ("pose", "position"):
            raise ValueError(f"LearnedIK.fit: task must be 'pose' or 'position', got {task!r}")
        if model is not None:
            raise TypeError("LearnedIK.fit: model= is no longer taken; PoseIK(robot, prototypes=Q) sets the seed model")
        # PoseIK answers both kinds of target: poses [..., 4, 4] and positions [..., 3] (position only)
        return PoseIK(robot, samples=n_samples, seed=seed, **kwargs).fit()

    @staticmethod
    def load(path, robot):
        _deprecated("LearnedIK.load", "PoseIK.load")
        return PoseIK.load(path, robot)


def _deprecated(old: str, new: str) -> None:
    warnings.warn(f"{old} is deprecated and will be removed; use {new}", DeprecationWarning, stacklevel=3)
