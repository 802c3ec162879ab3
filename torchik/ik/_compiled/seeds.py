"""The compiled backend's seed order (the spec's Seed order): the nearest prototypes by the groups' triangle
bound, their correction order and the seeds themselves."""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from torchik._numba import njit
from torchik.geometry._kernels import SWING, TWIST, from_target_frame, pose_feature, rotation_mode
from torchik.ik._compiled.lm import scaled_error

FULL, POSITION = -1, -2
"""Codes of :func:`_feature_kind` besides a swing's axis (0-2)."""


class Tables(NamedTuple):
    """Seed tables (:func:`torchik.ik.tables.seed_tables`), prototypes in group order, features as columns."""

    cols: np.ndarray  # [9, Q]
    theta: np.ndarray  # [Q, dof]
    pose: np.ndarray  # [Q, 3, 4]
    rank_map: np.ndarray  # [Q, dof, 6]
    seed_map: np.ndarray  # [Q, dof, 6]
    centres: np.ndarray  # [9, G]
    radius: np.ndarray  # [G]
    start: np.ndarray  # [G + 1]
    largest: int
    restarts: np.ndarray  # [R, dof]
    sibling: np.ndarray  # [Q, S, dof]
    sibling_ok: np.ndarray  # [Q, S] bool


@njit(cache=True, nogil=True)
def _distances2(feat, cols, nf, lo, hi, out):
    """``out[i − lo] = Σ_{f < nf} (feat_f − cols[f, i])²`` for ``lo <= i < hi``."""
    for i in range(hi - lo):
        out[i] = 0.0
    for f in range(nf):
        x = feat[f]
        row = cols[f]
        for i in range(hi - lo):
            t = x - row[lo + i]
            out[i] += t * t


@njit(cache=True, nogil=True)
def _swing_distance(feat, tables, kind, length, i, limit):
    """Prototype ``i``'s squared distance from ``feat`` for a swing about axis ``kind``: the axis part ``|feat[3:6] −
    L r_k|²`` (the tool z axis from the stored poses: it is no feature column), then the position part, which is
    skipped (``inf``) where the axis part alone exceeds ``limit``."""
    d = 0.0
    for r in range(3):
        t = feat[3 + r] - (tables.cols[3 + 3 * kind + r, i] if kind < 2 else length * tables.pose[i, r, 2])
        d += t * t
    if d > limit:
        return np.inf
    for f in range(3):
        t = feat[f] - tables.cols[f, i]
        d += t * t
    return d


@njit(cache=True, nogil=True)
def _feature_distances(feat, tables, kind, length, lo, hi, out):
    """:func:`_distances2` over what a target of :func:`_feature_kind` ``kind`` compares (the torch backend's
    ``features``): the 9-D feature, the position, or for a swing about axis ``k`` its axis ``length · r_k``
    (``feat[3:6]``) and position (:func:`_swing_distance`)."""
    if kind == FULL or kind == POSITION:
        _distances2(feat, tables.cols, 9 if kind == FULL else 3, lo, hi, out)
        return
    for i in range(hi - lo):
        out[i] = _swing_distance(feat, tables, kind, length, lo + i, np.inf)


@njit(cache=True, nogil=True)
def _insert(near, near_d, filled, i, d):
    """Insert prototype ``i`` at distance ``d`` into the sorted top list (ties: lower index first)."""
    top = near.shape[0]
    if filled == top and not (d < near_d[top - 1] or (d == near_d[top - 1] and i < near[top - 1])):
        return filled
    j = filled if filled < top else top - 1
    while j > 0 and (near_d[j - 1] > d or (near_d[j - 1] == d and near[j - 1] > i)):
        near[j], near_d[j] = near[j - 1], near_d[j - 1]
        j -= 1
    near[j], near_d[j] = i, d
    return filled + 1 if filled < top else filled


@njit(cache=True, nogil=True)
def _nearest_swing(feat, tables, kind, length, near, near_d):
    """:func:`_nearest` for a swing about axis ``kind``: every prototype, its position part skipped where the axis part
    alone already exceeds the current k-th distance (:func:`_swing_distance`)."""
    top = near.shape[0]
    filled = 0
    for i in range(tables.cols.shape[1]):
        d = _swing_distance(feat, tables, kind, length, i, near_d[top - 1] if filled == top else np.inf)
        if d < np.inf:
            filled = _insert(near, near_d, filled, i, d)


@njit(cache=True, nogil=True)
def _nearest(feat, tables, kind, length, near, near_d, scratch):
    """The ``near.shape[0]`` nearest prototypes (exact; ties to the lower index), nearest first.

    Full 9-D features use the groups: a group is skipped when its triangle-inequality bound
    ``(|x − centre| − radius)²`` exceeds the current k-th distance (the group of smallest bound is scanned first).
    Position-only queries scan the position columns, swing queries every prototype (:func:`_nearest_swing`).
    """
    top = near.shape[0]
    cols = tables.cols
    filled = 0
    if kind >= 0:
        _nearest_swing(feat, tables, kind, length, near, near_d)
        return
    if kind == POSITION:
        q = cols.shape[1]
        for lo in range(0, q, scratch.shape[0]):
            hi = min(q, lo + scratch.shape[0])
            _distances2(feat, cols, 3, lo, hi, scratch)
            for i in range(lo, hi):
                filled = _insert(near, near_d, filled, i, scratch[i - lo])
        return
    ng = tables.centres.shape[1]
    bound = np.empty(ng)
    _distances2(feat, tables.centres, 9, 0, ng, bound)
    first, first_bound = 0, np.inf
    for g in range(ng):
        lb = math.sqrt(bound[g]) - tables.radius[g]
        bound[g] = lb * lb if lb > 0.0 else 0.0
        if bound[g] < first_bound:
            first, first_bound = g, bound[g]
    for gi in range(-1, ng):
        g = first if gi < 0 else gi
        if gi == first or (filled == top and bound[g] > near_d[top - 1] * (1.0 + 1e-9)):
            continue
        lo, hi = tables.start[g], tables.start[g + 1]
        _distances2(feat, cols, 9, lo, hi, scratch)
        for i in range(lo, hi):
            filled = _insert(near, near_d, filled, i, scratch[i - lo])


@njit(cache=True, nogil=True)
def _proto_error(goal, tables, k, mask, partial, inv_length, err, err2, tmp):
    """The scaled, masked error from prototype ``k``'s pose to ``goal`` (the specification's error, the swing or
    twist included), rotated back into the base frame."""
    scaled_error(goal, tables.pose[k, :, :3], tables.pose[k, :, 3], mask, partial, inv_length, err, err2, tmp)
    if partial:
        from_target_frame(goal, mask, err2, tmp)


@njit(cache=True, nogil=True)
def _feature_kind(mask):
    """What a target's seeds compare: :data:`FULL` (its whole rotation, or a twist), :data:`POSITION` (no rotation)
    or, for a swing (:func:`torchik.geometry.rotation_mode`), the free axis ``k``."""
    mode, axis = rotation_mode(mask)
    if mode == SWING:
        return axis
    if mode == TWIST or (mask[3] != 0.0 and mask[4] != 0.0 and mask[5] != 0.0):
        return FULL
    return POSITION


@njit(cache=True, nogil=True)
def target_feature(goal, kind, length, feat):
    """The target's feature ``feat [9]``: :func:`torchik.geometry._kernels.pose_feature`, with ``feat[3:6]`` the
    swing axis ``length · r_k`` for a swing."""
    pose_feature(goal, length, feat)
    if kind >= 0:
        for i in range(3):
            feat[3 + i] = length * goal[i, kind]


@njit(cache=True, nogil=True)
def prepare(goal, mask, partial, tables, params, feat, errs, order):
    """Nearest candidates and their correction order. Returns ``(near, nearest squared distance)``."""
    nq = tables.cols.shape[1]
    dof = tables.theta.shape[1]
    kind = _feature_kind(mask)
    target_feature(goal, kind, params.length, feat)
    top = min(params.top_seeds, nq)
    near = np.empty(top, dtype=np.int64)
    near_d = np.empty(top)
    _nearest(feat, tables, kind, params.length, near, near_d, np.empty(max(tables.largest, 64)))
    inv_length = 1.0 / params.length
    length2 = np.empty(top)
    e2 = np.empty((6, 1))
    tmp = np.empty(3)
    for c in range(top):
        k = near[c]
        _proto_error(goal, tables, k, mask, partial, inv_length, e2[:, 0], e2, tmp)
        acc = 0.0
        for q in range(dof):
            d = 0.0
            for i in range(6):
                d += tables.rank_map[k, q, i] * e2[i, 0]
            acc += d * d
        length2[c] = acc
        for i in range(6):
            errs[c, i] = e2[i, 0]
    o = np.argsort(length2, kind="mergesort")
    for c in range(top):
        order[c] = o[c]
    return near, near_d[0]


@njit(cache=True, nogil=True)
def nearest_distance(goal, mask, tables, params, feat):
    """The squared feature distance of ``goal``'s nearest prototype (what :func:`prepare` returns second, without
    ordering the candidates)."""
    kind = _feature_kind(mask)
    target_feature(goal, kind, params.length, feat)
    near, near_d = np.empty(1, dtype=np.int64), np.empty(1)
    _nearest(feat, tables, kind, params.length, near, near_d, np.empty(max(tables.largest, 64)))
    return near_d[0]


@njit(cache=True, nogil=True)
def seed(attempt, goal, mask, partial, tables, params, feat, near, errs, order, rank, theta):
    """Seed number ``attempt`` of the specification's order into ``theta`` (projected by the caller)."""
    nq = tables.cols.shape[1]
    dof = tables.theta.shape[1]
    top = near.shape[0]
    ranked = min(params.max_seeds, nq)
    if attempt >= ranked:
        r = attempt - ranked
        for q in range(dof):
            theta[q] = tables.restarts[r, q]
        return rank
    e2 = np.empty((6, 1))
    if attempt < top:
        c = order[attempt]
        k = near[c]
        for i in range(6):
            e2[i, 0] = errs[c, i]
    else:
        if rank.shape[0] == 0:  # rare: a target that needs more seeds ranks all prototypes once
            dist = np.empty(nq)
            _feature_distances(feat, tables, _feature_kind(mask), params.length, 0, nq, dist)
            rank = np.argsort(dist, kind="mergesort")
        k = rank[attempt]
        _proto_error(goal, tables, k, mask, partial, 1.0 / params.length, e2[:, 0], e2, np.empty(3))
    for q in range(dof):
        d = tables.theta[k, q]
        for i in range(6):
            d += tables.seed_map[k, q, i] * e2[i, 0]
        theta[q] = d
    return rank
