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
normal, for one) is found by the identification (:mod:`torchik.calibration.identify`) and left at minimum norm.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import Tensor

from torchik.geometry import rotation_exp
from torchik.robots import Robot

__all__ = ["ChainModel"]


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
        robot: The nominal robot, whose kinematics kernel evaluates the corrected chains.
    """

    def __init__(self, robot: Robot) -> None:
        origins, joint, axis, prismatic = robot.serial_chain_arrays()
        self.length = float(robot.reach)
        self.dof = robot.dof
        self.origins = torch.from_numpy(np.array(origins))
        self.joint = [int(j) for j in joint]
        self.axis = torch.from_numpy(np.array(axis))
        self.prismatic = [bool(p) for p in prismatic]
        self.step_names = list(robot.step_names)
        self.robot = robot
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
        rot = rotation_exp(raw[..., 3:6])
        return t, rot, raw[..., 6]

    def _motion(self, j: int, q: Tensor) -> Tensor:
        """Motion of joint j at values ``q [K, N] -> [K, N, 4, 4]``."""
        k = self.axis[j].to(q)
        out = torch.zeros(*q.shape, 4, 4, dtype=q.dtype)
        out[..., 3, 3] = 1.0
        if self.prismatic[j]:
            out[..., :3, :3] = torch.eye(3, dtype=q.dtype)
            out[..., :3, 3] = q[..., None] * k
        else:
            out[..., :3, :3] = rotation_exp(q[..., None] * k)
        return out

    def origins_of(self, p: Tensor) -> Tensor:
        """The step origins ``[K, S, 4, 4]`` of the chains corrected by parameter sets ``p [K, P]``: ``O_s · C_s`` and,
        for an actuated step, the zero offset's motion ``M_j(δq_j)`` after it (a joint's motion at ``θ + δq`` is its
        motion at ``δq`` then at ``θ``: one axis)."""
        t, rot, off = self._pieces(p)
        k = p.shape[0]
        corr = torch.zeros(k, len(self.corrected), 4, 4, dtype=p.dtype)
        corr[..., :3, :3], corr[..., :3, 3], corr[..., 3, 3] = rot, t, 1.0
        origins = self.origins.to(p).expand(k, -1, 4, 4).clone()
        for c, s in enumerate(self.corrected):
            j = self.joint[s]
            m = corr[:, c] if j < 0 else corr[:, c] @ self._motion(j, off[:, c, None])[:, 0]
            origins[:, s] = origins[:, s] @ m
        return origins

    def forward(self, theta: Tensor, p: Tensor) -> Tensor:
        """End poses ``[K, N, 4, 4]`` of readings ``theta [N, dof]`` under parameter sets ``p [K, P]``: the robot's
        kinematics kernel on the corrected origins (:meth:`origins_of`)."""
        return self.robot.fk_pose_with_origins(theta, self.origins_of(p))

    def corrected_origins(self, p: Tensor) -> np.ndarray:
        """The origins ``[S, 4, 4]`` of the chain corrected by ``p [P]`` (corrections and offsets folded into them)."""
        return self.origins_of(p.reshape(1, -1))[0].numpy()
