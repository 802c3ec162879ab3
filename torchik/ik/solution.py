"""``IKSolution``: what every solver of :mod:`torchik.ik` returns, every field batched; ``PathSolution`` for paths."""

from __future__ import annotations

from typing import NamedTuple

import torch
from torch import Tensor

__all__ = ["IKSolution", "PathSolution"]


class IKSolution(NamedTuple):
    """Answer of :meth:`PoseIK.solve`, :meth:`PoseIK.solve_all`, :meth:`HybridIK.solve`, :func:`refine` and
    :func:`refine_pose`.

    Attributes:
        theta: Joint values ``[..., dof]``. Finite and within the limits for :class:`PoseIK` (NaN in the empty slots
            of ``solve_all``); NaN where :class:`HybridIK`'s model does not know the target.
        converged: Reached within the tolerances (``solve_all``: the valid-solution mask) ``[...]``.
        in_domain: The target lies near the fitted samples (for :func:`refine`/:func:`refine_pose`: True) ``[...]``.
        pos_err: Position error of ``theta`` (m; the constrained components for a mask) ``[...]``.
        rot_err: Rotation error of ``theta`` (rad; 0 for position targets) ``[...]``.
        iterations: Solver steps taken, over every seed tried ``[...]`` (int64).
        seeds: Seeds tried ``[...]`` (int64; 0 for a target beyond the reach).
        clearance: With a collision model (:class:`PoseIK` ``collision=``), the signed clearance of ``theta``
            (m; negative: penetration; NaN in the empty slots of ``solve_all``) against itself and the scene
            ``[...]``; ``converged`` then also requires ``clearance > margin``. None without a collision model.
    """

    theta: Tensor
    converged: Tensor
    in_domain: Tensor
    pos_err: Tensor
    rot_err: Tensor
    iterations: Tensor
    seeds: Tensor
    clearance: Tensor | None = None

    def reshape(self, lead: tuple[int, ...]) -> "IKSolution":
        """Every field reshaped to the leading shape ``lead`` (``theta`` keeps its last dimension)."""
        dof = self.theta.shape[-1]
        return IKSolution(self.theta.reshape(*lead, dof), *(None if f is None else f.reshape(lead) for f in self[1:]))

    def to(self, device: torch.device | str) -> "IKSolution":
        """Every field on ``device``."""
        return IKSolution(*(None if f is None else f.to(device) for f in self))

    @staticmethod
    def empty(lead: tuple[int, ...], dof: int, like: Tensor) -> "IKSolution":
        """A solution of leading shape ``lead`` with no element (``lead`` has a zero)."""
        flag = torch.zeros(lead, dtype=torch.bool, device=like.device)
        count = torch.zeros(lead, dtype=torch.long, device=like.device)
        err = like.new_zeros(lead)
        return IKSolution(like.new_zeros(*lead, dof), flag, flag, err, err, count, count)


class PathSolution(NamedTuple):
    """Answer of :meth:`PoseIK.solve_path`: :class:`IKSolution`'s fields ``[..., N]``, ``jump [..., N]``, and with a
    collision model ``clearance [..., N]`` and ``collision [..., N]`` (the answer's clearance is at most the margin:
    no collision-free answer was found near the previous one); both None without a collision model."""

    theta: Tensor
    converged: Tensor
    in_domain: Tensor
    pos_err: Tensor
    rot_err: Tensor
    iterations: Tensor
    seeds: Tensor
    jump: Tensor
    clearance: Tensor | None = None
    collision: Tensor | None = None
