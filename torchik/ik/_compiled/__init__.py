"""The compiled backend of the pose solver (numba, ``pip install torchik[fast]``): :mod:`torchik.ik.spec` in loops.

One serial kernel call does a batch; from :data:`PARALLEL_MIN` targets the batch is split into contiguous parts run
on :func:`torchik._numba.threads` threads at once (the kernels release the GIL), so ``torch.set_num_threads(1)``
makes it single-threaded (a numba ``parallel=True`` variant would be a second compilation of every kernel). A query
costs microseconds and no Python: the torch backend spends about 0.1 ms of dispatch per step at batch 1. Each target
tries its seeds one after the other, in the order of the specification, and stops at the first that converges.

The kernels, by job: :mod:`~torchik.ik._compiled.chain` (the arm record, forward kinematics and the Jacobian, the
limits lifted), :mod:`~torchik.ik._compiled.lm` (the error and the LM step), :mod:`~torchik.ik._compiled.seeds`
(the nearest prototypes and the seed order), :mod:`~torchik.ik._compiled.answer` (``solve``),
:mod:`~torchik.ik._compiled.branches` (``solve_all``) and :mod:`~torchik.ik._compiled.decoupled` (its closed-form
seeds), on the geometry of :mod:`torchik.geometry._kernels`. This
module runs them over a batch. numba's cache of a kernel is invalidated when the kernel's own file changes, not when
a kernel it calls in another file does: after editing one of these files, delete their ``__pycache__`` ``*.nbi`` /
``*.nbc`` files (an installed release changes every file at once).

Everything here is unchecked and float64; :class:`torchik.ik.PoseIK` validates at the edge and builds the records
(:class:`Arm`, :class:`Params`, :class:`Tables`) once. Nothing is compiled until the first call, and nothing here
is imported without numba (:mod:`torchik._numba`).
"""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from torchik.geometry._kernels import all_rigid
from torchik.ik._compiled.answer import solve_serial
from torchik.ik._compiled.branches import all_serial
from torchik.ik._compiled.chain import Arm, arm, fk_jacobian, lifted
from torchik.ik._compiled.lm import Params, refine_serial
from torchik.ik._compiled.seeds import Tables
from torchik.ik.decoupled import SEEDS, no_decoupling

__all__ = ["PARALLEL_MIN", "Arm", "Params", "Tables", "arm", "fk_jacobian", "refine", "rigid_ok", "solve", "solve_all"]

PARALLEL_MIN = 8
"""Targets from which a call splits its batch over threads (when more than one thread is allowed)."""

_POOL: list = []


def _forget_pool() -> None:  # a forked child has none of the parent's threads
    _POOL.clear()


if hasattr(os, "register_at_fork"):
    os.register_at_fork(after_in_child=_forget_pool)


def _run(kernel, n: int, args: tuple, batched: tuple) -> None:
    """``kernel(*args)``; from :data:`PARALLEL_MIN` targets on several threads, each on a contiguous part of the batch
    (the arguments at positions ``batched``, which share their first axis of length ``n``; the rest are shared)."""
    from torchik._numba import threads

    count = min(threads(), n // PARALLEL_MIN) if n >= PARALLEL_MIN else 1
    if count <= 1:
        kernel(*args)
        return
    if not _POOL or _POOL[0]._max_workers < count:
        _POOL[:] = [ThreadPoolExecutor(max_workers=count, thread_name_prefix="torchik-ik")]
    edges = [n * k // count for k in range(count + 1)]
    parts = []
    for lo, hi in zip(edges[:-1], edges[1:]):
        part = tuple(a[lo:hi] if i in batched else a for i, a in enumerate(args))
        parts.append(_POOL[0].submit(kernel, *part))
    for f in parts:
        f.result()


_SOLVE_BATCHED = (0, 1, 2, 6, 7, 8, 9, 10, 11, 12)


def solve(goals, masks, partials, tables: Tables, arm: Arm, params: Params, entry: list | None = None) -> tuple:
    """:meth:`PoseIK.solve` of float64 targets ``[B, 4, 4]``.

    ``entry``, a one-item list kept with the solver's record, holds the serial kernel's compiled entry point for these
    tables, found on the first call: below :data:`PARALLEL_MIN` targets the kernel is then called through it, since
    numba's dispatcher would type every argument again on each call (6 µs of a batch-1 solve). Only for goals that are
    C-contiguous float64 ``[B, 4, 4]`` and the solver's cached masks; another kind of array takes the dispatcher.

    Returns ``(theta [B, dof], converged, nearest squared feature distance, iterations, seeds, pos_err, rot_err)``.
    """
    b, dof = goals.shape[0], tables.theta.shape[1]
    out = np.empty((b, dof))
    ok = np.zeros(b, dtype=np.bool_)
    nearest, pos_err, rot_err = np.empty(b), np.empty(b), np.empty(b)
    iters, seeds = np.zeros(b, dtype=np.int64), np.zeros(b, dtype=np.int64)
    args = (goals, masks, partials, tables, arm, params, out, ok, nearest, iters, seeds, pos_err, rot_err)
    direct = entry is not None and b < PARALLEL_MIN and goals.flags.writeable and goals.flags.aligned
    if direct and entry[0] is not None:
        entry[0](*args)
    else:
        _run(solve_serial, b, args, _SOLVE_BATCHED)
        if direct:
            entry[0] = solve_serial.overloads[tuple(solve_serial.typeof_pyval(a) for a in args)].entry_point
    return out, ok, nearest, iters, seeds, pos_err, rot_err


def solve_all(goals, masks, partials, tables: Tables, arm: Arm, params: Params, skip: float, separation: float,
              limit: int, dec=None):
    """``solve_all``'s first ``limit`` solutions (at most the number of seeds) in the order found (``dec``: the
    :class:`torchik.ik.decoupled.Decoupling`, default none): ``(theta [B, S,
    dof] (NaN past the solutions), valid [B, S], steps, pos_err, rot_err [B, S], seeds refined [B], LM steps spent [B],
    nearest squared feature distance [B])``."""
    b = goals.shape[0]
    top = min(params.top_seeds, tables.cols.shape[1])
    stages = min(params.sibling_sources, top) + (params.twin_radius > 0) + bool(params.wrist_flips)
    if dec is None:
        dec = no_decoupling()
    total = stages * tables.sibling.shape[1] + params.all_seeds + (SEEDS if dec.used and params.decouple else 0)
    s = max(1, min(int(limit), total))
    sol = np.full((b, s, tables.theta.shape[1]), np.nan)
    sol_ok = np.zeros((b, s), dtype=np.bool_)
    sol_steps = np.zeros((b, s), dtype=np.int64)
    sol_pos, sol_rot = np.full((b, s), np.nan), np.full((b, s), np.nan)
    used, spent = np.zeros(b, dtype=np.int64), np.zeros(b, dtype=np.int64)
    nearest = np.empty(b)
    _run(all_serial, b, (goals, masks, partials, tables, arm, lifted(arm), params, float(skip), float(separation),
                          int(limit), total, sol, sol_ok, sol_steps, sol_pos, sol_rot, used, spent, nearest, dec),
         (0, 1, 2, 11, 12, 13, 14, 15, 16, 17, 18))
    return sol, sol_ok, sol_steps, sol_pos, sol_rot, used, spent, nearest


def refine(seeds, goals, masks, partials, arm: Arm, params: Params, stall: bool, use=None) -> tuple:
    """Every seed ``seeds [B, M, dof]`` refined on its own (where ``use [B, M]``, default all).

    Returns ``(theta, converged, steps, pos_err, rot_err)``.
    """
    b, m, dof = seeds.shape
    if use is None:
        use = np.ones((b, m), dtype=np.bool_)
    out = np.empty((b, m, dof))
    ok = np.zeros((b, m), dtype=np.bool_)
    steps = np.zeros((b, m), dtype=np.int64)
    pos_err, rot_err = np.empty((b, m)), np.empty((b, m))
    _run(refine_serial, b, (seeds, use, goals, masks, partials, arm, params, bool(stall), out, ok, steps, pos_err,
                             rot_err), (0, 1, 2, 3, 4, 8, 9, 10, 11, 12))
    return out, ok, steps, pos_err, rot_err


def rigid_ok(goals, tol: float) -> bool:
    """Whether every pose ``[B, 4, 4]`` is a finite rigid transform within ``tol`` (the fast path's check; the
    message for a failure comes from :func:`torchik.ik.checks.check_pose_targets`)."""
    return bool(all_rigid(goals, float(tol)))
