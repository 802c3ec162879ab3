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

import numpy as np
import torch
from torch import Tensor, nn

from torchik.models.base import LocalModel

__all__ = ["JointResidual", "lmn_basis"]


_SERIAL_MACS = 32768  # OpenBLAS runs larger products on its threads, which a busy machine turns into milliseconds


def _small_products(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a @ b`` in row blocks small enough for OpenBLAS's single-threaded path."""
    rows = max(1, _SERIAL_MACS // max(1, a.shape[1] * b.shape[1]))
    if a.shape[0] <= rows:
        return a @ b
    return np.concatenate([a[i : i + rows] @ b for i in range(0, a.shape[0], rows)])


def _is_lmn(model) -> bool:
    from torchik.models import LMN

    return isinstance(model, LMN) and model.bias


def lmn_basis(model, features: Tensor) -> Tensor:
    """An affine LMN's basis ``φ [N, Q (1 + F)]``, ``φ_(i, ·) = z_i(x) [1; x − c_i]``: its prediction is
    ``φ @ coef_.reshape(Q (1 + F), n)``, linear in the coefficients (which is how calibration fits them)."""
    from torchik.models.rbfn import normalized_basis

    c = model.centers_.to(features)
    z = normalized_basis(features, c, model.width_.to(features))  # [N, Q]
    ones = torch.ones_like(features[:, None, :1]).expand(-1, c.shape[0], 1)
    return (z[:, :, None] * torch.cat([ones, features[:, None, :] - c], -1)).reshape(features.shape[0], -1)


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
        prismatic = [j for j, t in enumerate(self.joint_types) if t == "prismatic"]
        angular = [j for j, t in enumerate(self.joint_types) if t != "prismatic"]
        continuous = [j for j, t in enumerate(self.joint_types) if t == "continuous"]
        # a continuous joint is not clipped: sin and cos are periodic and bounded
        q = clipped if not continuous else clipped.index_copy(-1, torch.tensor(continuous, device=theta.device),
                                                             theta[..., continuous])
        parts = []
        if angular:
            qa = q[..., angular]
            parts += [torch.sin(qa), torch.cos(qa)]
        if prismatic:
            mid = (upper[prismatic] + lower[prismatic]) / 2
            half = ((upper[prismatic] - lower[prismatic]) / 2).clamp_min(1e-12)
            parts.append((q[..., prismatic] - mid) / half)
        return torch.cat(parts, -1)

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
        model = self._model_for(flat)
        feats = self.features(flat)
        if _is_lmn(model):
            # the LMN's own sum, Σ_i z_i(x) coef_iᵀ [1; x − c_i], as one basis product (a tenth of its general path)
            out = lmn_basis(model, feats) @ model.coef_.reshape(-1, model.coef_.shape[-1])
        else:
            out = model(feats)
        return (out * self.scale.to(flat)).reshape(*lead, -1)

    # ------------------------------------------------------------------ NumPy path (a control loop's batch 1)
    def _tables(self):
        model = self.model
        if not _is_lmn(model):
            return None
        key = (id(model.coef_), model.coef_._version, id(model.centers_))
        cached = self.__dict__.get("_np")
        if cached is None or cached[0] != key:
            c = model.centers_.detach().double().cpu().numpy()
            coef = model.coef_.detach().double().cpu().numpy()  # [Q, 1 + F, n]
            inv = float(model.width_.detach().double()) ** -2
            kinds = self.joint_types
            cached = (key, {
                "weight": np.ascontiguousarray((c * inv).T), "offset": -0.5 * inv * (c * c).sum(-1), "centers": c,
                "offsets": (coef[:, 0] - np.einsum("qm,qmn->qn", c, coef[:, 1:])),
                "slopes": np.ascontiguousarray(coef[:, 1:].reshape(coef.shape[0], -1)),  # [Q, F n]
                "lower": self.lower.double().cpu().numpy(), "upper": self.upper.double().cpu().numpy(),
                "scale": self.scale.double().cpu().numpy(),
                "angular": np.array([j for j, t in enumerate(kinds) if t != "prismatic"], dtype=np.int64),
                "prismatic": np.array([j for j, t in enumerate(kinds) if t == "prismatic"], dtype=np.int64),
                "continuous": np.array([t == "continuous" for t in kinds]),
                "kind": np.array([{"revolute": 0, "continuous": 1, "prismatic": 2}[t] for t in kinds], dtype=np.int64),
            })
            self.__dict__["_np"] = cached
        return cached[1]

    def numpy_forward(self, theta: np.ndarray, tables: dict | None = None) -> np.ndarray | None:
        """:meth:`forward` of float64 readings ``[B, dof]`` in NumPy (None when the model is not an affine LMN)."""
        t = self._tables() if tables is None else tables
        if t is None:
            return None
        q = np.where(t["continuous"], theta, np.minimum(np.maximum(theta, t["lower"]), t["upper"]))
        if t["prismatic"].size:
            lo, hi = t["lower"][t["prismatic"]], t["upper"][t["prismatic"]]
            qa = q[:, t["angular"]]
            x = np.concatenate([np.sin(qa), np.cos(qa),
                                (q[:, t["prismatic"]] - (hi + lo) / 2) / np.maximum((hi - lo) / 2, 1e-12)], -1)
        else:
            x = np.concatenate([np.sin(q), np.cos(q)], -1)
        logits = x @ t["weight"] + t["offset"]
        z = np.exp(logits - logits.max(-1, keepdims=True))
        z /= z.sum(-1, keepdims=True)
        # Σ_i z_i (o_i + (x − c_i)ᵀ A_i) = z (o − c A) + Σ_f x_f (z A)_f: two small products (a [B, Q F] one takes
        # OpenBLAS's threaded path, a hundred times slower on a busy machine)
        n = t["offsets"].shape[1]
        slopes = (_small_products(z, t["slopes"]).reshape(x.shape[0], x.shape[1], n) * x[:, :, None]).sum(1)
        return (z @ t["offsets"] + slopes) * t["scale"]

    def numpy_inverse(self, phi: np.ndarray, lo: np.ndarray, hi: np.ndarray, threshold: float,
                      iterations: int = 3) -> tuple[np.ndarray, np.ndarray] | None:
        """:meth:`inverse` of float64 ``phi [B, dof]`` in NumPy, and per row whether the readings lie within
        ``[lo, hi]`` and leave a gap ``θ + Δq(θ) − φ`` whose 1-norm is at most ``threshold`` (None when the model is
        not an affine LMN). One compiled call where numba is available (a control loop's batch 1)."""
        t = self._tables()
        if t is None:
            return None
        phi = np.ascontiguousarray(phi, dtype=np.float64)
        from torchik._numba import ENV_ENABLED

        if ENV_ENABLED:
            from torchik.calibration._kernels import inverse_checked

            return inverse_checked(phi, iterations, t["lower"], t["upper"], t["kind"], t["weight"], t["offset"],
                                   t["offsets"], t["slopes"], t["scale"], lo, hi, threshold)
        theta = phi
        for _ in range(iterations):
            theta = phi - self.numpy_forward(theta, t)
        gap = theta + self.numpy_forward(theta, t) - phi
        exact = (theta >= lo).all(-1) & (theta <= hi).all(-1) & (np.abs(gap).sum(-1) <= threshold)
        return theta, exact

    def joint_map(self, theta: Tensor) -> Tensor:
        """``φ = θ + Δq(θ)``: the joints of the geometric model at readings ``θ``."""
        return theta + self(theta)

    def inverse(self, phi: Tensor, iterations: int = 2) -> Tensor:
        """Readings ``θ`` with ``θ + Δq(θ) = φ``, by fixed-point iteration (``Δq`` changes by about 1e-3 of a step in
        θ, so each iteration gains three digits: two leave ~1e-9 rad of a 1e-3 rad correction; differentiable with
        respect to ``phi``)."""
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
