"""Closed-form inverse kinematics of the study's three arms (the built-in robots), on one documented branch.

Their standard DH tables, the branch and, for the 6R arms, the fixed end-effector orientation that
:meth:`torchik.robots.Robot.ik` solves for (:data:`IK_BRANCHES`). The kernels are unchecked: ``x [..., task_dim]``
to ``(theta [..., dof], reachable [...])``; :meth:`~torchik.robots.Robot.ik` validates at the edge.
"""

from __future__ import annotations

import math

import torch

__all__ = ["BUILTIN_ROBOTS", "IK_BRANCHES"]

BUILTIN_ROBOTS: tuple[str, ...] = ("planar2r", "puma560", "hp6")
"""The study's arms: names accepted by :func:`~torchik.robots.load_robot` besides URDF paths (shipped URDFs)."""

IK_BRANCHES: dict[str, str] = {
    "planar2r": "elbow theta2 = +acos(...) in [0, pi] (the study's joint domain).",
    "puma560": (
        "shoulder: reach r = +sqrt(px^2 + py^2 - d3^2) > 0 (the arm faces the target: theta1 stays near 0, "
        "never near +-pi); elbow up (the elbow lies above the shoulder-wrist line); wrist theta5 < 0. "
        "Orientation: tool z along base -z (pointing down), tool x along base -x."
    ),
    "hp6": (
        "shoulder: wrist centre in front of joint 1 (theta1 = atan2(py, px)); elbow up; wrist theta5 < 0. "
        "Orientation: tool z along base -z (pointing down), tool x along base +x."
    ),
}
"""The branch and fixed orientation that :meth:`~torchik.robots.Robot.ik` solves for, per built-in robot."""

END_LINK = "tool0"
"""The built-ins' end link; closed-form IK holds for the chain from ``base_link`` to it."""

# Standard DH (d, a, alpha) per link, copied from the spec (docs: study.md, section 2). The URDF files encode
# the same tables; tests check that FK of the URDF equals the DH product.
_DH = {
    "puma560": (
        (0.0, 0.0, math.pi / 2),
        (0.0, 0.4318, 0.0),
        (0.15, 0.0203, -math.pi / 2),
        (0.4318, 0.0, math.pi / 2),
        (0.0, 0.0, -math.pi / 2),
        (0.0, 0.0, 0.0),
    ),
    "hp6": (
        (0.0, 0.15, -math.pi / 2),
        (0.0, 0.57, -math.pi),
        (0.0, 0.155, -math.pi / 2),
        (-0.635, 0.0, math.pi / 2),
        (0.0, 0.0, -math.pi / 2),
        (-0.095, 0.0, math.pi),
    ),
}
_PLANAR_LINKS = (0.10, 0.07)

# Fixed orientations (rotation matrices, columns = tool axes in the base frame): the tool points down. Over
# the data sets this keeps |sin theta5| >= 0.49 (PUMA) and >= 0.61 (HP6), far from the wrist singularity, and
# theta4 = 0, theta6 small (the tool x axis is chosen for that), so no joint comes near a 2 pi wrap. Axis-
# aligned orientations with the tool along +-x put the forearm axis on the tool axis (theta5 = 0) inside the set.
ORIENTATION = {
    "puma560": ((-1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, -1.0)),
    "hp6": ((1.0, 0.0, 0.0), (0.0, -1.0, 0.0), (0.0, 0.0, -1.0)),
}
# Sign of sin(-theta5) in the ZYZ decomposition of the wrist: +1 gives theta5 in (-pi, 0).
_WRIST_SIGN = {"puma560": 1.0, "hp6": 1.0}


# --------------------------------------------------------------------------------------------------------------
# Kernels (unchecked; shapes (..., task_dim) -> (..., dof), (...))


def _acos_clamped(c: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    # A few ulps of slack: grid points on the workspace boundary (e.g. theta2 = 0) must count as reachable.
    tol = 64 * torch.finfo(c.dtype).eps
    return torch.acos(c.clamp(-1.0, 1.0)), c.abs() <= 1.0 + tol


def _ik_planar(x: torch.Tensor, rot: torch.Tensor | None) -> tuple[torch.Tensor, torch.Tensor]:
    l1, l2 = _PLANAR_LINKS
    px, py = x.unbind(-1)
    c2 = (px * px + py * py - l1 * l1 - l2 * l2) / (2 * l1 * l2)
    theta2, ok = _acos_clamped(c2)
    theta1 = torch.atan2(py, px) - torch.atan2(l2 * torch.sin(theta2), l1 + l2 * torch.cos(theta2))
    return torch.stack([theta1, theta2], dim=-1), ok


def _rz(t: torch.Tensor) -> torch.Tensor:
    c, s = torch.cos(t), torch.sin(t)
    z, o = torch.zeros_like(t), torch.ones_like(t)
    return torch.stack([c, -s, z, s, c, z, z, z, o], dim=-1).reshape(*t.shape, 3, 3)


def _rx(alpha: float, like: torch.Tensor) -> torch.Tensor:
    c, s = math.cos(alpha), math.sin(alpha)
    return torch.tensor([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]], dtype=like.dtype, device=like.device)


def _wrist_centre(x: torch.Tensor, rot: torch.Tensor, dh: tuple) -> torch.Tensor:
    # Frame 5's origin seen from frame 6 is Rx(-alpha6) Tz(-d6) applied to 0 (Rz(theta6) leaves it on the axis).
    d6, _, al6 = dh[5]
    offset = torch.tensor([0.0, -d6 * math.sin(al6), -d6 * math.cos(al6)], dtype=x.dtype, device=x.device)
    return x + rot @ offset


def _wrist_zyz(theta123: torch.Tensor, rot: torch.Tensor, dh: tuple, sign: float) -> torch.Tensor:
    """Joints 4-6 of a spherical wrist with alpha4 = +pi/2, alpha5 = -pi/2: R3_6 Rx(alpha6)^T = Rz4 Ry(-t5) Rz6."""
    r03 = None
    for i in range(3):
        a_i = _rz(theta123[..., i]) @ _rx(dh[i][2], theta123)
        r03 = a_i if r03 is None else r03 @ a_i
    m = r03.transpose(-1, -2) @ rot @ _rx(dh[5][2], theta123).T
    sb = sign * torch.sqrt(m[..., 0, 2] ** 2 + m[..., 1, 2] ** 2)
    b = torch.atan2(sb, m[..., 2, 2])
    a = torch.atan2(sign * m[..., 1, 2], sign * m[..., 0, 2])
    c = torch.atan2(sign * m[..., 2, 1], -sign * m[..., 2, 0])
    return torch.stack([a, -b, c], dim=-1)


def _two_link(r: torch.Tensor, h: torch.Tensor, a2: float, l3: float):
    """Elbow-up planar 2-link solution: returns (shoulder angle, relative elbow angle gamma <= 0, reachable)."""
    c = (r * r + h * h - a2 * a2 - l3 * l3) / (2 * a2 * l3)
    acos_c, ok = _acos_clamped(c)
    gamma = -acos_c
    shoulder = torch.atan2(h, r) - torch.atan2(l3 * torch.sin(gamma), a2 + l3 * torch.cos(gamma))
    return shoulder, gamma, ok


def _ik_puma560(x: torch.Tensor, rot: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    dh = _DH["puma560"]
    d3, a3 = dh[2][0], dh[2][1]
    a2, d4 = dh[1][1], dh[3][0]
    pw = _wrist_centre(x, rot, dh)
    px, py, pz = pw.unbind(-1)
    r2 = px * px + py * py - d3 * d3
    ok_shoulder = r2 >= -64 * torch.finfo(x.dtype).eps
    r = torch.sqrt(r2.clamp(min=0.0))
    theta1 = torch.atan2(py, px) + torch.atan2(torch.full_like(r, d3), r)
    l3, beta = math.hypot(a3, d4), math.atan2(d4, a3)
    theta2, gamma, ok_elbow = _two_link(r, pz, a2, l3)
    theta3 = gamma - beta
    theta123 = torch.stack([theta1, theta2, theta3], dim=-1)
    theta = torch.cat([theta123, _wrist_zyz(theta123, rot, dh, _WRIST_SIGN["puma560"])], dim=-1)
    return theta, ok_shoulder & ok_elbow


def _ik_hp6(x: torch.Tensor, rot: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    dh = _DH["hp6"]
    a1, a2, a3, d4 = dh[0][1], dh[1][1], dh[2][1], dh[3][0]
    pw = _wrist_centre(x, rot, dh)
    px, py, pz = pw.unbind(-1)
    theta1 = torch.atan2(py, px)
    reach = torch.sqrt(px * px + py * py) - a1
    # With alpha2 = -pi the arm plane is mirrored: shoulder angle = -theta2, elbow gamma = theta3 - beta.
    l3, beta = math.hypot(a3, d4), math.atan2(-d4, a3)
    shoulder, gamma, ok = _two_link(reach, pz, a2, l3)
    theta123 = torch.stack([theta1, -shoulder, gamma + beta], dim=-1)
    theta = torch.cat([theta123, _wrist_zyz(theta123, rot, dh, _WRIST_SIGN["hp6"])], dim=-1)
    return theta, ok


IK_SOLVERS = {"planar2r": _ik_planar, "puma560": _ik_puma560, "hp6": _ik_hp6}