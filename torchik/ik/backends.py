"""The backends of :class:`~torchik.ik.PoseIK`: which one answers a query, and what each builds from the solver's tables.

``"compiled"`` runs the numba kernels of :mod:`torchik.ik._compiled` (float64, CPU) on a :class:`CompiledRecord` of the
tables, the arm and the settings; ``"torch"`` runs :mod:`torchik.ik._torch` on the tables converted to the target's
dtype and device. :class:`Caches` keeps what the backends built, one attribute per cache with its own key, beside the
solver's saved state (a query never changes what :meth:`PoseIK.save` writes).
"""

from __future__ import annotations

import operator
from typing import NamedTuple

import numpy as np
import torch
from torch import Tensor

from torchik import _numba
from torchik.ik import _torch, decoupled, tables
from torchik.ik.checks import RIGID_TOL, check_pose_targets
from torchik.ik.solution import IKSolution
from torchik.ik.spec import IKSettings
from torchik.robots import Robot

__all__ = ["BACKENDS", "Caches", "CompiledRecord", "candidates", "check_backend", "compiled_arm", "compiled_kernels",
           "compiled_record", "full_compiled", "pad_slots", "refine_from", "sibling_tables", "solve", "solve_all_full",
           "solve_full", "use_compiled", "wants_siblings"]

BACKENDS = _numba.BACKENDS
"""``"compiled"``: numba kernels (float64, CPU); ``"torch"``: tensors (CPU or CUDA, float32/float64, autograd);
``"auto"``: compiled for float64 CPU targets when numba is installed and ``TORCHIK_NUMBA`` is not ``0``, else torch."""

EVERY = 1 << 30
"""No limit on the answers of ``solve_all``'s seed list (``near`` compares all of them)."""

_VERSION = operator.attrgetter("_version")

_KERNELS: list = []


def compiled_kernels():
    """:mod:`torchik.ik._compiled`, imported on first use (it imports numba)."""
    if not _KERNELS:
        from torchik.ik import _compiled

        _KERNELS.append(_compiled)
    return _KERNELS[0]


def check_backend(value: object) -> str:
    """``value`` if it names a usable backend (see :data:`BACKENDS`).

    Raises:
        ValueError: For another name, or ``"compiled"`` without numba (or with ``TORCHIK_NUMBA=0``).
    """
    return _numba.check_backend("PoseIK", value)


def use_compiled(backend: str, target: Tensor) -> bool:
    """Whether ``backend`` answers ``target`` on the compiled kernels.

    Raises:
        ValueError: For backend ``"compiled"`` and a target off the CPU.
    """
    if backend == "torch":
        return False
    grad = torch.is_grad_enabled() and target.requires_grad
    if backend == "compiled":
        if target.device.type != "cpu":
            raise ValueError(
                f"PoseIK: backend 'compiled' runs on the CPU, got a target on {target.device}; "
                "use backend='torch' (or 'auto')"
            )
        return True
    return _numba.ENV_ENABLED and target.dtype == torch.float64 and target.device.type == "cpu" and not grad


def full_compiled(backend: str, target: object, mask: object) -> bool:
    """Whether ``target`` is a float64 CPU batch of full poses (no mask) for the compiled backend's NumPy path."""
    return (
        mask is None and isinstance(target, Tensor) and target.dtype == torch.float64 and target.ndim >= 2
        and target.shape[-2:] == (4, 4) and backend != "torch" and _numba.ENV_ENABLED
        and target.device.type == "cpu"
    )


class CompiledRecord(NamedTuple):
    """What the compiled kernels read: the tables, the arm and the settings as NumPy records."""

    tables: object  # _compiled.Tables
    arm: object  # _compiled.Arm
    params: object  # _compiled.Params
    entry: list  # [the serial solve kernel's compiled entry point for these tables], see _compiled.solve
    radius2: float  # squared domain radius of full-pose targets
    decoupling: object  # torchik.ik.decoupled.Decoupling


def compiled_record(robot: Robot, t: _torch.Tables, settings: IKSettings, radius2: float) -> CompiledRecord:
    """The compiled backend's record of the tables ``t`` (any device), ``robot``'s chain and ``settings``; its arrays
    are copies, never views of the tensors' storage (see :class:`Caches`)."""
    c = compiled_kernels()

    def arr(x, dtype=np.float64):
        return np.array(x.detach().cpu().numpy(), dtype=dtype, order="C", copy=True)

    records = c.Tables(
        arr(t.feature.t()), arr(t.theta), arr(t.pose), arr(t.rank_map), arr(t.seed_map), arr(t.centres.t()),
        arr(t.radius), arr(t.start, np.int64), int((t.start[1:] - t.start[:-1]).max()), arr(t.restarts),
        arr(t.sibling), arr(t.sibling_ok, np.bool_),
    )
    arm, params = compiled_arm(robot, settings)
    params = params._replace(branches=tables.branch_count(t.sibling_ok, settings))
    return CompiledRecord(records, arm, params, [None], radius2, decoupled.robot_decoupling(robot, arm.links, arm.angular))


def compiled_arm(robot: Robot, s: IKSettings) -> tuple:
    """The compiled backend's :class:`~torchik.ik._compiled.Arm` and :class:`~torchik.ik._compiled.Params`."""
    c = compiled_kernels()

    def arr(t, dtype=np.float64):
        return np.ascontiguousarray(t.detach().cpu().numpy(), dtype=dtype)

    length = float(robot.reach)
    b = _torch.bounds(robot, torch.float64, torch.device("cpu"))
    origins, joint, axis, prismatic = robot.serial_chain_arrays()
    arm = c.arm(origins, joint, axis, prismatic, arr(b.lower), arr(b.upper), arr(b.wrap, np.bool_), arr(b.colscale),
                arr(b.angular, np.bool_))
    tol = s.position_tol(length)
    params = c.Params(
        int(s.max_iter), float(tol * tol), float(s.rot_tol**2), float(s.damping), float(s.error_damping),
        int(s.stall_window), float(s.stall_factor), length, int(s.top_seeds), int(s.max_seeds), int(s.sibling_sources),
        int(s.all_seeds), int(s.fail_streak), int(s.branches), float(s.twin_radius), bool(s.wrist_flips),
        bool(s.decouple), int(s.branches),
    )
    return arm, params


class Caches:
    """What the backends build from a solver's tables and settings, each cache in its own attribute with its own key.

    Attributes:
        torch: ``(dtype, device) -> (key, tables, bounds)``: the tables converted for the torch backend; ``key`` is
            the storage and version of every table and the settings they were converted under.
        compiled: ``(key, CompiledRecord)`` or None; ``key`` is the settings, the table tensors themselves and their
            versions (identity is checked first: this runs on every batch-1 call). The record holds copies of the
            tables, not views: ``share_memory_()`` (which sending a solver to another process calls) moves a
            tensor's storage without changing its identity or version.
        exact_bounds: ``(settings, (lower, upper, gap))`` or None: the calibrated edge's NumPy check.
        full_masks: ``(masks [n, 6], partial [n])`` or None: all-ones masks for the compiled full-pose path (no key:
            they depend on nothing).
    """

    def __init__(self) -> None:
        self.torch: dict = {}
        self.compiled: tuple | None = None
        self.exact_bounds: tuple | None = None
        self.full_masks: tuple | None = None

    def __getstate__(self) -> dict:
        # A copy of a solver (pickle, a process pool, deepcopy) rebuilds what it needs: the compiled record holds
        # numba entry points, which do not pickle, and every cache is cheap to build again.
        return {}

    def __setstate__(self, state: dict) -> None:
        self.__init__()

    def torch_tables(self, tensors: tuple[Tensor, ...], robot: Robot, settings: IKSettings, dtype: torch.dtype,
                     device: torch.device) -> tuple[_torch.Tables, _torch.Bounds]:
        """``_torch.Tables(*tensors)`` and the bounds in ``dtype`` on ``device``, converted once per key."""
        key = tuple((t.data_ptr(), t._version) for t in tensors) + (settings,)
        entry = self.torch.get((dtype, device))
        if entry is None or entry[0] != key:
            self.torch = {k: v for k, v in self.torch.items() if v[0] == key}
            entry = (key, _torch.Tables(*tensors).to(dtype, device), _torch.bounds(robot, dtype, device))
            self.torch[(dtype, device)] = entry
        return entry[1], entry[2]

    def compiled_record(self, tensors: tuple[Tensor, ...], robot: Robot, settings: IKSettings,
                        domain_radius: Tensor) -> CompiledRecord:
        """The :class:`CompiledRecord` of ``tensors``, rebuilt when a table or the settings changed."""
        versions = tuple(map(_VERSION, tensors))
        if self.compiled is not None:
            (seen_settings, seen, seen_versions), rec = self.compiled
            if settings is seen_settings and all(map(operator.is_, tensors, seen)) and versions == seen_versions:
                return rec
        rec = compiled_record(robot, _torch.Tables(*tensors), settings, float(domain_radius) ** 2)
        self.compiled = ((settings, tensors, versions), rec)
        return rec

    def masks(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        """All-ones masks and no partial flags for ``n`` targets (kept between calls)."""
        cached = self.full_masks
        if cached is None or cached[0].shape[0] < n:
            size = max(n, 64)
            cached = (np.ones((size, 6)), np.zeros(size, dtype=np.bool_))
            self.full_masks = cached
        return (cached[0], cached[1]) if n == cached[0].shape[0] else (cached[0][:n], cached[1][:n])


def pad_slots(slots: int, *fields: Tensor) -> tuple[Tensor, ...]:
    """``solve_all``'s fields ``[B, S', ...]`` widened to ``slots`` where the backend had fewer seeds than slots: NaN in
    the new slots of floating fields, False or 0 in the others."""
    out = []
    for x in fields:
        pad = slots - x.shape[1]
        if pad > 0:
            fill = float("nan") if x.is_floating_point() else 0
            x = torch.cat([x, x.new_full((x.shape[0], pad, *x.shape[2:]), fill)], 1)
        out.append(x)
    return tuple(out)


def solve(ik, flat: Tensor, mask: Tensor, partial: Tensor) -> tuple[Tensor, ...]:
    """:meth:`PoseIK.solve` of checked targets ``flat [B, 4, 4]`` (masks ``[B, 6]``, ``partial [B]``) on the
    solver's backend: ``(theta [B, dof], ok, nearest squared feature distance, iterations, seeds, pos_err, rot_err)``,
    each ``[B]``."""
    if use_compiled(ik.backend, flat):
        c = compiled_kernels()
        rec = ik._record()
        g = np.ascontiguousarray(flat.cpu().numpy(), dtype=np.float64)
        out = c.solve(g, np.ascontiguousarray(mask.cpu().numpy(), dtype=np.float64), partial.cpu().numpy(), *rec[:3])
        out = [torch.from_numpy(a) for a in out]
        return tuple(o.to(flat.dtype) if o.is_floating_point() else o for o in out)
    t, b = ik._torch_tables(flat.dtype, flat.device)
    chunk = _torch.CHUNK
    parts = [
        _torch.solve(ik._kin, flat[i : i + chunk], mask[i : i + chunk], partial[i : i + chunk], t, b, ik.settings)
        for i in range(0, flat.shape[0], chunk)
    ]
    return tuple(torch.cat(x) for x in zip(*parts))


def solve_full(ik, target: Tensor) -> IKSolution:
    """:meth:`PoseIK.solve` of full float64 CPU poses ``[..., 4, 4]`` on the compiled backend, in NumPy around the
    kernel (the torch calls of the general path cost more than the kernel itself at batch 1)."""
    c = compiled_kernels()
    lead = target.shape[:-2]
    g = (target.detach() if target.requires_grad else target).numpy()
    if g.ndim != 3:
        g = g.reshape(-1, 4, 4)
    g = np.ascontiguousarray(g)
    if not c.rigid_ok(g, RIGID_TOL):
        check_pose_targets(target, "PoseIK.solve")  # says what is wrong
    n = g.shape[0]
    if n == 0:
        return IKSolution.empty(tuple(lead), ik._kin.dof, target)
    rec = ik._record()
    masks, partials = ik._caches.masks(n)
    theta, ok, d2, iters, seeds, pe, re = c.solve(g, masks, partials, *rec[:3], rec.entry)
    t = torch.from_numpy
    sol = IKSolution(t(theta), t(ok), t(d2 <= rec.radius2), t(pe), t(re), t(iters), t(seeds))
    return sol if len(lead) == 1 else sol.reshape(tuple(lead))


def solve_all_full(ik, target: Tensor, slots: int) -> IKSolution:
    """:meth:`PoseIK.solve_all` of full float64 CPU poses ``[..., 4, 4]`` on the compiled backend, in NumPy around
    the kernel; every field ``[..., slots]``."""
    c = compiled_kernels()
    lead = tuple(target.shape[:-2])
    g = (target.detach() if target.requires_grad else target).numpy()
    g = np.ascontiguousarray(g.reshape(-1, 4, 4))
    if not c.rigid_ok(g, RIGID_TOL):
        check_pose_targets(target, "PoseIK.solve_all")  # says what is wrong
    n, dof = g.shape[0], ik._kin.dof
    if n == 0:
        return IKSolution.empty((*lead, slots), dof, target)
    ik._ensure_siblings()
    rec = ik._record()
    masks, partials = ik._caches.masks(n)
    theta, ok, steps, pe, re, used, _, d2 = c.solve_all(g, masks, partials, *rec[:3], ik.settings.skip_radius,
                                                        ik.settings.separation, slots, rec.decoupling)
    theta, ok, steps, pe, re = pad_slots(slots, *map(torch.from_numpy, (theta, ok, steps, pe, re)))
    inside = np.repeat((d2 <= rec.radius2)[:, None], slots, 1)
    t = torch.from_numpy
    sol = IKSolution(theta, ok, t(inside), pe, re, steps, t(np.repeat(used[:, None], slots, 1)))
    return sol.reshape((*lead, slots))


def wants_siblings(s: IKSettings) -> bool:
    """Whether settings ``s`` read a sibling table (``solve_all`` takes sources from it; ``near`` and
    ``solve_path`` run ``solve_all``'s seed list)."""
    return s.siblings > 0 and s.sibling_sources > 0


def sibling_tables(robot: Robot, t: _torch.Tables, s: IKSettings, backend: str, step=None) -> _torch.Tables:
    """``t`` (float64 CPU seed tables) with the sibling table of settings ``s``
    (:func:`torchik.ik.tables.with_siblings`; an empty one where :func:`wants_siblings` is False).

    Its LM runs on the compiled kernels unless ``backend`` is ``"torch"`` or numba is off: the same LM as the torch
    backend's, in loops instead of batched tensor calls (UR5, 2048 prototypes, one thread: 3-4 s instead of 16-30 s;
    the tables agree to rounding). ``step(text)`` is called after each of :data:`torchik.ik.tables.SIBLING_STEPS`
    stages.
    """
    if not wants_siblings(s):
        q, dof = t.theta.shape
        return t._replace(sibling=t.theta.new_zeros(q, 0, dof), sibling_ok=torch.zeros(q, 0, dtype=torch.bool))
    refine = None
    if backend != "torch" and _numba.ENV_ENABLED:
        c = compiled_kernels()
        arm, params = compiled_arm(robot, s)
        free = c.lifted(arm)

        def refine(seeds, goal, mask, partial, use):
            arrays = [np.ascontiguousarray(x.numpy(), dtype=np.float64) for x in (seeds, goal, mask)]
            out = c.refine(*arrays, partial.numpy(), free, params, True, np.ascontiguousarray(use.numpy()))
            return torch.from_numpy(out[0]), torch.from_numpy(out[1])

    return tables.with_siblings(robot, t, s, refine=refine, step=step)


def refine_from(ik, seeds: Tensor, goal: Tensor, mask: Tensor, use: Tensor | None, stall: bool) -> tuple[Tensor, ...]:
    """Seeds ``[B, M, dof]`` refined towards ``goal [B, 4, 4]`` (``mask [B, 6]``, ``use [B, M]`` or None: all) on the
    solver's backend: ``(theta [B, M, dof], ok, steps, pos_err, rot_err [B, M])``."""
    partial = (mask == 0).any(-1)
    if use_compiled(ik.backend, goal):
        c = compiled_kernels()
        rec = ik._record()
        arrays = [np.ascontiguousarray(a.detach().cpu().numpy(), dtype=np.float64) for a in (seeds, goal, mask)]
        use_np = None if use is None else np.ascontiguousarray(use.cpu().numpy())
        out = c.refine(*arrays, partial.cpu().numpy(), rec.arm, rec.params, stall, use_np)
        theta, ok, steps, pe, re = (torch.from_numpy(a) for a in out)
        return theta.to(goal.dtype), ok, steps, pe.to(goal.dtype), re.to(goal.dtype)
    b = _torch.bounds(ik._kin, goal.dtype, goal.device)
    r = _torch.refine(ik._kin, seeds, goal, mask, partial, b, ik.settings, stall=stall, use=use)
    return r.theta, r.converged, r.steps, r.pos_err, r.rot_err


def candidates(ik, goal: Tensor, mask: Tensor, partial: Tensor, limit: int, streak: bool = True) -> tuple[Tensor, ...]:
    """The first ``limit`` solutions of ``solve_all`` in the order found, ``(theta [B, S, dof] (NaN past the
    solutions), valid [B, S], steps, pos_err, rot_err [B, S], seeds refined [B], LM steps spent [B], nearest squared
    feature distance [B])``, S = ``limit`` (at most the number of seeds); float64 on the compiled backend.
    ``streak=False`` ignores ``fail_streak`` (``near`` wants the nearest of all the solutions)."""
    ik._ensure_siblings()
    s = ik.settings
    if use_compiled(ik.backend, goal):
        c = compiled_kernels()
        rec = ik._record()
        records, arm, params = rec[:3]
        g = np.ascontiguousarray(goal.cpu().numpy(), dtype=np.float64)
        mk = np.ascontiguousarray(mask.cpu().numpy(), dtype=np.float64)
        out = c.solve_all(g, mk, partial.cpu().numpy(), records, arm, params if streak else params._replace(fail_streak=0),
                          s.skip_radius, s.separation, limit, rec.decoupling)
        return tuple(torch.from_numpy(a) for a in out)
    t, b = ik._torch_tables(goal.dtype, goal.device)
    cap = tables.branch_count(t.sibling_ok, s)
    return _torch.solve_all(ik._kin, goal, mask, partial, t, b, s if streak else s.replace(fail_streak=0), limit, cap)
