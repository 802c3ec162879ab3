"""The pose solvers' chain record: :meth:`torchik.robots.Robot.serial_chain_arrays` with fixed steps multiplied into
the next joint and each joint frame turned so that its axis is z (read by the compiled kernels'
:class:`~torchik.ik._compiled.chain.Arm` and by :mod:`torchik.ik.decoupled`)."""

from __future__ import annotations

import numpy as np

__all__ = ["chain_links"]


def _z_frame(k: np.ndarray) -> np.ndarray:
    """A rotation ``A [3, 3]`` with ``A e_z = k`` (a signed permutation when ``k`` is a coordinate axis)."""
    helper = np.eye(3)[int(np.argmin(np.abs(k)))]  # the coordinate axis least aligned with k
    u = np.cross(helper, k)
    u /= np.linalg.norm(u)
    if np.abs(k).max() == 1.0:  # exact for the axes URDFs use: u, v, k coordinate axes up to sign
        u = np.round(u)
    return np.stack([u, np.cross(k, u), k], axis=1)


def chain_links(origins: np.ndarray, joint: np.ndarray, axis: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The chain of :meth:`torchik.robots.Robot.serial_chain_arrays` with fixed steps multiplied into the next joint's
    origin and each joint frame turned so that its axis is z: ``(links [dof + 1, 3, 4], order [dof])``.

    With ``A e_z = k``, a rotation (translation) about (along) ``k`` is ``A Rz(q) Aᵀ`` (``A Tz(q) Aᵀ``), so
    ``links[i] = A_{i−1}ᵀ · (steps from joint i − 1 to joint i) · A_i`` and the pose is
    ``links[0] M_0(q) links[1] ... M_{dof−1}(q) links[dof]`` with ``M`` a rotation about or a translation along z;
    ``order[i]`` is the actuated joint that ``M_i`` moves.
    """
    dof = axis.shape[0]
    links = np.empty((dof + 1, 3, 4))
    order = np.empty(dof, dtype=np.int64)
    carry = np.eye(4)
    i = 0
    for s in range(origins.shape[0]):
        carry = carry @ origins[s]
        q = int(joint[s])
        if q >= 0:
            k = np.asarray(axis[q], dtype=np.float64)
            frame = np.eye(4)
            frame[:3, :3] = _z_frame(k / np.linalg.norm(k))
            links[i], order[i] = (carry @ frame)[:3], q
            carry = frame.T
            i += 1
    links[dof] = carry[:3]
    if i != dof:
        raise ValueError(f"the chain moves {i} joints, expected {dof}")
    return links, order
