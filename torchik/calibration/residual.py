"""The learned part of a calibration: a configuration-dependent joint correction ``Δq(θ)``.

What no URDF parameter expresses (joint deflection under gravity, gear and encoder errors) shows as a pose error
that changes smoothly with the configuration. On an arm whose joints can move the tool in every constrained
direction, a small pose error is the motion of a small joint correction, so the residual is learned as a map from
the readings to the joints the geometric model must be evaluated at:

    ``T(θ) = T_geometric(θ + Δq(θ))``

``Δq`` is one of the library's local models (:class:`torchik.models.LMN` by default) on the features
``(sin θ_j, cos θ_j)`` of revolute and continuous joints and the scaled value of prismatic ones. The readings are
clipped to the box the measurements span before the features are taken, so outside the measured region the
correction is held at its value on the box's boundary: it stays bounded, and :meth:`JointResidual.in_region`
says where it extrapolates.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from torchik.models.base import LocalModel

__all__ = ["JointResidual"]

_FD_STEP = 1e-6


class JointResidual(nn.Module):
    """``Δq(θ)``: a fitted local model on joint features, bounded outside the measured box.

    Args:
        model: A fitted :class:`~torchik.models.base.LocalModel` from :meth:`features` to ``[dof]`` corrections.
        joint_types: The robot's joint types.
        lower, upper: The measured box ``[dof]`` (the smallest and largest reading of each joint).
        scale: Per-joint scale of the model's output ``[dof]`` (the model predicts ``Δq / scale``).
    """

    def __init__(self, model: LocalModel, joint_types: tuple[str, ...], lower: Tensor, upper: Tensor, scale: Tensor):
        super().__init__()
        self.model = model
        self.joint_types = tuple(joint_types)
        self.register_buffer("lower", lower.detach().clone())
        self.register_buffer("upper", upper.detach().clone())
        self.register_buffer("scale", scale.detach().clone())
        self._copies: dict = {}

    @staticmethod
    def feature_width(joint_types: tuple[str, ...]) -> int:
        return sum(1 if t == "prismatic" else 2 for t in joint_types)

    def features(self, theta: Tensor) -> Tensor:
        """Model inputs of readings ``[..., dof] -> [..., F]`` (readings clipped to the measured box first)."""
        lower, upper = self.lower.to(theta), self.upper.to(theta)
        clipped = torch.minimum(torch.maximum(theta, lower), upper)
        parts = []
        for j, kind in enumerate(self.joint_types):
            q = clipped[..., j]
            if kind == "prismatic":
                half = ((upper[j] - lower[j]) / 2).clamp_min(1e-12)
                parts.append((q - (upper[j] + lower[j]) / 2) / half)
            else:
                # a continuous joint measured over its whole turn needs no clipping; wrap keeps sin/cos exact
                q = theta[..., j] if kind == "continuous" else q
                parts += [torch.sin(q), torch.cos(q)]
        return torch.stack(parts, -1)

    def _model_for(self, like: Tensor) -> LocalModel:
        key = (like.dtype, like.device)
        if key == (self.scale.dtype, self.scale.device):
            return self.model
        model = self._copies.get(key)
        if model is None:
            import copy

            model = copy.deepcopy(self.model).to(dtype=like.dtype, device=like.device)
            self._copies[key] = model
        return model

    def forward(self, theta: Tensor) -> Tensor:
        """The correction ``Δq(θ)`` ``[..., dof]`` (differentiable with respect to ``theta``)."""
        lead = theta.shape[:-1]
        flat = theta.reshape(-1, theta.shape[-1])
        if flat.shape[0] == 0:
            return torch.zeros_like(theta)
        out = self._model_for(flat)(self.features(flat)) * self.scale.to(flat)
        return out.reshape(*lead, -1)

    def joint_map(self, theta: Tensor) -> Tensor:
        """``φ = θ + Δq(θ)``: the joints of the geometric model at readings ``θ``."""
        return theta + self(theta)

    def inverse(self, phi: Tensor, iterations: int = 3) -> Tensor:
        """Readings ``θ`` with ``θ + Δq(θ) = φ``, by fixed-point iteration (``Δq`` changes by about 1e-3 of a step in
        θ, so each iteration gains three digits; differentiable with respect to ``phi``)."""
        theta = phi
        for _ in range(iterations):
            theta = phi - self(theta)
        return theta

    def derivative(self, theta: Tensor) -> Tensor:
        """``∂Δq/∂θ`` ``[..., dof, dof]`` by central differences (the residual is smooth; its step is 1e-6 rad)."""
        dof = theta.shape[-1]
        flat = theta.reshape(-1, dof)
        eye = torch.eye(dof, dtype=flat.dtype, device=flat.device) * _FD_STEP
        probe = torch.cat([flat[:, None, :] + eye, flat[:, None, :] - eye], 1)  # [B, 2 dof, dof]
        out = self(probe.reshape(-1, dof)).reshape(-1, 2, dof, dof)
        d = (out[:, 0] - out[:, 1]).transpose(-1, -2) / (2 * _FD_STEP)  # [B, out, in]
        return d.reshape(*theta.shape[:-1], dof, dof)

    def in_region(self, theta: Tensor) -> Tensor:
        """Whether readings ``[..., dof]`` lie in the measured box and near the model's samples (``[...]`` bool):
        where False the correction is extrapolated (held at the box's boundary)."""
        inside = ((theta >= self.lower.to(theta)) & (theta <= self.upper.to(theta))).all(-1)
        near = self._model_for(theta).in_domain(self.features(theta))
        return inside & near
