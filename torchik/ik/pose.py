"""``PoseIK``: pose inverse kinematics for any serial arm, learned seeds refined by bounded Levenberg-Marquardt.

A K-means quantizer fitted on joint-space samples ``[pose feature; θ]`` stores prototypes whose θ parts lie on every
branch of the inverse map. A query takes the prototypes nearest to its pose, corrects them by their local linear
model and refines them in the order of :mod:`torchik.ik.spec`, on the compiled backend (numba) or the torch one
(CPU and CUDA, float32 and float64): one algorithm, two implementations.
"""

from __future__ import annotations

import hashlib
import math
import operator
import os
import tempfile
import warnings
from pathlib import Path
from typing import NamedTuple

import numpy as np
import torch
from torch import Tensor, nn

from torchik import _numba
from torchik.exceptions import NotFittedError
from torchik.ik import _torch
from torchik.ik.checks import POSITION_MASK, RIGID_TOL, check_mask, check_pose_targets, check_position_targets
from torchik.ik.checks import check_theta
from torchik.ik.checks import position_targets
from torchik.ik.solution import IKSolution
from torchik.ik.spec import IKSettings, default_prototypes
from torchik.linalg import solve_normal_equations
from torchik.robots import Robot

__all__ = ["BACKENDS", "PathSolution", "PoseIK"]

BACKENDS = ("auto", "compiled", "torch")
"""``"compiled"``: numba kernels (float64, CPU); ``"torch"``: tensors (CPU or CUDA, float32/float64, autograd);
``"auto"``: compiled for float64 CPU targets when numba is installed and ``TORCHIK_NUMBA`` is not ``0``, else torch."""

SAMPLES_PER_PROTOTYPE = 8
"""Joint samples per prototype that :meth:`PoseIK.fit` draws by default."""
FIT_ITERATIONS = 30
"""Lloyd iterations of the seed model (cells barely move after that)."""
POLISH_ITERATIONS = 3
"""Steps :meth:`PoseIK.forward` takes from a converged answer towards rounding-level accuracy (at a singular pose
a 1e-6 error in θ moves ``J⁺`` by far more)."""
MAX_SAMPLES = 50_000_000
"""Most joint samples :meth:`PoseIK.fit` accepts (each costs about 200 bytes while the seed model is fitted)."""

_FORMAT = "torchik.PoseIK/2"
_TABLES = ("feature", "theta", "pose", "rank_map", "seed_map", "centres", "radius", "start", "restarts", "sibling",
           "sibling_ok", "sibling_map")


_EVERY = 1 << 30  # no limit on the answers of solve_all's seed list (``near`` compares all of them)

_TABLE_BUFFERS = operator.itemgetter(*(n + "_" for n in _TABLES))
_VERSION = operator.attrgetter("_version")


class _Records(NamedTuple):
    tables: object
    arm: object
    params: object
    entry: list  # [the serial solve kernel's compiled entry point for these tables], see _compiled.solve
    radius2: float  # squared domain radius of full-pose targets


_KERNELS: list = []


def _compiled_kernels():
    """:mod:`torchik.ik._compiled`, imported on first use (it imports numba)."""
    if not _KERNELS:
        from torchik.ik import _compiled

        _KERNELS.append(_compiled)
    return _KERNELS[0]


def _chain_description(robot: Robot) -> dict:
    """What a saved solver must match: joint types, names, axes, origins, limits and the end links."""
    origins, joint, axis, prismatic = robot.serial_chain_arrays()
    return {
        "joint_names": list(robot.joint_names),
        "joint_types": list(robot.joint_types),
        "origins": torch.from_numpy(np.array(origins)),
        "steps": torch.from_numpy(np.array(joint)),
        "axes": torch.from_numpy(np.array(axis)),
        "limits": robot.joint_limits.detach().to(device="cpu", dtype=torch.float64).clone(),
        "base_link": getattr(robot, "base_link", None),
        "end_link": getattr(robot, "end_link", None),
    }


def _digest(items: dict) -> str:
    h = hashlib.sha256()
    for key in sorted(items):
        value = items[key]
        h.update(key.encode())
        if isinstance(value, Tensor):
            h.update(str(value.dtype).encode() + str(tuple(value.shape)).encode())
            h.update(value.detach().cpu().contiguous().numpy().tobytes())
        else:
            h.update(repr(value).encode())
    return h.hexdigest()


def _chain_difference(saved: dict, robot: Robot) -> str | None:
    """What differs between a saved chain description and ``robot`` (None when they match)."""
    now = _chain_description(robot)
    if saved["joint_types"] != now["joint_types"]:
        return f"joint types {saved['joint_types']} != {now['joint_types']}"
    if saved["joint_names"] != now["joint_names"]:
        return f"joint names {saved['joint_names']} != {now['joint_names']}"
    for key, what in (("steps", "chain structure (fixed and moving joints)"), ("axes", "joint axes"),
                      ("origins", "joint origins"), ("limits", "joint limits")):
        a, b = saved[key], now[key]
        if a.shape != b.shape:
            return f"{what}: shape {tuple(a.shape)} != {tuple(b.shape)}"
        gap = float((a.double() - b.double()).abs().max()) if a.numel() else 0.0
        if gap > 1e-12:
            return f"{what} differ by up to {gap:.3g}"
    for key in ("base_link", "end_link"):
        if saved.get(key) is not None and now.get(key) is not None and saved[key] != now[key]:
            return f"{key} {saved[key]!r} != {now[key]!r}"
    return None


PathSolution = NamedTuple("PathSolution", [*IKSolution.__annotations__.items(), ("jump", Tensor)])
PathSolution.__doc__ = """Answer of :meth:`PoseIK.solve_path`: :class:`IKSolution`'s fields ``[..., N]`` and ``jump [..., N]``."""


class PoseIK(nn.Module):
    """Pose IK for a serial arm: prototypes of a joint-space K-means as seeds, bounded LM as the exact solver.

    Every answer lies within the joint limits; ``converged`` says whether it reaches the target within ``tol`` /
    ``rot_tol`` (absolute, m and rad; ``relative=True`` makes ``tol`` a fraction of the reach) and ``in_domain``
    whether the target lies near the fitted samples. The algorithm is :mod:`torchik.ik.spec`'s on every backend.

    Args:
        robot: The arm (:func:`torchik.robots.load_robot`).
        prototypes: Prototypes of the seed model. Default :func:`torchik.ik.spec.default_prototypes` (2048 for at
            most 6 joints, 4096 above), fewer for few samples (one per 8 samples, at least 16).
        samples: Joint samples :meth:`fit` draws uniformly within the limits (default 8 per prototype).
        seed: Seed of the samples, the quantizer and the restart draw.
        backend: One of :data:`BACKENDS`; may be changed after ``fit`` (``solver.backend = "torch"``).
        settings: An :class:`~torchik.ik.spec.IKSettings` record (default: its defaults).
        **options: Individual settings overriding ``settings`` (``tol``, ``rot_tol``, ``max_iter``, ...: the fields
            of :class:`~torchik.ik.spec.IKSettings`).

    Example:
        >>> from torchik.robots import load_robot
        >>> robot = load_robot("urdf/ur5.urdf")
        >>> solver = PoseIK(robot, prototypes=256, seed=0).fit()
        >>> target = robot.fk_pose(torch.zeros(6, dtype=torch.float64) + 0.3)
        >>> bool(solver.solve(target).converged)
        True
    """

    def __init__(
        self,
        robot: Robot,
        *,
        prototypes: int | None = None,
        samples: int | None = None,
        seed: int = 0,
        backend: str = "auto",
        settings: IKSettings | None = None,
        **options,
    ) -> None:
        super().__init__()
        if not isinstance(robot, Robot):
            raise TypeError(f"PoseIK: robot must be a torchik Robot, got {type(robot).__name__}")
        for name, value in (("prototypes", prototypes), ("samples", samples)):
            if value is not None and (isinstance(value, bool) or not isinstance(value, int)):
                raise TypeError(f"PoseIK: {name} must be an int or None, got {type(value).__name__}")
            if value is not None and value < 1:
                raise ValueError(f"PoseIK: {name} must be >= 1, got {value}")
        if prototypes is not None and prototypes < 2:
            raise ValueError(f"PoseIK: prototypes must be >= 2, got {prototypes}")
        if samples is not None and samples > MAX_SAMPLES:
            raise ValueError(f"PoseIK: samples={samples} exceeds the limit of {MAX_SAMPLES} (memory); use fewer")
        if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed < 2**63:
            raise ValueError(f"PoseIK: seed must be an int in [0, 2**63), got {seed!r}")
        if settings is not None and not isinstance(settings, IKSettings):
            raise TypeError(f"PoseIK: settings must be an IKSettings, got {type(settings).__name__}")
        settings = settings or IKSettings()
        if options:
            settings = settings.replace("PoseIK", **options)
        self.robot = robot
        # The engine works on the chain; a calibrated robot's learned joint correction is applied at the edges
        # (readings in, readings out; see _readings). Kept out of nn.Module's registry: not part of the state.
        self.__dict__["_kin"] = robot.geometric
        self.__dict__["_map"] = robot.joint_map
        self.prototypes = prototypes
        self.samples = samples
        self.seed = seed
        self.settings = settings
        self.backend = backend
        self._records: dict = {}

    # ------------------------------------------------------------------ state
    @property
    def backend(self) -> str:
        """The backend in use (see :data:`BACKENDS`)."""
        return self._backend

    @backend.setter
    def backend(self, value: str) -> None:
        if value not in BACKENDS:
            raise ValueError(f"PoseIK: backend must be one of {BACKENDS}, got {value!r}")
        if value == "compiled" and not _numba.ENV_ENABLED:
            why = "numba is not installed" if not _numba.AVAILABLE else "TORCHIK_NUMBA=0 switches it off"
            raise ValueError(f"PoseIK: backend 'compiled' is unavailable ({why}); pip install 'torchik[fast]'")
        self._backend = value

    @property
    def is_fitted(self) -> bool:
        return hasattr(self, "feature_")

    @property
    def length(self) -> float:
        """``L``, the arm's reach: the scale of positions in the algorithm."""
        return float(self._kin.reach)

    def _check_fitted(self, owner: str) -> None:
        if not self.is_fitted:
            raise NotFittedError(f"{owner}: the solver is not fitted; call fit() first")

    # ------------------------------------------------------------------ fitting
    def fit(self, theta: Tensor | None = None) -> "PoseIK":
        """Fit the seed model on joint samples and build the seed tables.

        The quantizer is fitted on ``[feature; θ · L / 2π]``, so that a joint distance of 2π weighs like a feature
        distance of the reach and prototypes of different branches stay apart. Each prototype's θ is projected onto
        the limits and keyed by the pose it actually reaches (a cell mean is not a kinematic pair).

        Args:
            theta: Joint samples to fit on, e.g. configurations the robot uses. Default: ``samples`` uniform within
                the limits. Shape ``[N, dof]``.

        Returns:
            self.

        Raises:
            TypeError, ValueError: For bad samples (shape, values, fewer than the prototypes).
        """
        from torchik.quantizers import KMeans

        robot = self._kin.to(dtype=torch.float64, device="cpu")
        dof = robot.dof
        lo, hi = robot.joint_limits.unbind(-1)
        if theta is None:
            units = self.prototypes or default_prototypes(dof)
            n = self.samples
            if n is None:
                n = SAMPLES_PER_PROTOTYPE * units
            elif self.prototypes is None:
                units = max(16, min(units, n // SAMPLES_PER_PROTOTYPE))
            _check_memory(n, dof, "PoseIK.fit")
            g = torch.Generator().manual_seed(self.seed)
            theta = lo + (hi - lo) * torch.rand(n, dof, generator=g, dtype=torch.float64)
        else:
            if not isinstance(theta, Tensor) or not theta.is_floating_point():
                raise TypeError(f"PoseIK.fit: theta must be a floating-point tensor, got {type(theta).__name__}")
            if theta.ndim != 2 or theta.shape[1] != dof:
                raise ValueError(f"PoseIK.fit: theta must have shape [N, {dof}], got {tuple(theta.shape)}")
            if not bool(torch.isfinite(theta).all()):
                raise ValueError("PoseIK.fit: theta contains NaN or inf; expected finite joint samples")
            theta = theta.detach().to(device="cpu", dtype=torch.float64)
            units = self.prototypes or max(16, min(default_prototypes(dof), theta.shape[0] // SAMPLES_PER_PROTOTYPE))
        if theta.shape[0] < units:
            raise ValueError(f"PoseIK.fit: n_samples={theta.shape[0]} should be >= prototypes={units}")
        b = _torch.bounds(robot, torch.float64, torch.device("cpu"))
        theta = _torch.project(theta, b)
        length = self.length
        scale = length / (2 * math.pi)
        x = torch.cat([_torch.features(robot.fk_pose(theta, check_finite=False), length), scale * theta], dim=-1)
        km = KMeans(units, max_iter=FIT_ITERATIONS, seed=self.seed).fit(x)
        proto = _torch.project(km.prototypes.detach()[:, 9:] / scale, b)
        feature = _torch.features(robot.fk_pose(proto, check_finite=False), length)
        g = torch.Generator().manual_seed(self.seed + 1 if self.seed < 2**63 - 1 else 0)
        restarts = lo + (hi - lo) * torch.rand(self.settings.restarts, dof, generator=g, dtype=torch.float64)
        tables = _torch.seed_tables(robot, feature, proto, restarts, self.settings, self.seed)
        self._set_tables(tables)
        return self

    def _set_tables(self, tables: _torch.Tables) -> None:
        for name, value in zip(_TABLES, tables):
            self.register_buffer(name + "_", value.contiguous())
        self.register_buffer("domain_radius_", _domain_radius(tables.feature))
        self.register_buffer("position_radius_", _domain_radius(tables.feature[:, :3]))
        self._records = {}

    def _tables(self, dtype: torch.dtype, device: torch.device) -> _torch.Tables:
        key = ("torch", dtype, device, self._version_key())
        if key not in self._records:
            master = _torch.Tables(*(getattr(self, n + "_") for n in _TABLES))
            self._records = {k: v for k, v in self._records.items() if k[-1] == key[-1]}
            self._records[key] = (master.to(dtype, device), _torch.bounds(self._kin, dtype, device))
        return self._records[key]

    def _version_key(self) -> tuple:
        buffers = self._buffers  # not getattr: nn.Module's attribute lookup costs more than the whole check
        return tuple((t.data_ptr(), t._version) for t in (buffers[n + "_"] for n in _TABLES)) + (self.settings,)

    def _compiled(self) -> _Records:
        """The compiled backend's record of the tables, the arm and the settings, rebuilt when a table or the
        settings changed (checked by identity and version counter: this runs on every batch-1 call)."""
        current = _TABLE_BUFFERS(self._buffers)
        versions = tuple(map(_VERSION, current))
        cached = self._records.get("compiled")
        if cached is not None:
            (settings, tensors, seen), rec = cached
            if self.settings is settings and all(map(operator.is_, current, tensors)) and versions == seen:
                return rec
        c = _compiled_kernels()

        def arr(t, dtype=np.float64):
            return np.ascontiguousarray(t.detach().cpu().numpy(), dtype=dtype)

        t = _torch.Tables(*current)
        tables = c.Tables(
            arr(t.feature.t()), arr(t.theta), arr(t.pose), arr(t.rank_map), arr(t.seed_map), arr(t.centres.t()),
            arr(t.radius), arr(t.start, np.int64), int((t.start[1:] - t.start[:-1]).max()), arr(t.restarts),
            arr(t.sibling), arr(t.sibling_ok, np.bool_), arr(t.sibling_map),
        )
        arm, params = compiled_arm(self._kin, self.settings)
        params = params._replace(branches=_torch.branch_count(t.sibling_ok, self.settings))
        rec = _Records(tables, arm, params, [None], self._radius2_full)
        self._records.pop("np_check", None)  # it depends on the settings too
        self._records["compiled"] = ((self.settings, current, versions), rec)
        return rec

    def _use_compiled(self, target: Tensor) -> bool:
        if self._backend == "torch":
            return False
        grad = torch.is_grad_enabled() and target.requires_grad
        if self._backend == "compiled":
            if target.device.type != "cpu":
                raise ValueError(
                    f"PoseIK: backend 'compiled' runs on the CPU, got a target on {target.device}; "
                    "use backend='torch' (or 'auto')"
                )
            return True
        return _numba.ENV_ENABLED and target.dtype == torch.float64 and target.device.type == "cpu" and not grad

    # ------------------------------------------------------------------ input
    def _prepare(self, target: object, mask: object, owner: str) -> tuple[Tensor, Tensor, tuple[int, ...]]:
        self._check_fitted(owner)
        if isinstance(target, Tensor) and target.ndim >= 1 and target.shape[-1] == 3 and not (
            target.ndim >= 2 and target.shape[-2:] == (4, 4)
        ):
            check_position_targets(target, owner)
            lead = tuple(target.shape[:-1])
            pose = position_targets(target.detach())
            base = torch.tensor(POSITION_MASK, dtype=target.dtype, device=target.device)
            m = base if mask is None else check_mask(mask, lead, target, owner) * base
            m = m.expand(*lead, 6)
            if m.numel() and not bool((m.sum(-1) > 0).all()):
                raise ValueError(f"{owner}: the mask leaves none of a position target's components constrained")
            return pose, m, lead
        check_pose_targets(target, owner)
        lead = tuple(target.shape[:-2])
        ones = torch.ones(6, dtype=target.dtype, device=target.device)
        m = ones.expand(*lead, 6) if mask is None else check_mask(mask, lead, target, owner)
        return target.detach(), m, lead

    # ------------------------------------------------------------------ queries
    def solve(self, target: Tensor, *, mask: Tensor | None = None, near: Tensor | None = None) -> IKSolution:
        """Solve pose (or position) IK.

        Args:
            target: Poses ``[..., 4, 4]`` in the base frame, or positions ``[..., 3]`` (position-only).
            mask: Constrained error components ``(x, y, z, rx, ry, rz)`` in the target frame, 1 constrained and 0 free,
                ``[6]`` or ``[..., 6]``: ``(1, 1, 1, 0, 0, 0)`` position only, ``(1, 1, 1, 1, 1, 0)`` free spin about the
                tool's z axis. Default: all constrained.
            near: Current joints ``[..., dof]`` (broadcast against the targets): the answer is the converged in-limit
                solution nearest to them (:meth:`solve_near`).

        Returns:
            :class:`IKSolution` with every field ``[...]`` (``theta [..., dof]``): ``theta`` always finite and within
            the limits, ``pos_err``/``rot_err`` of the returned ``theta`` (constrained components, m and rad).

        Raises:
            TypeError, ValueError: For bad targets or masks; NotFittedError before :meth:`fit`.
        """
        if self._map is None and near is None and self._full_compiled(target, mask):
            return self._solve_compiled_full(target)  # the batch-1 path: no torch call before the kernel
        with torch.no_grad():
            if self._map is None:
                return self._solve_chain(target, mask, near)
            sol = self._solve_chain(target, mask, self._chain_joints(near, "near"))
            return self._readings(sol, target, mask, "PoseIK.solve")

    def _full_compiled(self, target: object, mask: object) -> bool:
        """Whether ``target`` is a float64 CPU batch of full poses for the fitted compiled backend."""
        return (
            mask is None and isinstance(target, Tensor) and target.dtype == torch.float64 and target.ndim >= 2
            and target.shape[-2:] == (4, 4) and self._backend != "torch" and _numba.ENV_ENABLED
            and target.device.type == "cpu" and "feature_" in self._buffers
        )

    def _solve_chain(self, target: Tensor, mask: Tensor | None, near: Tensor | None) -> IKSolution:
        if near is not None:
            return self._solve_near(target, mask, near, "PoseIK.solve")
        if self._full_compiled(target, mask):
            return self._solve_compiled_full(target)
        goal, mask, lead = self._prepare(target, mask, "PoseIK.solve")
        flat, m = goal.reshape(-1, 4, 4), mask.reshape(-1, 6)
        dof = self._kin.dof
        if flat.shape[0] == 0:
            return IKSolution.empty(lead, dof, goal)
        partial = (m == 0).any(-1)
        full = (m[:, 3:] != 0).all(-1)
        if self._use_compiled(flat):
            from torchik.ik import _compiled as c

            rec = self._compiled()
            g = np.ascontiguousarray(flat.cpu().numpy(), dtype=np.float64)
            theta, ok, d2, iters, seeds, pe, re = c.solve(
                g, np.ascontiguousarray(m.cpu().numpy(), dtype=np.float64), partial.cpu().numpy(), *rec[:3]
            )
            out = [torch.from_numpy(a) for a in (theta, ok, d2, iters, seeds, pe, re)]
            out = [o.to(flat.dtype) if o.is_floating_point() else o for o in out]
            theta, ok, d2, iters, seeds, pe, re = out
        else:
            tables, b = self._tables(flat.dtype, flat.device)
            parts = [
                _torch.solve(self._kin, flat[i : i + _torch.CHUNK], m[i : i + _torch.CHUNK],
                             partial[i : i + _torch.CHUNK], tables, b, self.settings)
                for i in range(0, flat.shape[0], _torch.CHUNK)
            ]
            theta, ok, d2, iters, seeds, pe, re = (torch.cat(x) for x in zip(*parts))
        inside = d2.to(flat.device) <= self._radius2(full).to(d2)
        sol = IKSolution(theta, ok, inside, pe, re, iters, seeds)
        return sol.to(flat.device).reshape(lead)

    def _chain_joints(self, theta: object, name: str) -> object:
        """Readings as the chain's joints, ``θ + Δq(θ)`` on a calibrated robot (bad input passes on, to be refused
        with the engine's own message)."""
        if self._map is None or not isinstance(theta, Tensor) or not theta.is_floating_point():
            return theta
        if theta.ndim == 0 or theta.shape[-1] != self._kin.dof or not bool(torch.isfinite(theta).all()):
            return theta
        with torch.no_grad():
            return self._map.joint_map(theta)

    def _readings(self, sol: IKSolution, target: Tensor, mask: Tensor | None, owner: str, slots: bool = False) -> IKSolution:
        """The chain's answer ``φ`` as readings ``θ`` (``θ + Δq(θ) = φ``, within the limits) and their errors on the
        calibrated robot; ``converged`` where those are within the tolerances (1e-3 of slack for the inverse's
        rounding).

        Float64 CPU answers take the correction's NumPy path. A row whose inverse lands within the limits and leaves
        a gap ``θ + Δq(θ) − φ`` whose effect on the pose (at most ``L`` times its 1-norm) is below 1e-3 of the
        tolerance keeps the chain's errors at ``φ``, which are then the calibrated robot's at ``θ``; the other rows
        are measured again on the calibrated robot.
        """
        dof = self._kin.dof
        flat = sol.theta.reshape(-1, dof)
        if flat.shape[0] == 0:
            return sol
        fast = None
        if flat.device.type == "cpu" and flat.dtype == torch.float64:
            phi = flat.detach().numpy()
            fast = self._map.numpy_inverse(np.nan_to_num(phi) if slots else phi, *self._exact_bounds())
            if fast is not None and not slots and bool(fast[1].all()):
                # every row exact and within the limits: the chain's errors stand, and no torch call is needed
                return sol._replace(theta=torch.from_numpy(fast[0]).reshape(sol.theta.shape))
        valid = torch.isfinite(flat).all(-1)
        with torch.no_grad():
            if fast is not None:
                raw, exact = torch.from_numpy(fast[0]), torch.from_numpy(fast[1])
            else:
                raw, exact = self._map.inverse(flat.nan_to_num(0.0)), torch.zeros_like(valid)
            b = _torch.bounds(self._kin, flat.dtype, flat.device)
            theta = _torch.project(raw, b)
            again = valid & ~(exact & (theta == raw).all(-1))
            pe, re = sol.pos_err.reshape(-1).clone(), sol.rot_err.reshape(-1).clone()
            if bool(again.any()):
                goal, m, _ = self._prepare(target, mask, owner)
                goal, m = goal.reshape(-1, 4, 4), m.reshape(-1, 6)
                if slots:
                    k = flat.shape[0] // max(goal.shape[0], 1)
                    goal, m = goal.repeat_interleave(k, 0), m.repeat_interleave(k, 0)
                g, mk = goal[again], m[again]
                partial = (mk == 0).any(-1)
                pe[again], re[again] = _torch.final_error(self.robot, theta[again], g, mk, partial, b, bool(partial.any()))
        tol, rot_tol = self.settings.position_tol(b.length), self.settings.rot_tol
        ok = sol.converged.reshape(-1) & (pe <= tol * (1 + 1e-3)) & (re <= rot_tol * (1 + 1e-3))
        theta = torch.where(valid[:, None], theta, flat)
        lead = sol.converged.shape
        return sol._replace(theta=theta.reshape(*lead, dof), converged=ok.reshape(lead), pos_err=pe.reshape(lead),
                            rot_err=re.reshape(lead))

    def _exact_bounds(self) -> tuple[np.ndarray, np.ndarray, float]:
        """``(lower, upper, gap)`` for :meth:`_readings`' NumPy path: the limits (none for continuous joints) and the
        largest 1-norm of the inverse's gap whose effect on the pose (at most ``L`` times it) is 1e-3 of the tolerance."""
        check = self._records.get("np_check")
        if check is None:
            lo, hi = self._kin.joint_limits.detach().to(torch.float64).cpu().numpy().T
            free = np.array([t == "continuous" for t in self._kin.joint_types])
            tol = min(self.settings.position_tol(self.length), self.settings.rot_tol * self.length)
            check = (np.where(free, -np.inf, lo), np.where(free, np.inf, hi), 1e-3 * tol / self.length)
            self._records["np_check"] = check
        return check

    def _solve_compiled_full(self, target: Tensor) -> IKSolution:
        """:meth:`solve` of full float64 CPU poses on the compiled backend, in NumPy around the kernel (the torch
        calls of the general path cost more than the kernel itself at batch 1)."""
        c = _compiled_kernels()
        lead = target.shape[:-2]
        g = (target.detach() if target.requires_grad else target).numpy()
        if g.ndim != 3:
            g = g.reshape(-1, 4, 4)
        g = np.ascontiguousarray(g)
        if not c.rigid_ok(g, RIGID_TOL):
            check_pose_targets(target, "PoseIK.solve")  # says what is wrong
        n = g.shape[0]
        if n == 0:
            return IKSolution.empty(tuple(lead), self._kin.dof, target)
        rec = self._compiled()
        masks, partials = self._full_masks(n)
        theta, ok, d2, iters, seeds, pe, re = c.solve(g, masks, partials, *rec[:3], rec.entry)
        t = torch.from_numpy
        sol = IKSolution(t(theta), t(ok), t(d2 <= rec.radius2), t(pe), t(re), t(iters), t(seeds))
        return sol if len(lead) == 1 else sol.reshape(tuple(lead))

    def _solve_all_compiled_full(self, target: Tensor, slots: int) -> IKSolution:
        """:meth:`solve_all` of full float64 CPU poses on the compiled backend, in NumPy around the kernel."""
        c = _compiled_kernels()
        lead = tuple(target.shape[:-2])
        g = (target.detach() if target.requires_grad else target).numpy()
        g = np.ascontiguousarray(g.reshape(-1, 4, 4))
        if not c.rigid_ok(g, RIGID_TOL):
            check_pose_targets(target, "PoseIK.solve_all")  # says what is wrong
        n, dof = g.shape[0], self._kin.dof
        if n == 0:
            return IKSolution.empty((*lead, slots), dof, target)
        self._ensure_siblings()
        rec = self._compiled()
        masks, partials = self._full_masks(n)
        theta, ok, steps, pe, re, used, _, d2 = c.solve_all(g, masks, partials, *rec[:3], self.settings.skip_radius,
                                                            self.settings.separation, slots)
        theta, ok, steps, pe, re = _pad_slots(slots, *map(torch.from_numpy, (theta, ok, steps, pe, re)))
        inside = np.repeat((d2 <= rec.radius2)[:, None], slots, 1)
        t = torch.from_numpy
        sol = IKSolution(theta, ok, t(inside), pe, re, steps, t(np.repeat(used[:, None], slots, 1)))
        return sol.reshape((*lead, slots))

    def _full_masks(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        """All-ones masks and no partial flags for ``n`` targets (kept between calls)."""
        cached = self._records.get("full_masks")
        if cached is None or cached[0].shape[0] < n:
            size = max(n, 64)
            cached = (np.ones((size, 6)), np.zeros(size, dtype=np.bool_))
            self._records["full_masks"] = cached
        return (cached[0], cached[1]) if n == cached[0].shape[0] else (cached[0][:n], cached[1][:n])

    @property
    def _radius2_full(self) -> float:
        return float(self.domain_radius_) ** 2

    def _refine_from(self, seeds: Tensor, goal: Tensor, m: Tensor, use: Tensor | None, stall: bool):
        """Seeds ``[B, M, dof]`` refined on the solver's backend: ``(theta, ok, steps, pos_err, rot_err)``."""
        partial = (m == 0).any(-1)
        if self._use_compiled(goal):
            from torchik.ik import _compiled as c

            rec = self._compiled()
            arrays = [np.ascontiguousarray(a.detach().cpu().numpy(), dtype=np.float64) for a in (seeds, goal, m)]
            use_np = None if use is None else np.ascontiguousarray(use.cpu().numpy())
            out = c.refine(*arrays, partial.cpu().numpy(), rec.arm, rec.params, stall, use_np)
            theta, ok, steps, pe, re = (torch.from_numpy(a) for a in out)
            return theta.to(goal.dtype), ok, steps, pe.to(goal.dtype), re.to(goal.dtype)
        _, b = self._tables(goal.dtype, goal.device)
        r = _torch.refine(self._kin, seeds, goal, m, partial, b, self.settings, stall=stall, use=use)
        return r.theta, r.converged, r.steps, r.pos_err, r.rot_err

    def _posture(self, theta, ok, q, goal, mask, pe, re):
        """Null-space posture for redundant targets (more joints than constrained components): ``posture_steps`` times,
        ``θ + (I − J⁺J)(q − θ)`` refined back onto the target, kept where it converges nearer to ``q``."""
        dof = self._kin.dof
        rows = (mask != 0).sum(-1)
        todo = ok & (rows < dof)
        if self.settings.posture_steps == 0 or not bool(todo.any()):
            return theta, pe, re
        idx = torch.nonzero(todo)[:, 0]
        th, g, mk, qq = theta[idx], goal[idx], mask[idx], q[idx]
        b = _torch.bounds(self._kin, th.dtype, th.device)
        for _ in range(self.settings.posture_steps):
            jac = self._kin.jacobian(th)
            rt = g[:, :3, :3].transpose(-1, -2)
            framed = torch.cat([rt @ jac[:, :3], rt @ jac[:, 3:]], dim=1)
            partial = (mk == 0).any(-1)
            jac = torch.where(partial[:, None, None], framed, jac) * mk[:, :, None]
            null = torch.eye(dof, dtype=th.dtype, device=th.device) - torch.linalg.pinv(jac) @ jac
            trial = _torch.project(th + (null @ (qq - th)[..., None])[..., 0], b)
            t2, ok2, _, pe2, re2 = self._refine_from(trial[:, None], g, mk, None, stall=False)
            t2, ok2, pe2, re2 = t2[:, 0], ok2[:, 0], pe2[:, 0], re2[:, 0]
            closer = ok2 & (self._distance(t2, qq) < self._distance(th, qq))
            th = torch.where(closer[:, None], t2, th)
            pe[idx] = torch.where(closer, pe2, pe[idx])
            re[idx] = torch.where(closer, re2, re[idx])
        theta = theta.clone()
        theta[idx] = th
        return theta, pe, re

    def _nearest_copy(self, theta: Tensor, q: Tensor) -> Tensor:
        """Each revolute joint of ``theta [..., M, dof]`` moved by a multiple of 2π towards ``q [..., 1, dof]`` while it
        stays within its limits (limits wider than 2π hold several copies of one configuration)."""
        lo, hi = self._kin.joint_limits.to(theta).unbind(-1)
        revolute = torch.tensor([t == "revolute" for t in self._kin.joint_types], device=theta.device)
        turns = torch.round((q - theta) / (2 * math.pi))
        for k in (turns, turns - torch.sign(turns)):
            moved = theta + 2 * math.pi * k
            ok = (moved >= lo) & (moved <= hi) & revolute
            theta = torch.where(ok & (k != 0), moved, theta)
            turns = torch.round((q - theta) / (2 * math.pi))
        return theta

    def _joint_diff(self, a: Tensor, b: Tensor) -> Tensor:
        """``a − b`` with continuous joints wrapped (the only joints whose θ and θ ± 2π are one configuration)."""
        return _torch.angular_difference(a, b, _torch.bounds(self._kin, a.dtype, a.device).wrap)

    def _distance(self, a: Tensor, b: Tensor) -> Tensor:
        """Joint-space distance (Euclidean; continuous joints wrapped)."""
        return self._joint_diff(a, b).norm(dim=-1)

    def _solve_near(self, target, mask, near, owner: str) -> IKSolution:
        """:meth:`solve` with ``near``: ``q`` is the first seed; an answer from it within ``near_accept`` of ``q`` is
        taken as it is; the other targets refine ``q`` and the whole ``solve_all`` seed list and answer with the
        converged solution nearest to ``q`` (revolute joints moved by 2π towards ``q`` where the limits allow)."""
        goal, m, lead = self._prepare(target, mask, owner)
        dof = self._kin.dof
        q = check_theta(near, dof, lead, owner, "near").to(goal.dtype).reshape(-1, dof)
        flat, m = goal.reshape(-1, 4, 4), m.reshape(-1, 6)
        n = flat.shape[0]
        if n == 0:
            return IKSolution.empty(lead, dof, goal)
        b = _torch.bounds(self._kin, flat.dtype, flat.device)
        q0 = _torch.project(q, b)
        theta, ok, steps, pe, re = self._refine_from(q0[:, None], flat, m, None, stall=False)
        theta, ok, steps, pe, re = theta[:, 0], ok[:, 0], steps[:, 0], pe[:, 0], re[:, 0]
        seeds = torch.ones_like(steps)
        theta = self._nearest_copy(theta[:, None], q[:, None])[:, 0]
        accept = ok & (self._distance(theta, q) <= self.settings.near_accept)
        inside = torch.zeros(n, dtype=torch.bool, device=flat.device)
        rest = torch.nonzero(~accept)[:, 0]
        self._ensure_siblings()
        full = (m[:, 3:] != 0).all(-1)
        for lo in range(0, rest.numel(), _torch.CHUNK):
            idx = rest[lo : lo + _torch.CHUNK]
            g, mk = flat[idx], m[idx]
            cand = self._candidates(g, mk, (mk == 0).any(-1), _EVERY, streak=False)
            th = torch.cat([theta[idx, None], cand[0].to(theta)], 1)
            good = torch.cat([ok[idx, None], cand[1]], 1)
            th = self._nearest_copy(th, q[idx, None])
            # every copy moved towards q is a solution of the same pose: its errors are those of the original
            dist = torch.where(good, self._distance(th, q[idx, None]), math.inf)
            best = dist.argmin(-1)
            rows = torch.arange(idx.numel(), device=flat.device)
            hit = good[rows, best]
            theta[idx] = torch.where(hit[:, None], th[rows, best], theta[idx])
            pe_all = torch.cat([pe[idx, None], cand[3].to(pe)], 1)
            re_all = torch.cat([re[idx, None], cand[4].to(re)], 1)
            pe[idx] = torch.where(hit, pe_all[rows, best], pe[idx])
            re[idx] = torch.where(hit, re_all[rows, best], re[idx])
            ok[idx] = hit
            steps[idx] = steps[idx] + cand[6].to(steps)
            seeds[idx] = 1 + cand[5].to(seeds)
            inside[idx] = cand[7].to(flat.device) <= self._radius2(full[idx]).to(cand[7])
        theta, pe, re = self._posture(theta, ok, q, flat, m, pe, re)
        if bool(accept.any()):
            tables, tb = self._tables(flat.dtype, flat.device)
            d2 = _torch.candidates(flat[accept], m[accept], (m[accept] == 0).any(-1), tables, tb, self.settings)
            inside[accept] = d2.nearest_d2 <= self._radius2(full[accept]).to(d2.nearest_d2)
        sol = IKSolution(theta, ok, inside, pe, re, steps, seeds)
        return sol.to(flat.device).reshape(lead)

    @torch.no_grad()
    def solve_path(self, target: Tensor, q0: Tensor, *, mask: Tensor | None = None) -> "PathSolution":
        """Follow a path of targets: each pose solved near the previous answer (the first near ``q0``).

        A smooth joint-space path mapped through forward kinematics is recovered as it is on 6-joint arms and
        continuously on redundant ones. Where a pose cannot be reached continuously (a joint limit or a singularity
        forces another branch), ``jump`` is True for it: some joint moved by more than ``jump`` (a setting, rad or m).

        Args:
            target: Poses ``[..., N, 4, 4]`` (or positions ``[..., N, 3]``), N along the path.
            q0: The joints before the first pose ``[..., dof]``.
            mask: As in :meth:`solve` (``[6]``, or broadcast against ``[..., N, 6]``).

        Returns:
            :class:`PathSolution`: the fields of :class:`IKSolution` ``[..., N]`` and ``jump [..., N]``.
        """
        if self._map is None:
            return self._solve_path_chain(target, q0, mask)
        path = self._solve_path_chain(target, self._chain_joints(q0, "q0"), mask)
        sol = self._readings(IKSolution(*path[:-1]), target, mask, "PoseIK.solve_path")
        return PathSolution(*sol, path.jump)

    def _solve_path_chain(self, target: Tensor, q0: Tensor, mask: Tensor | None) -> "PathSolution":
        owner = "PoseIK.solve_path"
        goal, m, lead = self._prepare(target, mask, owner)
        if len(lead) == 0:
            raise ValueError(f"{owner}: target must have a path axis, shape [..., N, 4, 4] or [..., N, 3]")
        dof = self._kin.dof
        q = check_theta(q0, dof, lead[:-1], owner, "q0").to(goal.dtype)
        steps = []
        prev = q
        jumps = []
        for i in range(lead[-1]):
            pose = goal[..., i, :, :]
            sol = self._polished(self._solve_near(pose, m[..., i, :], prev, owner), pose, m[..., i, :])
            step = self._joint_step(sol.theta, prev)
            jumps.append(step > self.settings.jump)
            prev = torch.where(sol.converged[..., None], sol.theta, prev)
            steps.append(sol)
        fields = [torch.stack([getattr(s, f) for s in steps], dim=len(lead) - 1) for f in IKSolution._fields]
        return PathSolution(*fields, torch.stack(jumps, dim=len(lead) - 1))

    def _polished(self, sol: IKSolution, goal: Tensor, mask: Tensor) -> IKSolution:
        """Converged answers taken a few undamped steps further, to rounding level (near a singular pose a 1e-6 m
        tolerance leaves 1e-4 rad in the joints; a path is then recovered to far better than that)."""
        dof = self._kin.dof
        flat, g, mk = sol.theta.reshape(-1, dof), goal.reshape(-1, 4, 4), mask.reshape(-1, 6)
        ok = sol.converged.reshape(-1)
        if not bool(ok.any()):
            return sol
        b = _torch.bounds(self._kin, flat.dtype, flat.device)
        tight = (1e3 * torch.finfo(flat.dtype).eps) ** 2
        r = _torch.lm_rows(self._kin, flat[ok], g[ok], mk[ok], (mk[ok] == 0).any(-1), b, self.settings, stall=False,
                           max_iter=POLISH_ITERATIONS, tol2=tight * self.length**2, rot_tol2=tight, damping=0.0)
        theta, pe, re = flat.clone(), sol.pos_err.reshape(-1).clone(), sol.rot_err.reshape(-1).clone()
        better = r.pos_err <= pe[ok]
        theta[ok] = torch.where(better[:, None], r.theta, flat[ok])
        pe[ok], re[ok] = torch.where(better, r.pos_err, pe[ok]), torch.where(better, r.rot_err, re[ok])
        lead = sol.converged.shape
        return sol._replace(theta=theta.reshape(*lead, dof), pos_err=pe.reshape(lead), rot_err=re.reshape(lead))

    def _joint_step(self, a: Tensor, b: Tensor) -> Tensor:
        """Largest joint move (continuous joints wrapped)."""
        return self._joint_diff(a, b).abs().amax(-1)

    def _radius2(self, full: Tensor) -> Tensor:
        r = torch.where(full.cpu(), self.domain_radius_.cpu(), self.position_radius_.cpu()) ** 2
        return r.to(full.device)

    @torch.no_grad()
    def solve_all(self, target: Tensor, *, max_solutions: int = 8, mask: Tensor | None = None) -> IKSolution:
        """Distinct solutions of every target, from its seed list (:mod:`torchik.ik.spec`, Siblings) refined seed by seed.

        Two solutions are distinct when some joint differs by more than ``separation`` (modulo 2π for revolute and
        continuous joints: the same arm configuration).

        Args:
            target: Poses ``[..., 4, 4]`` or positions ``[..., 3]``.
            max_solutions: S, the number of solution slots.
            mask: As in :meth:`solve`.

        Returns:
            :class:`IKSolution` with a solutions axis: ``theta [..., S, dof]`` (invalid slots NaN), ``converged [..., S]``
            (the valid mask; valid solutions first, in seed order), ``pos_err``/``rot_err``/``iterations [..., S]``,
            ``in_domain [..., S]`` (the target's), ``seeds [..., S]`` (seeds refined for the target).
        """
        sol = self._solve_all_chain(target, max_solutions, mask)
        if self._map is None:
            return sol
        return self._readings(sol, target, mask, "PoseIK.solve_all", slots=True)

    def _solve_all_chain(self, target: Tensor, max_solutions: int, mask: Tensor | None) -> IKSolution:
        if isinstance(max_solutions, bool) or not isinstance(max_solutions, int) or max_solutions < 1:
            raise ValueError(f"PoseIK.solve_all: max_solutions must be an int >= 1, got {max_solutions!r}")
        if self._full_compiled(target, mask):
            return self._solve_all_compiled_full(target, max_solutions)
        goal, mask, lead = self._prepare(target, mask, "PoseIK.solve_all")
        flat, m = goal.reshape(-1, 4, 4), mask.reshape(-1, 6)
        dof, s = self._kin.dof, max_solutions
        if flat.shape[0] == 0:
            return IKSolution.empty((*lead, s), dof, goal)
        partial = (m == 0).any(-1)
        full = (m[:, 3:] != 0).all(-1)
        self._ensure_siblings()
        chunks = [self._candidates(flat[i : i + _torch.CHUNK], m[i : i + _torch.CHUNK], partial[i : i + _torch.CHUNK], s)
                  for i in range(0, flat.shape[0], _torch.CHUNK)]
        picked, kept, iters, pos_err, rot_err, used, _, d2 = (
            chunks[0] if len(chunks) == 1 else (torch.cat(x) for x in zip(*chunks))
        )
        picked, kept, iters, pos_err, rot_err = _pad_slots(s, picked, kept, iters, pos_err, rot_err)
        cast = goal.dtype
        picked, pos_err, rot_err = picked.to(cast), pos_err.to(cast), rot_err.to(cast)
        inside = (d2 <= self._radius2(full).to(d2))[:, None].expand(-1, s)
        seeds = used.to(iters.device)[:, None].expand(-1, s)
        sol = IKSolution(picked, kept, inside, pos_err, rot_err, iters, seeds)
        return sol.to(goal.device).reshape((*lead, s))

    def _ensure_siblings(self) -> None:
        """Build the sibling table on first use (it costs a few seconds, which ``solve`` alone never needs)."""
        if self.sibling_.shape[1] == 0 and self.settings.siblings > 0 and self.settings.sibling_sources > 0:
            master = _torch.Tables(*(getattr(self, n + "_").detach().cpu() for n in _TABLES))
            built = _torch.with_siblings(self._kin, master, self.settings)
            device = self.feature_.device
            for name in ("sibling", "sibling_ok", "sibling_map"):
                self.register_buffer(name + "_", getattr(built, name).to(device).contiguous())
            self._records = {}

    def _candidates(self, goal, mask, partial, limit: int, streak: bool = True):
        """The first ``limit`` solutions of ``solve_all`` in the order found, ``(theta [B, S, dof] (NaN past the
        solutions), valid [B, S], steps, pos_err, rot_err [B, S], seeds refined [B], LM steps spent [B], nearest squared
        feature distance [B])``, S = ``limit`` (at most the number of seeds); float64 on the compiled backend.
        ``streak=False`` ignores ``fail_streak`` (``near`` wants the nearest of all the solutions)."""
        if self._use_compiled(goal):
            from torchik.ik import _compiled as c

            tables, arm, params = self._compiled()[:3]
            g = np.ascontiguousarray(goal.cpu().numpy(), dtype=np.float64)
            mk = np.ascontiguousarray(mask.cpu().numpy(), dtype=np.float64)
            out = c.solve_all(g, mk, partial.cpu().numpy(), tables, arm,
                              params if streak else params._replace(fail_streak=0), self.settings.skip_radius,
                              self.settings.separation, limit)
            return tuple(torch.from_numpy(a) for a in out)
        tables, b = self._tables(goal.dtype, goal.device)
        s = self.settings if streak else self.settings.replace(fail_streak=0)
        return _torch.solve_all(self._kin, goal, mask, partial, tables, b, s, limit)

    def forward(self, target: Tensor, *, mask: Tensor | None = None, near: Tensor | None = None) -> Tensor:
        """Joint angles of :meth:`solve`, differentiable with respect to the target.

        The gradient is the implicit-function theorem's at the solution, ``dθ = J⁺ ξ`` with ``ξ`` the target's twist
        (the constrained components, in the target frame, for a partial mask) and ``J⁺`` the minimum-norm
        pseudo-inverse of the matching Jacobian rows. Meaningful where ``converged`` is True.

        Shape:
            - target: ``[..., 4, 4]`` or ``[..., 3]``
            - output: ``[..., dof]``
        """
        sol = self._solve_chain(target, mask, self._chain_joints(near, "near"))
        theta = sol.theta
        if theta.numel() == 0:
            return theta
        goal, m, lead = self._prepare(target, mask, "PoseIK.forward")
        dof = self._kin.dof
        with torch.no_grad():
            flat = theta.reshape(-1, dof)
            g, mk = goal.reshape(-1, 4, 4), m.reshape(-1, 6)
            partial = (mk == 0).any(-1)
            b = _torch.bounds(self._kin, flat.dtype, flat.device)
            tight = (1e3 * torch.finfo(flat.dtype).eps) ** 2
            polished = _torch.lm_rows(
                self._kin, flat, g, mk, partial, b, self.settings, stall=False, max_iter=POLISH_ITERATIONS,
                tol2=tight * self.length**2, rot_tol2=tight, damping=0.0,
            ).theta.reshape(theta.shape)
            theta = torch.where(sol.converged[..., None], polished, theta)
            jac = self._kin.jacobian(theta)
            rt = g[:, :3, :3].transpose(-1, -2).reshape(*lead, 3, 3)
            framed = torch.cat([rt @ jac[..., :3, :], rt @ jac[..., 3:, :]], dim=-2)
            jac = torch.where(partial.reshape(*lead, 1, 1), framed, jac) * m[..., :, None]
        theta = _ImplicitIK.apply(target, theta, jac, m)
        # a calibrated robot: readings θ with θ + Δq(θ) = φ, differentiable through Δq
        return theta if self._map is None else self._map.inverse(theta)

    # ------------------------------------------------------------------ persistence
    def save(self, path: str | os.PathLike, *, overwrite: bool = False) -> None:
        """Write the solver (tables, settings, seed and the identity of its chain) to ``path``, atomically.

        The file is written next to ``path`` and renamed into place, so an interrupted save leaves the old file or
        none. It carries a digest of the chain it was fitted for and of its tensors, which :meth:`load` checks.

        Raises:
            ValueError: For a directory, a missing folder, an existing file without ``overwrite=True``, or an
                unwritable location; NotFittedError before :meth:`fit`.
        """
        self._check_fitted("PoseIK.save")
        target = check_output_path(path, overwrite, "PoseIK.save")
        tensors = {n: getattr(self, n + "_").detach().cpu() for n in _TABLES}
        chain = _chain_description(self._kin)
        state = {
            "format": _FORMAT,
            "robot": self._kin.name,
            "chain": chain,
            "chain_digest": _digest(chain),
            "tensors": tensors,
            "tensor_digest": _digest(tensors),
            "settings": self.settings.to_dict(),
            "seed": self.seed,
            "prototypes": self.prototypes,
            "samples": self.samples,
        }
        atomic_torch_save(state, target, "PoseIK.save")

    @classmethod
    def load(cls, path: str | os.PathLike, robot: Robot, *, backend: str = "auto") -> "PoseIK":
        """Read a solver written by :meth:`save` for ``robot`` (``torch.load(weights_only=True)``: no code runs).

        Raises:
            TypeError: If ``robot`` is not a :class:`Robot`.
            ValueError: If the file is unreadable, not a saved solver, of another format version, corrupted (digest
                mismatch, missing or malformed fields, non-finite tensors) or fitted for another chain (the message
                names what differs).
        """
        if not isinstance(robot, Robot):
            raise TypeError(f"PoseIK.load: robot must be a torchik Robot, got {type(robot).__name__}")
        where = str(path)
        try:
            state = torch.load(path, weights_only=True, map_location="cpu")
        except Exception as err:  # missing file, not a torch file, a pickle that needs code, a truncated file
            raise ValueError(f"PoseIK.load: cannot read a saved solver from {where!r}: {err}") from err
        if not isinstance(state, dict) or not str(state.get("format", "")).startswith("torchik."):
            raise ValueError(f"PoseIK.load: {where!r} is not a solver written by PoseIK.save")
        if state["format"] != _FORMAT:
            raise ValueError(
                f"PoseIK.load: {where!r} has format {state['format']!r}; this torchik reads {_FORMAT!r}. "
                "Fit the solver again (PoseIK(robot).fit().save(path) or torchik ik fit)"
            )
        for key, kind in (("chain", dict), ("tensors", dict), ("settings", dict), ("chain_digest", str),
                          ("tensor_digest", str), ("seed", int)):
            if not isinstance(state.get(key), kind):
                raise ValueError(f"PoseIK.load: {where!r} is corrupted: field {key!r} is missing or not a {kind.__name__}")
        chain, tensors = state["chain"], state["tensors"]
        if _digest(chain) != state["chain_digest"] or _digest(tensors) != state["tensor_digest"]:
            raise ValueError(f"PoseIK.load: {where!r} is corrupted: its digest does not match its contents")
        missing = [n for n in _TABLES if not isinstance(tensors.get(n), Tensor)]
        if missing:
            raise ValueError(f"PoseIK.load: {where!r} is corrupted: tensors {missing} are missing")
        for n in _TABLES:
            if tensors[n].is_floating_point() and not bool(torch.isfinite(tensors[n]).all()):
                raise ValueError(f"PoseIK.load: {where!r} is corrupted: tensor {n!r} has NaN or inf")
        diff = _chain_difference(chain, robot)
        if diff is not None:
            raise ValueError(
                f"PoseIK.load: {where!r} was fitted for another arm ({state.get('robot')!r}) than {robot.name!r}: {diff}"
            )
        try:
            settings = IKSettings(**state["settings"])
        except (TypeError, ValueError) as err:
            raise ValueError(f"PoseIK.load: {where!r} has invalid settings: {err}") from err
        dof = robot.dof
        t = _torch.Tables(*(tensors[n] for n in _TABLES))
        q = t.feature.shape[0]
        shapes_ok = (
            t.feature.shape == (q, 9) and t.theta.shape == (q, dof) and t.pose.shape == (q, 3, 4)
            and t.rank_map.shape == (q, dof, 6) and t.seed_map.shape == (q, dof, 6) and t.restarts.ndim == 2
            and t.restarts.shape[1] == dof and t.start.ndim == 1 and t.centres.shape == (t.start.shape[0] - 1, 9)
            and t.sibling.ndim == 3 and t.sibling.shape[::2] == (q, dof) and t.sibling_ok.shape == t.sibling.shape[:2]
            and t.sibling_ok.dtype == torch.bool and t.sibling_map.shape == (*t.sibling.shape, 6)
        )
        if not shapes_ok:
            raise ValueError(f"PoseIK.load: {where!r} is corrupted: its tables have inconsistent shapes")
        solver = cls(robot, prototypes=state.get("prototypes"), samples=state.get("samples"), seed=state["seed"],
                     backend=backend, settings=settings)
        solver._set_tables(t)
        return solver.to(robot.device)


def _pad_slots(slots: int, *fields: Tensor) -> tuple[Tensor, ...]:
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


def compiled_arm(robot: Robot, s: IKSettings) -> tuple:
    """The compiled backend's :class:`~torchik.ik._compiled.Arm` and :class:`~torchik.ik._compiled.Params`."""
    from torchik.ik import _compiled as c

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
        int(s.all_seeds), int(s.stages), int(s.stage_iter), int(s.fail_streak), int(s.branches),
    )
    return arm, params


def check_output_path(path: object, overwrite: bool, owner: str) -> Path:
    """Check before any work that ``path`` can be written (a file in an existing, writable folder)."""
    if not isinstance(path, (str, os.PathLike)):
        raise TypeError(f"{owner}: path must be a str or os.PathLike, got {type(path).__name__}")
    target = Path(path)
    if target.is_dir():
        raise ValueError(f"{owner}: {str(target)!r} is a directory; expected a file path")
    if not target.parent.is_dir():
        raise ValueError(f"{owner}: the folder {str(target.parent)!r} does not exist")
    if target.exists() and not overwrite:
        raise ValueError(f"{owner}: {str(target)!r} exists; pass overwrite=True (--overwrite) to replace it")
    if not os.access(target.parent, os.W_OK):
        raise ValueError(f"{owner}: the folder {str(target.parent)!r} is not writable")
    return target


def atomic_torch_save(obj: object, target: Path, owner: str) -> None:
    """``torch.save`` to a temporary file beside ``target``, then an atomic rename."""
    fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            torch.save(obj, f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, target)
    except OSError as err:
        Path(tmp).unlink(missing_ok=True)
        raise ValueError(f"{owner}: cannot write {str(target)!r}: {err}") from err
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


BYTES_PER_SAMPLE = 64 * 8
"""Peak bytes per joint sample while :meth:`PoseIK.fit` runs (samples, poses, features, K-means buffers: measured
about 400 on the UR5, rounded up)."""


def _check_memory(n: int, dof: int, owner: str) -> None:
    """Refuse a fit whose samples cannot fit in the memory available now (one clear error, not a crash in torch)."""
    need = n * (BYTES_PER_SAMPLE + 16 * dof)
    try:
        avail = os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):  # not on Linux: no check
        return
    if need > avail:
        raise ValueError(
            f"{owner}: samples={n} needs about {need / 2**30:.1f} GiB while {avail / 2**30:.1f} GiB are available; "
            "use fewer samples"
        )


def _domain_radius(features: Tensor) -> Tensor:
    """Twice the largest distance from a prototype to its nearest neighbour (the ``in_domain`` radius)."""
    if features.shape[0] < 2:
        return features.new_tensor(float("inf"))
    best = []
    for lo in range(0, features.shape[0], 1024):
        d2 = torch.cdist(features[lo : lo + 1024], features).pow(2)
        idx = torch.arange(lo, min(lo + 1024, features.shape[0]))
        d2[idx - lo, idx] = float("inf")
        best.append(d2.min(-1).values)
    return 2.0 * torch.cat(best).max().sqrt()


class _ImplicitIK(torch.autograd.Function):
    """θ(T) with the implicit-function gradient ``dθ = J⁺ ξ``.

    ``ξ`` is the target's twist (``δp``, and ``δω`` with ``δR = [δω]× R``), rotated into the target frame and masked
    like the rows of ``jac`` for a partial mask; the backward pass maps ``g = J⁺ᵀ ∂L/∂θ`` back to the target's entries:
    ``∂L/∂p = g_p`` and ``∂L/∂R = ½ [g_ω]× R`` (the adjoint of ``δR ↦ vee(skew(δR Rᵀ))``).
    """

    @staticmethod
    def forward(ctx, target: Tensor, theta: Tensor, jac: Tensor, mask: Tensor) -> Tensor:
        ctx.save_for_backward(target, jac, mask)
        return theta.clone()

    @staticmethod
    def backward(ctx, grad_theta: Tensor):
        target, jac, mask = ctx.saved_tensors
        j = jac.reshape(-1, *jac.shape[-2:])
        mk = mask.reshape(-1, 6)
        eye = torch.diag_embed(1.0 - mk)  # free rows: an identity block keeps the Gram matrix invertible
        gram = j @ j.transpose(-1, -2) + eye
        rhs = j @ grad_theta.reshape(-1, j.shape[-1], 1)
        g = solve_normal_equations(gram, rhs, warn=False, what="implicit IK gradient").solution[..., 0] * mk
        position = target.shape[-1] != 4 or target.ndim < 2 or target.shape[-2] != 4
        if position:
            rot = torch.eye(3, dtype=g.dtype, device=g.device).expand(g.shape[0], 3, 3)
        else:
            rot = target.reshape(-1, 4, 4)[:, :3, :3]
        partial = (mk == 0).any(-1)
        # rows were rotated into the target frame (R*ᵀ): back to the base frame
        gp = torch.where(partial[:, None], (rot @ g[:, :3, None])[..., 0], g[:, :3])
        gw = torch.where(partial[:, None], (rot @ g[:, 3:, None])[..., 0], g[:, 3:])
        if position:
            return gp.reshape(target.shape), None, None, None
        wx, wy, wz = gw.unbind(-1)
        zero = torch.zeros_like(wx)
        skew = torch.stack([zero, -wz, wy, wz, zero, -wx, -wy, wx, zero], dim=-1).reshape(-1, 3, 3)
        grad = torch.zeros_like(target).reshape(-1, 4, 4)
        grad[:, :3, 3] = gp
        grad[:, :3, :3] = 0.5 * skew @ rot
        return grad.reshape(target.shape), None, None, None
