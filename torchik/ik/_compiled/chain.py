"""The compiled backend's chain: the arm record (:func:`arm`, from :meth:`torchik.robots.Robot.serial_chain_arrays`),
forward kinematics and the geometric Jacobian, and the joint limits lifted and rejoined (the spec's Siblings)."""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from torchik._numba import njit
from torchik.geometry._kernels import TWO_PI
from torchik.ik.links import chain_links


class Arm(NamedTuple):
    """The chain and its limits as the kernels read them (:func:`arm`, from
    :meth:`torchik.robots.Robot.serial_chain_arrays`)."""

    links: np.ndarray  # [dof + 1, 3, 4]: the fixed transform before each actuated joint's motion, then the tail
    order: np.ndarray  # [dof] int64: the actuated joint moved after links[i]
    prismatic: np.ndarray  # [dof] bool
    lower: np.ndarray  # [dof]
    upper: np.ndarray  # [dof]
    wrap: np.ndarray  # [dof] bool
    colscale: np.ndarray  # [dof]: L for prismatic joints, else 1
    angular: np.ndarray  # [dof] bool: revolute and continuous joints (compared modulo 2π)


def arm(origins: np.ndarray, joint: np.ndarray, axis: np.ndarray, prismatic: np.ndarray, lower, upper, wrap, colscale,
        angular) -> Arm:
    """The kernels' chain from :meth:`torchik.robots.Robot.serial_chain_arrays`: fixed steps multiplied into the
    next joint's origin and each joint frame turned so that its axis is z (:func:`torchik.ik.links.chain_links`)."""
    links, order = chain_links(origins, joint, axis)
    return Arm(links, order, np.asarray(prismatic, dtype=np.bool_), lower, upper, wrap, colscale, angular)


@njit(cache=True, nogil=True)
def forward(theta, links, order, prismatic, rot, pos, zs, ps):
    """Pose (``rot [3, 3]``, ``pos [3]``), each joint's world axis ``zs [dof, 3]`` and origin ``ps [dof, 3]``."""
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = 1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0
    p0, p1, p2 = 0.0, 0.0, 0.0
    dof = order.shape[0]
    for i in range(dof + 1):
        a = links[i]  # the pose times a: rotation columns and translation
        c00 = r00 * a[0, 0] + r01 * a[1, 0] + r02 * a[2, 0]
        c10 = r10 * a[0, 0] + r11 * a[1, 0] + r12 * a[2, 0]
        c20 = r20 * a[0, 0] + r21 * a[1, 0] + r22 * a[2, 0]
        c01 = r00 * a[0, 1] + r01 * a[1, 1] + r02 * a[2, 1]
        c11 = r10 * a[0, 1] + r11 * a[1, 1] + r12 * a[2, 1]
        c21 = r20 * a[0, 1] + r21 * a[1, 1] + r22 * a[2, 1]
        c02 = r00 * a[0, 2] + r01 * a[1, 2] + r02 * a[2, 2]
        c12 = r10 * a[0, 2] + r11 * a[1, 2] + r12 * a[2, 2]
        c22 = r20 * a[0, 2] + r21 * a[1, 2] + r22 * a[2, 2]
        p0, p1, p2 = (r00 * a[0, 3] + r01 * a[1, 3] + r02 * a[2, 3] + p0,
                      r10 * a[0, 3] + r11 * a[1, 3] + r12 * a[2, 3] + p1,
                      r20 * a[0, 3] + r21 * a[1, 3] + r22 * a[2, 3] + p2)
        r02, r12, r22 = c02, c12, c22
        if i == dof:
            r00, r10, r20, r01, r11, r21 = c00, c10, c20, c01, c11, c21
            break
        q = order[i]
        zs[q, 0], zs[q, 1], zs[q, 2] = c02, c12, c22
        ps[q, 0], ps[q, 1], ps[q, 2] = p0, p1, p2
        t = theta[q]
        if prismatic[q]:  # along z
            r00, r10, r20, r01, r11, r21 = c00, c10, c20, c01, c11, c21
            p0, p1, p2 = p0 + t * c02, p1 + t * c12, p2 + t * c22
        else:  # about z: the first two columns turn by t
            c, sn = math.cos(t), math.sin(t)
            r00, r10, r20 = c * c00 + sn * c01, c * c10 + sn * c11, c * c20 + sn * c21
            r01, r11, r21 = c * c01 - sn * c00, c * c11 - sn * c10, c * c21 - sn * c20
    rot[0, 0], rot[0, 1], rot[0, 2] = r00, r01, r02
    rot[1, 0], rot[1, 1], rot[1, 2] = r10, r11, r12
    rot[2, 0], rot[2, 1], rot[2, 2] = r20, r21, r22
    pos[0], pos[1], pos[2] = p0, p1, p2


@njit(cache=True, nogil=True)
def jacobian(pos, zs, ps, prismatic, jac):
    """Geometric Jacobian ``jac [6, dof]``: ``[z × (p_end − p_j); z]`` (revolute), ``[z; 0]`` (prismatic)."""
    for q in range(zs.shape[0]):
        zx, zy, zz = zs[q, 0], zs[q, 1], zs[q, 2]
        if prismatic[q]:
            jac[0, q], jac[1, q], jac[2, q] = zx, zy, zz
            jac[3, q], jac[4, q], jac[5, q] = 0.0, 0.0, 0.0
        else:
            rx, ry, rz = pos[0] - ps[q, 0], pos[1] - ps[q, 1], pos[2] - ps[q, 2]
            jac[0, q] = zy * rz - zz * ry
            jac[1, q] = zz * rx - zx * rz
            jac[2, q] = zx * ry - zy * rx
            jac[3, q], jac[4, q], jac[5, q] = zx, zy, zz


@njit(cache=True, nogil=True)
def _fk_jacobian(theta, arm, pose, jac):
    dof = theta.shape[1]
    rot, pos = np.empty((3, 3)), np.empty(3)
    zs, ps = np.zeros((dof, 3)), np.zeros((dof, 3))
    for b in range(theta.shape[0]):
        forward(theta[b], arm.links, arm.order, arm.prismatic, rot, pos, zs, ps)
        jacobian(pos, zs, ps, arm.prismatic, jac[b])
        pose[b, :3, :3] = rot
        pose[b, :3, 3] = pos
        pose[b, 3, :3] = 0.0
        pose[b, 3, 3] = 1.0


def fk_jacobian(theta, arm: Arm) -> tuple[np.ndarray, np.ndarray]:
    """Compiled forward kinematics: pose ``[B, 4, 4]`` and geometric Jacobian ``[B, 6, dof]`` (for tests)."""
    theta = np.ascontiguousarray(theta, dtype=np.float64)
    pose = np.empty((theta.shape[0], 4, 4))
    jac = np.empty((theta.shape[0], 6, theta.shape[1]))
    _fk_jacobian(theta, arm, pose, jac)
    return pose, jac


@njit(cache=True, nogil=True)
def into_limits(theta, arm):
    """:func:`torchik.ik._torch.into_limits` of ``theta [dof]`` in place: revolute joints outside their limits moved by
    −2π, else +2π, where that lands inside."""
    for q in range(theta.shape[0]):
        if arm.angular[q] and not arm.wrap[q]:
            t = theta[q]
            lo, hi = arm.lower[q], arm.upper[q]
            if not (lo <= t <= hi):
                if lo <= t - TWO_PI <= hi:
                    theta[q] = t - TWO_PI
                elif lo <= t + TWO_PI <= hi:
                    theta[q] = t + TWO_PI


def lifted(arm: Arm) -> Arm:
    """:func:`torchik.ik._torch.lifted`: ``arm`` with each revolute joint wrapped into (−π, π] instead of
    clipped."""
    rev = arm.angular & ~arm.wrap
    return arm._replace(lower=np.where(rev, -math.pi, arm.lower), upper=np.where(rev, math.pi, arm.upper),
                        wrap=arm.wrap | rev)
