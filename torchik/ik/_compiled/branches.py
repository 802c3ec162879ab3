"""The compiled backend's ``solve_all`` (the spec's solve_all): the decoupled seeds where the arm has them, the
sources' siblings matched to the answers found, the unmatched ones, the twins of the answers near a fold, their wrist
flips and the first ordinary seeds refined with the limits lifted, the search's stopping rules."""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from torchik._numba import njit
from torchik.geometry._kernels import close, project, wrap
from torchik.ik._compiled.chain import forward, into_limits, jacobian
from torchik.ik._compiled.lm import lm, scaled_error, workspace
from torchik.ik._compiled.seeds import nearest_distance, prepare, seed
from torchik.ik._compiled.decoupled import decoupled
from torchik.ik.decoupled import SEEDS


@njit(cache=True, nogil=True)
def _match(cand, found, nfound, sibling, sibling_ok, arm, claimed, gap, cols, best, arg):
    """Claim the siblings matched to the answers found: the closest (answer, sibling) pair first (squared joint
    distance, modulo 2π for angular joints, prismatic ones in reaches), then the closest of the rest, each answer and
    each valid sibling once (ties: the lower answer, then the lower sibling). ``best``/``arg [M]``: each answer's
    closest sibling still free."""
    angular, scale = arm.angular, arm.colscale
    nv = 0
    for j in range(sibling.shape[0]):
        claimed[j] = False
        if sibling_ok[j]:
            cols[nv] = j
            nv += 1
    dof = sibling.shape[1]
    for f in range(nfound):
        a = cand[found[f]]
        low, at = np.inf, -1
        for v in range(nv):
            z = sibling[cols[v]]
            acc = 0.0
            for q in range(dof):
                d = a[q] - z[q]
                d = wrap(d, math.pi) if angular[q] else d / scale[q]
                acc += d * d
            gap[f, v] = acc
            if acc < low:
                low, at = acc, v
        best[f], arg[f] = low, at
    for _ in range(min(nfound, nv)):
        low, bf = np.inf, -1
        for f in range(nfound):
            if best[f] < low:
                low, bf = best[f], f
        if bf < 0:
            return
        bv = arg[bf]
        claimed[cols[bv]] = True
        best[bf] = np.inf
        for f in range(nfound):
            gap[f, bv] = np.inf
        for f in range(nfound):  # the answers whose closest free sibling that was
            if arg[f] == bv and best[f] < np.inf:
                low, at = np.inf, -1
                for v in range(nv):
                    if gap[f, v] < low:
                        low, at = gap[f, v], v
                best[f], arg[f] = low, at


@njit(cache=True, nogil=True)
def _refine_all(theta, goal, mask, partial, arm, free, params, work, skip, separation, m, later, cand, found, tally,
                sol, sol_ok, sol_steps, sol_pos, sol_rot):
    """One seed of ``solve_all`` (``theta``, row ``m`` of ``cand``): skipped near an answer found, else LM with the
    limits lifted and moved into the limits. A converged answer distinct from those found, inside or not, is appended
    to ``found``; one inside the limits is also the next solution (``sol*``). ``tally``: distinct answers found, seeds
    refined, solutions kept, the consecutive failures of ``later`` seeds (those after the first source, of a full-pose
    target) and the LM steps taken."""
    nfound = tally[0]
    for j in range(nfound):
        if close(theta, cand[found[j]], arm.angular, skip):
            return
    tally[1] += 1
    s = lm(theta, goal, mask, partial, free, params, work, True)
    tally[4] += s if s >= 0 else -1 - s
    if s < 0:
        tally[3] += later
        return
    if later:
        tally[3] = 0
    into_limits(theta, arm)
    for j in range(nfound):
        if close(theta, cand[found[j]], arm.angular, separation):
            return
    found[nfound] = m
    tally[0] += 1
    for q in range(theta.shape[0]):
        if not arm.lower[q] <= theta[q] <= arm.upper[q]:
            return
    k = tally[2]
    for q in range(theta.shape[0]):
        sol[k, q] = theta[q]
    sol_ok[k] = True
    sol_steps[k] = s
    # the errors of the last pose evaluated: θ moved by 2π is the same pose
    sol_pos[k], sol_rot[k] = math.sqrt(work.last[0]), math.sqrt(work.last[1])
    tally[2] += 1


TWIN_STEP = 1e-3
"""ε of the twin seeds' second difference (scaled joint units; see the spec's solve_all)."""


@njit(cache=True, nogil=True)
def twin_seed(theta, goal, arm, params, work, out):
    """The twin seed of an answer ``theta`` (the spec's solve_all, Twins) into ``out``; whether it is to be tried.

    With the LM's scaled Jacobian ``J`` (positions over ``L``, prismatic columns times ``L``), ``v`` the unit
    eigenvector of ``JᵀJ``'s least eigenvalue ``σ²``, ``u = J v / σ`` and ``w = colscale · v``, the second
    difference ``h = −(e(θ + εw) + e(θ − εw) − 2 e(θ)) / ε²`` of the scaled error ``e`` estimates the pose's curvature
    along ``w``; the other solution of ``σ δ + ½ δ² (u · h) = 0`` is ``δ = −2σ / (u · h)``, and the seed
    ``θ + δ w`` is tried when ``|δ| <= twin_radius``."""
    dof = theta.shape[0]
    inv_length = 1.0 / params.length
    rot, pos, zs, ps, jac, err = work.rot, work.pos, work.zs, work.ps, work.jac, work.err
    forward(theta, arm.links, arm.order, arm.prismatic, rot, pos, zs, ps)
    jacobian(pos, zs, ps, arm.prismatic, jac)
    for q in range(dof):
        c = arm.colscale[q]
        for i in range(6):
            jac[i, q] *= c * inv_length if i < 3 else c
    gram = np.empty((dof, dof))
    for a in range(dof):
        for b in range(dof):
            acc = 0.0
            for i in range(6):
                acc += jac[i, a] * jac[i, b]
            gram[a, b] = acc
    values, vectors = np.linalg.eigh(gram)
    sigma = math.sqrt(max(values[0], 0.0))
    if not sigma > 0.0:
        return False
    mask = np.ones(6)
    h = np.zeros(6)
    scaled_error(goal, rot, pos, mask, False, inv_length, err, work.err2, work.tmp3)  # at θ: within the tolerances
    for i in range(6):
        h[i] = 2.0 * err[i] / (TWIN_STEP * TWIN_STEP)
    for sign in (1.0, -1.0):
        for q in range(dof):
            out[q] = theta[q] + sign * TWIN_STEP * arm.colscale[q] * vectors[q, 0]
        forward(out, arm.links, arm.order, arm.prismatic, rot, pos, zs, ps)
        scaled_error(goal, rot, pos, mask, False, inv_length, err, work.err2, work.tmp3)
        for i in range(6):
            h[i] -= err[i] / (TWIN_STEP * TWIN_STEP)
    uh = 0.0
    for i in range(6):
        ui = 0.0
        for q in range(dof):
            ui += jac[i, q] * vectors[q, 0]
        uh += ui / sigma * h[i]
    if not abs(uh) * params.twin_radius >= 2.0 * sigma:
        return False
    delta = -2.0 * sigma / uh
    for q in range(dof):
        out[q] = theta[q] + delta * arm.colscale[q] * vectors[q, 0]
    return True


@njit(cache=True, nogil=True)
def flips(params, arm, partial, dof):
    """Whether ``solve_all`` seeds the wrist flips (the spec's solve_all, Flips): a full-pose target of an arm of 3 to
    6 joints whose last three are angular, with ``wrist_flips`` on."""
    return (params.wrist_flips and not partial and 3 <= dof <= 6 and arm.angular[dof - 3] and arm.angular[dof - 2]
            and arm.angular[dof - 1])


@njit(cache=True, nogil=True)
def flipped(theta, out):
    """``theta`` with its wrist flipped into ``out``: the last three joints ``(a + π, −b, c + π)``, the other
    solution of a wrist whose last three axes meet at right angles in one point (a seed near it otherwise)."""
    dof = theta.shape[0]
    for q in range(dof):
        out[q] = theta[q]
    out[dof - 3] += math.pi
    out[dof - 2] = -out[dof - 2]
    out[dof - 1] += math.pi


@njit(cache=True, nogil=True)
def _searching(tally, limit, cap, params):
    """Whether ``solve_all`` goes on: fewer than ``limit`` solutions kept, fewer than ``cap`` answers found (0: no
    cap) and, while the answers found are even in number, fewer than ``fail_streak`` later seeds failed in a row."""
    return (tally[2] < limit and (cap == 0 or tally[0] < cap)
            and (params.fail_streak == 0 or tally[3] < params.fail_streak or tally[0] % 2 == 1))


class _AllWork(NamedTuple):
    """``solve_all``'s scratch for one target, reused across the targets of one thread."""

    feat: np.ndarray  # [9]
    errs: np.ndarray  # [top, 6]
    order: np.ndarray  # [top]
    cand: np.ndarray  # [M, dof]: the seeds refined, by slot
    found: np.ndarray  # [M]: the rows of cand holding the distinct answers
    claimed: np.ndarray  # [S]
    gap: np.ndarray  # [M, S]
    cols: np.ndarray  # [S]
    best: np.ndarray  # [M]
    arg: np.ndarray  # [M]
    tally: np.ndarray  # [5]
    dok: np.ndarray  # [SEEDS]: the decoupled seeds written


@njit(cache=True, nogil=True)
def _all_work(tables, params, total):
    dof = tables.theta.shape[1]
    top = min(params.top_seeds, tables.cols.shape[1])
    slots = tables.sibling.shape[1]
    return _AllWork(np.empty(9), np.empty((top, 6)), np.empty(top, dtype=np.int64), np.empty((total, dof)),
                    np.empty(total, dtype=np.int64), np.zeros(slots, dtype=np.bool_), np.empty((total, slots)),
                    np.empty(slots, dtype=np.int64), np.empty(total), np.empty(total, dtype=np.int64),
                    np.zeros(5, dtype=np.int64), np.zeros(SEEDS, dtype=np.bool_))


@njit(cache=True, nogil=True)
def _all_one(b, goals, masks, partials, tables, arm, free, params, skip, separation, limit, aw, work, sol, sol_ok,
             sol_steps, sol_pos, sol_rot, used, spent, nearest, dec):
    """``solve_all`` of target ``b`` (the spec's solve_all): its first ``limit`` solutions in the order found into
    ``sol[b] [limit, dof]`` with ``sol_ok``, their steps and errors, the number of seeds refined and the LM steps
    spent on them."""
    goal, mask, partial = goals[b], masks[b], partials[b]
    dof = tables.theta.shape[1]
    top = min(params.top_seeds, tables.cols.shape[1])
    decoupling = params.decouple and dec.kind != 0 and not partial  # closed-form seeds first
    closed = decoupling and dec.exact  # ... that end the search
    if closed:  # no candidates to order
        near, nearest[b] = np.empty(0, dtype=np.int64), nearest_distance(goal, mask, tables, params, aw.feat)
    else:
        near, nearest[b] = prepare(goal, mask, partial, tables, params, aw.feat, aw.errs, aw.order)
    slots = tables.sibling.shape[1]
    sources = min(params.sibling_sources, top)
    cand, found, claimed, tally = aw.cand, aw.found, aw.claimed, aw.tally
    for i in range(5):
        tally[i] = 0
    if not goal[0, 3] * goal[0, 3] + goal[1, 3] * goal[1, 3] + goal[2, 3] * goal[2, 3] <= params.length ** 2:
        return  # unreachable: nothing refined
    out_b, ok_b, steps_b, pos_b, rot_b = sol[b], sol_ok[b], sol_steps[b], sol_pos[b], sol_rot[b]
    cap = 0 if partial else params.branches  # a partial target has a continuum of solutions, not branches
    base = 0
    if decoupling:
        n = decoupled(goal, arm.links, arm.order, dec, cand[:SEEDS], aw.dok)
        for j in range(n):  # only a set cap: the count of a table's siblings can fall short of the pose's answers
            if not _searching(tally, limit, params.set_branches, params):
                break
            project(cand[j], free.lower, free.upper, free.wrap)  # wrapped: a joint at 0 steps stays as seeded
            _refine_all(cand[j], goal, mask, partial, arm, free, params, work, -1.0, separation, j, False, cand,
                        found, tally, out_b, ok_b, steps_b, pos_b, rot_b)  # never skipped: two may lie close
        base = SEEDS
        if closed:  # every solution of the pose: nothing else to search
            used[b], spent[b] = tally[1], tally[4]
            return
    for c in range(sources):
        if not _searching(tally, limit, cap, params):
            break
        k = near[c]
        if c > 0:
            _match(cand, found, tally[0], tables.sibling[k], tables.sibling_ok[k], arm, claimed, aw.gap, aw.cols,
                   aw.best, aw.arg)
        for j in range(slots):
            if not tables.sibling_ok[k, j] or (c > 0 and claimed[j]):
                continue
            if not _searching(tally, limit, cap, params):
                break
            m = base + c * slots + j
            theta = cand[m]
            for q in range(dof):
                theta[q] = tables.sibling[k, j, q]
            _refine_all(theta, goal, mask, partial, arm, free, params, work, skip, separation, m,
                        c > 0 and not partial, cand, found, tally, out_b, ok_b, steps_b, pos_b, rot_b)
    m = base + sources * slots
    if params.twin_radius > 0.0 and not partial and dof <= 6:  # twins: a redundant arm has no isolated answers
        for f in range(min(tally[0], slots)):
            if not _searching(tally, limit, cap, params):
                break
            theta = cand[m + f]
            if twin_seed(cand[found[f]], goal, free, params, work, theta):
                _refine_all(theta, goal, mask, partial, arm, free, params, work, -1.0, separation, m + f, True, cand,
                            found, tally, out_b, ok_b, steps_b, pos_b, rot_b)
        m += slots
    if flips(params, arm, partial, dof):  # each answer's wrist flipped
        for f in range(min(tally[0], slots)):
            if not _searching(tally, limit, cap, params):
                break
            theta = cand[m + f]
            flipped(cand[found[f]], theta)
            project(theta, free.lower, free.upper, free.wrap)  # a + π may lie past a continuous joint's window
            _refine_all(theta, goal, mask, partial, arm, free, params, work, skip, separation, m + f, True, cand,
                        found, tally, out_b, ok_b, steps_b, pos_b, rot_b)
        m += slots
    rank = np.empty(0, dtype=np.int64)
    for attempt in range(params.all_seeds):
        if not _searching(tally, limit, cap, params):
            break
        theta = cand[m]
        rank = seed(attempt, goal, mask, partial, tables, params, aw.feat, near, aw.errs, aw.order, rank, theta)
        project(theta, arm.lower, arm.upper, arm.wrap)
        _refine_all(theta, goal, mask, partial, arm, free, params, work, skip, separation, m, not partial, cand,
                    found, tally, out_b, ok_b, steps_b, pos_b, rot_b)
        m += 1
    used[b], spent[b] = tally[1], tally[4]


@njit(cache=True, nogil=True)
def all_serial(goals, masks, partials, tables, arm, free, params, skip, separation, limit, total, sol, sol_ok,
               sol_steps, sol_pos, sol_rot, used, spent, nearest, dec):
    """``solve_all`` of every target of ``goals [B, 4, 4]``, one after the other (see
    :func:`torchik.ik._compiled.solve_all`)."""
    aw = _all_work(tables, params, total)
    work = workspace(tables.theta.shape[1], params.max_iter)
    for b in range(goals.shape[0]):
        _all_one(b, goals, masks, partials, tables, arm, free, params, skip, separation, limit, aw, work, sol, sol_ok,
                 sol_steps, sol_pos, sol_rot, used, spent, nearest, dec)
