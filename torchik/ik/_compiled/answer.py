"""The compiled backend's ``solve``: each target's seeds in order, the first that converges answers."""

from __future__ import annotations

import numpy as np

from torchik._numba import njit
from torchik.geometry._kernels import project
from torchik.ik._compiled.lm import final_error, lm, workspace
from torchik.ik._compiled.seeds import prepare, seed


@njit(cache=True, nogil=True)
def _solve_one(b, goals, masks, partials, tables, arm, params, out, ok, nearest, iters, seeds, pos_err, rot_err):
    goal, mask, partial = goals[b], masks[b], partials[b]
    dof = tables.theta.shape[1]
    nq = tables.cols.shape[1]
    top = min(params.top_seeds, nq)
    feat = np.empty(9)
    errs = np.empty((top, 6))
    order = np.empty(top, dtype=np.int64)
    near, nearest[b] = prepare(goal, mask, partial, tables, params, feat, errs, order)
    work = workspace(dof, params.max_iter)
    theta = np.empty(dof)
    rank = np.empty(0, dtype=np.int64)
    total = min(params.max_seeds, nq) + tables.restarts.shape[0]
    ok[b] = False
    iters[b] = 0
    seeds[b] = 0
    reachable = goal[0, 3] * goal[0, 3] + goal[1, 3] * goal[1, 3] + goal[2, 3] * goal[2, 3] <= params.length ** 2
    for attempt in range(total):
        rank = seed(attempt, goal, mask, partial, tables, params, feat, near, errs, order, rank, theta)
        project(theta, arm.lower, arm.upper, arm.wrap)
        if attempt == 0:
            out[b] = theta
            if not reachable:
                break
        steps = lm(theta, goal, mask, partial, arm, params, work, True)
        seeds[b] += 1
        iters[b] += steps if steps >= 0 else -1 - steps
        if steps >= 0 or attempt == 0:
            out[b] = theta
        if steps >= 0:
            ok[b] = True
            break
    pos_err[b], rot_err[b] = final_error(out[b], goal, mask, partial, arm, params, work)


@njit(cache=True, nogil=True)
def solve_serial(goals, masks, partials, tables, arm, params, out, ok, nearest, iters, seeds, pos_err, rot_err):
    """``solve`` of every target of ``goals [B, 4, 4]``, one after the other (see
    :func:`torchik.ik._compiled.solve`)."""
    for b in range(goals.shape[0]):
        _solve_one(b, goals, masks, partials, tables, arm, params, out, ok, nearest, iters, seeds, pos_err, rot_err)
