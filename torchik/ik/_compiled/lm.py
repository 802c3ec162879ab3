"""The compiled backend's refinement: the specification's error and its bounded Levenberg-Marquardt step, and
:func:`refine_serial`, every seed refined on its own."""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from torchik._numba import njit
from torchik.geometry._kernels import axis_error, axis_rows, pose_error, project, rotation_mode, to_target_frame
from torchik.ik._compiled.chain import forward, jacobian


class Params(NamedTuple):
    """The LM's and the seed order's scalars (see :class:`torchik.ik.spec.IKSettings`); tolerances squared."""

    max_iter: int
    tol2: float
    rot_tol2: float
    damping: float
    error_damping: float
    stall_window: int
    stall_factor: float
    length: float
    top_seeds: int
    max_seeds: int
    sibling_sources: int
    all_seeds: int
    fail_streak: int
    branches: int  # resolved from the sibling table (:func:`torchik.ik.tables.branch_count`)
    twin_radius: float
    wrist_flips: bool
    decouple: bool
    set_branches: int  # the setting itself (0: resolved from the table): the cap of the decoupled seeds


@njit(cache=True, nogil=True)
def scaled_error(goal, rot, pos, mask, partial, inv_length, err, err2, tmp):
    """The specification's error ``err [6]`` (scaled; where ``partial``, in the target frame, masked, the swing or
    twist of :func:`torchik.geometry.partial_error`) and its column view ``err2 [6, 1]`` (same memory)."""
    pose_error(goal, rot, pos, err)
    for i in range(3):
        err[i] *= inv_length
    if partial:
        to_target_frame(goal, mask, err2, tmp)
        mode, axis = rotation_mode(mask)
        if mode != 0:
            axis_error(goal, rot, mode, axis, mask, err)


@njit(cache=True, nogil=True)
def squares(err, length):
    """The squared position (m²) and rotation errors of a scaled error ``err [6]``."""
    ep2 = (err[0] * err[0] + err[1] * err[1] + err[2] * err[2]) * length * length
    er2 = err[3] * err[3] + err[4] * err[4] + err[5] * err[5]
    return ep2, er2


class Work(NamedTuple):
    """One thread's scratch for :func:`lm` (allocated once per kernel call by :func:`workspace`)."""

    rot: np.ndarray
    pos: np.ndarray
    zs: np.ndarray
    ps: np.ndarray
    jac: np.ndarray
    err: np.ndarray
    err2: np.ndarray
    gram: np.ndarray
    x: np.ndarray
    dq: np.ndarray
    tmp3: np.ndarray
    history: np.ndarray
    last: np.ndarray  # [2]: the squared position (m²) and rotation errors at the last pose evaluated
    inv: np.ndarray  # [6]: the Cholesky factor's inverse diagonal
    rows: np.ndarray  # [6]: a swinging or twisting target's mask with its rotation entries 1 (its Jacobian's frame)


@njit(cache=True, nogil=True)
def workspace(dof, max_iter):
    """A :class:`Work` for an arm of ``dof`` joints and at most ``max_iter`` steps."""
    err2 = np.empty((6, 1))
    return Work(
        np.empty((3, 3)), np.empty(3), np.zeros((dof, 3)), np.zeros((dof, 3)), np.empty((6, dof)),
        err2[:, 0], err2, np.empty((6, 6)), np.empty(6), np.empty(dof), np.empty(3), np.empty(max_iter + 1), np.empty(2),
        np.empty(6), np.empty(6),
    )


@njit(cache=True, nogil=True)
def lm(theta, goal, mask, partial, arm, params, work, stall):
    """Bounded LM of the specification from ``theta`` (in place). Steps taken if converged, else ``-1 − steps``."""
    rot, pos, zs, ps, jac, err, err2, gram, x, dq = (
        work.rot, work.pos, work.zs, work.ps, work.jac, work.err, work.err2, work.gram, work.x, work.dq
    )
    history = work.history
    dof = theta.shape[0]
    inv_length = 1.0 / params.length
    window = params.stall_window
    mode, axis = rotation_mode(mask) if partial else (0, 0)
    if mode != 0:
        for i in range(6):
            work.rows[i] = mask[i] if i < 3 else 1.0
    for it in range(params.max_iter + 1):
        forward(theta, arm.links, arm.order, arm.prismatic, rot, pos, zs, ps)
        scaled_error(goal, rot, pos, mask, partial, inv_length, err, err2, work.tmp3)
        ep2, er2 = squares(err, params.length)
        work.last[0], work.last[1] = ep2, er2
        if ep2 <= params.tol2 and er2 <= params.rot_tol2:
            return it
        if it == params.max_iter:
            return -1 - it
        s = 0.0
        for i in range(6):
            s += err[i] * err[i]
        history[it] = s
        if stall and it > window:
            old, recent = np.inf, np.inf
            for k in range(it + 1):
                if k <= it - window:
                    old = min(old, history[k])
                else:
                    recent = min(recent, history[k])
            if recent > params.stall_factor * old:
                return -1 - it
        lam = params.error_damping * s + params.damping
        jacobian(pos, zs, ps, arm.prismatic, jac)
        for q in range(dof):
            c = arm.colscale[q]
            cl = inv_length * c
            jac[0, q] *= cl
            jac[1, q] *= cl
            jac[2, q] *= cl
            if c != 1.0:
                jac[3, q] *= c
                jac[4, q] *= c
                jac[5, q] *= c
        if mode != 0:
            to_target_frame(goal, work.rows, jac, work.tmp3)
            axis_rows(goal, rot, mode, axis, mask, jac)
        elif partial:
            to_target_frame(goal, mask, jac, work.tmp3)
        for i in range(6):
            for j in range(i + 1):
                gram[i, j] = 0.0
            gram[i, i] = lam
        for q in range(dof):
            j0, j1, j2, j3, j4, j5 = jac[0, q], jac[1, q], jac[2, q], jac[3, q], jac[4, q], jac[5, q]
            gram[0, 0] += j0 * j0
            gram[1, 0] += j1 * j0
            gram[1, 1] += j1 * j1
            gram[2, 0] += j2 * j0
            gram[2, 1] += j2 * j1
            gram[2, 2] += j2 * j2
            gram[3, 0] += j3 * j0
            gram[3, 1] += j3 * j1
            gram[3, 2] += j3 * j2
            gram[3, 3] += j3 * j3
            gram[4, 0] += j4 * j0
            gram[4, 1] += j4 * j1
            gram[4, 2] += j4 * j2
            gram[4, 3] += j4 * j3
            gram[4, 4] += j4 * j4
            gram[5, 0] += j5 * j0
            gram[5, 1] += j5 * j1
            gram[5, 2] += j5 * j2
            gram[5, 3] += j5 * j3
            gram[5, 4] += j5 * j4
            gram[5, 5] += j5 * j5
        inv = work.inv
        for j in range(6):  # Cholesky G = L Lᵀ in the lower triangle (1 / L_jj in inv), then L y = e, Lᵀ x = y
            d = gram[j, j]
            for k in range(j):
                d -= gram[j, k] * gram[j, k]
            if not d > 0.0:
                return -1 - it
            d = 1.0 / math.sqrt(d)
            inv[j] = d
            for i in range(j + 1, 6):
                acc = gram[i, j]
                for k in range(j):
                    acc -= gram[i, k] * gram[j, k]
                gram[i, j] = acc * d
        for i in range(6):
            acc = err[i]
            for k in range(i):
                acc -= gram[i, k] * x[k]
            x[i] = acc * inv[i]
        for i in range(5, -1, -1):
            acc = x[i]
            for k in range(i + 1, 6):
                acc -= gram[k, i] * x[k]
            x[i] = acc * inv[i]
        finite = True
        for q in range(dof):
            step = 0.0
            for i in range(6):
                step += jac[i, q] * x[i]
            dq[q] = step * arm.colscale[q]
            finite = finite and math.isfinite(dq[q])
        if not finite:
            return -1 - it
        for q in range(dof):
            theta[q] += dq[q]
        project(theta, arm.lower, arm.upper, arm.wrap)
    return -1 - params.max_iter


@njit(cache=True, nogil=True)
def final_error(theta, goal, mask, partial, arm, params, work):
    """Constrained position error (m) and rotation error (rad) of ``theta``."""
    forward(theta, arm.links, arm.order, arm.prismatic, work.rot, work.pos, work.zs, work.ps)
    scaled_error(goal, work.rot, work.pos, mask, partial, 1.0 / params.length, work.err, work.err2, work.tmp3)
    ep2, er2 = squares(work.err, params.length)
    return math.sqrt(ep2), math.sqrt(er2)


@njit(cache=True, nogil=True)
def _refine_one(b, seeds, use, goals, masks, partials, arm, params, stall, out, ok, steps, pos_err, rot_err):
    goal, mask, partial = goals[b], masks[b], partials[b]
    dof = seeds.shape[2]
    work = workspace(dof, params.max_iter)
    reachable = goal[0, 3] * goal[0, 3] + goal[1, 3] * goal[1, 3] + goal[2, 3] * goal[2, 3] <= params.length ** 2
    for m in range(seeds.shape[1]):
        theta = out[b, m]
        theta[:] = seeds[b, m]
        project(theta, arm.lower, arm.upper, arm.wrap)
        if reachable and use[b, m]:
            s = lm(theta, goal, mask, partial, arm, params, work, stall)
            ok[b, m] = s >= 0
            steps[b, m] = s if s >= 0 else -1 - s
        else:
            ok[b, m] = False
            steps[b, m] = 0
        pos_err[b, m], rot_err[b, m] = final_error(theta, goal, mask, partial, arm, params, work)


@njit(cache=True, nogil=True)
def refine_serial(seeds, use, goals, masks, partials, arm, params, stall, out, ok, steps, pos_err, rot_err):
    """Every seed ``seeds [B, M, dof]`` refined on its own, target after target (see
    :func:`torchik.ik._compiled.refine`)."""
    for b in range(seeds.shape[0]):
        _refine_one(b, seeds, use, goals, masks, partials, arm, params, stall, out, ok, steps, pos_err, rot_err)
