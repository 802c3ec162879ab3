"""Inverse kinematics: learned seeds refined to machine-level accuracy.

Two uses share one idea, a learned model's estimate refined by an exact iterative solver:

* The study's hybrid IK (position targets at a fixed orientation, one branch): a local model answers a query in
  microseconds but only approximately (test errors 1e-7 to 1e-2 rad²); a few damped-least-squares steps of
  :func:`refine` from that estimate reach the target to 1e-9 m, because the estimate already lies in the
  basin of the right branch. ``LearnedIK(model, robot)`` chains the two and reports queries the model does
  not know (``in_domain`` false) instead of answering them.
* Pose IK for real arms (full 6-D targets, joint limits, every branch): :meth:`LearnedIK.fit` fits a K-means
  quantizer on joint-space samples ``[pose feature; θ]``; its nearest prototypes seed the bounded
  Levenberg-Marquardt of :func:`refine_pose` (:mod:`torchik.ik.solver`). With numba installed (the ``fast``
  extra) float64 CPU targets run through one compiled kernel per target (:mod:`torchik.ik.fast`).

Modules: :mod:`torchik.ik.refine` (the refinements), :mod:`torchik.ik.solver` (``LearnedIK``),
:mod:`torchik.ik.kernels` (unchecked batched kernels) and :mod:`torchik.ik.fast` (the optional compiled path).
"""

from torchik.ik.refine import POSE_ROT_TOL, POSE_TOL, IKSolution, pose_error, refine, refine_pose
from torchik.ik.solver import SOLUTION_SEPARATION, LearnedIK

__all__ = [
    "IKSolution",
    "LearnedIK",
    "refine",
    "refine_pose",
    "pose_error",
    "POSE_TOL",
    "POSE_ROT_TOL",
    "SOLUTION_SEPARATION",
]
