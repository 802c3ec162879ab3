"""The geometric model of calibration: a serial chain with six corrections per actuated joint (and the tool).

Step ``s`` of the chain (:meth:`torchik.robots.Robot.serial_chain_arrays`) multiplies the pose by its origin
``O_s``. Calibration inserts a small rigid correction ``C_s`` after each actuated joint's origin and adds a zero
offset ``δq_j`` to its reading, so the pose of readings ``θ`` is

    ``T(θ) = Π_s O_s · C_s · M_j(θ_j + δq_j)``   (fixed steps: ``O_s`` alone; the tool: ``O_s · C_s``)

with ``M_j`` the joint's motion. Six numbers per step, none of them redundant within the step:

- revolute and continuous joint with axis ``k``: a translation ``(x, y, z)``, a rotation about the two axes ``u, v``
  perpendicular to ``k`` (the rotation about ``k`` is the zero offset) and the zero offset (rad);
- prismatic joint: a translation along ``u, v`` (the one along ``k`` is the zero offset), a rotation ``(rx, ry, rz)``
  and the zero offset (m);
- the tool (the last fixed joint after the last actuated one, when the chain has one): ``(x, y, z, rx, ry, rz)``.

Every correction is expressed in the frame after its origin. Fixed joints elsewhere need none: the next actuated
joint's correction is a full rigid transform. What the data still cannot tell apart (two parallel axes' common
normal, for one) is found by :func:`identifiable_subspace` and left at minimum norm.
"""

from __future__ import annotations

import math

import numpy as np
import torch
from torch import Tensor

from torchik.robots import Robot

__all__ = ["ChainModel", "rotation_matrix", "rotation_vector", "rpy_from_matrix"]


def _skew(w: Tensor) -> Tensor:
    o = torch.zeros_like(w[..., 0])
    return torch.stack(
        [torch.stack([o, -w[..., 2], w[..., 1]], -1), torch.stack([w[..., 2], o, -w[..., 0]], -1),
         torch.stack([-w[..., 1], w[..., 0], o], -1)], -2,
    )


def rotation_matrix(w: Tensor) -> Tensor:
    """Rodrigues' rotation of rotation vectors ``w [..., 3] -> [..., 3, 3]`` (exact, stable at 0)."""
    angle2 = (w * w).sum(-1, keepdim=True)[..., None]
    angle = angle2.sqrt()
    small = angle2 < 1e-12
    safe = torch.where(small, torch.ones_like(angle), angle)
    a = torch.where(small, 1.0 - angle2 / 6.0, torch.sin(safe) / safe)
    b = torch.where(small, 0.5 - angle2 / 24.0, (1.0 - torch.cos(safe)) / (safe * safe))
    k = _skew(w)
    eye = torch.eye(3, dtype=w.dtype, device=w.device).expand(k.shape)
    return eye + a * k + b * (k @ k)


def rotation_vector(rot: Tensor) -> Tensor:
    """Rotation vectors of rotation matrices ``[..., 3, 3] -> [..., 3]`` (angle in [0, π))."""
    from torchik.ik._torch import rotation_log

    return rotation_log(rot.reshape(-1, 3, 3)).reshape(*rot.shape[:-2], 3)


def rpy_from_matrix(rot: np.ndarray) -> tuple[float, float, float]:
    """URDF roll, pitch, yaw of a rotation matrix (``R = Rz(yaw) Ry(pitch) Rx(roll)``)."""
    sy = math.hypot(rot[0, 0], rot[1, 0])
    if sy > 1e-12:
        return math.atan2(rot[2, 1], rot[2, 2]), math.atan2(-rot[2, 0], sy), math.atan2(rot[1, 0], rot[0, 0])
    return 0.0, math.atan2(-rot[2, 0], sy), math.atan2(-rot[0, 1], rot[1, 1])


def _perpendicular(k: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    helper = np.eye(3)[int(np.argmin(np.abs(k)))]
    u = np.cross(k, helper)
    u /= np.linalg.norm(u)
    return u, np.cross(k, u)


class ChainModel:
    """The corrected chain of one robot, as float64 CPU tensors; parameters are one vector ``p [P]``.

    Translations and prismatic offsets in ``p`` are in units of the arm's reach ``L`` (so every column of the
    identification Jacobian has the same scale); :meth:`physical` converts to metres and radians.

    Attributes:
        names: Parameter names, ``"<joint>.<x|y|z|ru|rv|rx|ry|rz|offset>"``.
        units: ``"m"`` or ``"rad"`` per parameter.
        step_names: The URDF joint name of every step of the chain.
        corrected: Indices of the steps that carry a correction (actuated joints, then the tool step if any).
    """

    def __init__(self, robot: Robot) -> None:
        origins, joint, axis, prismatic = robot.serial_chain_arrays()
        self.length = float(robot.reach)
        self.dof = robot.dof
        self.origins = torch.from_numpy(np.array(origins))
        self.joint = [int(j) for j in joint]
        self.axis = torch.from_numpy(np.array(axis))
        self.prismatic = [bool(p) for p in prismatic]
        frames = robot.chain.get_frame_names(exclude_fixed=False)[1:]
        self.step_names = [robot.chain.find_frame(f).joint.name for f in frames]
        if len(self.step_names) != len(self.joint):
            raise RuntimeError("calibration: the chain's frames and steps disagree")
        last_actuated = max(s for s, j in enumerate(self.joint) if j >= 0)
        self.tool = len(self.joint) - 1 if len(self.joint) - 1 > last_actuated else None
        self.corrected = [s for s, j in enumerate(self.joint) if j >= 0] + ([self.tool] if self.tool is not None else [])
        # basis[c]: [6, 7] maps the six parameters of corrected step c to (t [3], w [3], offset)
        bases, names, units = [], [], []
        for s in self.corrected:
            name = self.step_names[s]
            b = np.zeros((6, 7))
            j = self.joint[s]
            if j < 0:  # the tool
                b[:6, :6] = np.eye(6)
                labels = ["x", "y", "z", "rx", "ry", "rz"]
                kinds = ["m"] * 3 + ["rad"] * 3
            else:
                k = self.axis[j].numpy()
                u, v = _perpendicular(k)
                if self.prismatic[j]:
                    b[0, :3], b[1, :3] = u, v
                    b[2:5, 3:6] = np.eye(3)
                    labels = ["tu", "tv", "rx", "ry", "rz", "offset"]
                    kinds = ["m", "m", "rad", "rad", "rad", "m"]
                else:
                    b[:3, :3] = np.eye(3)
                    b[3, 3:6], b[4, 3:6] = u, v
                    labels = ["x", "y", "z", "ru", "rv", "offset"]
                    kinds = ["m"] * 3 + ["rad"] * 3
                b[5, 6] = 1.0
            bases.append(b)
            names += [f"{name}.{label}" for label in labels]
            units += kinds
        self.basis = torch.from_numpy(np.stack(bases))  # [C, 6, 7]
        self.names = names
        self.units = units
        self.n_params = len(names)

    # ------------------------------------------------------------------ units
    def physical(self, p: Tensor) -> Tensor:
        """Parameters in metres and radians."""
        scale = torch.tensor([self.length if u == "m" else 1.0 for u in self.units], dtype=p.dtype)
        return p * scale

    def from_physical(self, values: Tensor) -> Tensor:
        scale = torch.tensor([self.length if u == "m" else 1.0 for u in self.units], dtype=values.dtype)
        return values / scale

    # ------------------------------------------------------------------ kinematics
    def _pieces(self, p: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """Per corrected step ``(translation [K, C, 3] in metres, rotation [K, C, 3, 3], offset [K, C])`` of ``p [K, P]``."""
        raw = (p.reshape(p.shape[0], -1, 1, 6) @ self.basis.to(p)).squeeze(-2)  # [K, C, 7]
        t = raw[..., :3] * self.length
        rot = rotation_matrix(raw[..., 3:6])
        return t, rot, raw[..., 6]

    def corrections(self, p: Tensor) -> list[Tensor]:
        """The correction ``C_s`` of each corrected step (offsets folded in: ``C_s · M_j(δq_j)``). ``[4, 4]`` each."""
        t, rot, off = self._pieces(p.reshape(1, -1))
        out = []
        for c, s in enumerate(self.corrected):
            m = torch.eye(4, dtype=p.dtype)
            m[:3, :3], m[:3, 3] = rot[0, c], t[0, c]
            j = self.joint[s]
            if j >= 0:
                m = m @ self._motion(j, off[0, c].reshape(1, 1))[0, 0]
            out.append(m)
        return out

    def _motion(self, j: int, q: Tensor) -> Tensor:
        """Motion of joint j at values ``q [K, N] -> [K, N, 4, 4]``."""
        k = self.axis[j].to(q)
        out = torch.zeros(*q.shape, 4, 4, dtype=q.dtype)
        out[..., 3, 3] = 1.0
        if self.prismatic[j]:
            out[..., :3, :3] = torch.eye(3, dtype=q.dtype)
            out[..., :3, 3] = q[..., None] * k
        else:
            out[..., :3, :3] = rotation_matrix(q[..., None] * k)
        return out

    def motions(self, theta: Tensor) -> list[Tensor]:
        """The motion ``M_j(θ_j)`` ``[N, 4, 4]`` of every actuated joint at readings ``theta [N, dof]``."""
        return [self._motion(j, theta[None, :, j])[0] for j in range(self.dof)]

    def forward(self, theta: Tensor, p: Tensor, motions: list[Tensor] | None = None) -> Tensor:
        """End poses ``[K, N, 4, 4]`` of readings ``theta [N, dof]`` under parameter sets ``p [K, P]``.

        A joint's motion at ``θ + δq`` is its motion at ``δq`` then at ``θ`` (one axis), so the offsets join the
        corrections and the motions at ``theta`` (``motions``, from :meth:`motions`) serve every parameter set.
        """
        t, rot, off = self._pieces(p)
        k = p.shape[0]
        motions = self.motions(theta) if motions is None else motions
        index = {s: c for c, s in enumerate(self.corrected)}
        pose = None
        fixed = torch.eye(4, dtype=theta.dtype)
        for s, j in enumerate(self.joint):
            fixed = fixed @ self.origins[s].to(theta)
            c = index.get(s)
            if c is None and j < 0:
                continue
            step = fixed.expand(k, 4, 4)
            if c is not None:
                corr = torch.zeros(k, 4, 4, dtype=theta.dtype)
                corr[:, :3, :3], corr[:, :3, 3], corr[:, 3, 3] = rot[:, c], t[:, c], 1.0
                if j >= 0:
                    corr = corr @ self._motion(j, off[:, c, None])[:, 0]
                step = step @ corr
            fixed = torch.eye(4, dtype=theta.dtype)
            pose = step[:, None] if pose is None else pose @ step[:, None]
            if j >= 0:
                pose = pose @ motions[j][None]
        if pose is None:
            raise RuntimeError("calibration: a chain without corrected steps")
        if not torch.equal(fixed, torch.eye(4, dtype=theta.dtype)):
            pose = pose @ fixed
        return pose.expand(k, theta.shape[0], 4, 4)

    def corrected_origins(self, p: Tensor) -> np.ndarray:
        """The origins ``[S, 4, 4]`` of the corrected chain (corrections and offsets folded into them)."""
        origins = self.origins.clone()
        for s, corr in zip(self.corrected, self.corrections(p)):
            origins[s] = origins[s] @ corr
        return origins.numpy()
