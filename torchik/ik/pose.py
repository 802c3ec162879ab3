"""``PoseIK``: pose inverse kinematics for any serial arm, learned seeds refined by bounded Levenberg-Marquardt.

A K-means quantizer fitted on joint-space samples ``[pose feature; θ]`` stores prototypes whose θ parts lie on every
branch of the inverse map. A query takes the prototypes nearest to its pose, corrects them by their local linear
model and refines them in the order of :mod:`torchik.ik.spec`, on the compiled backend (numba) or the torch one
(CPU and CUDA, float32 and float64): one algorithm, two implementations.

:class:`PoseIK` holds the settings and the tables and dispatches; the jobs live beside it: the backends and their
caches (:mod:`torchik.ik.backends`), solver files (:mod:`torchik.ik.files`), ``near``, posture and paths
(:mod:`torchik.ik.motion`), the calibrated-robot edge (:mod:`torchik.ik.calibrated`) and the differentiable
``forward`` (:mod:`torchik.ik.implicit`).
"""

from __future__ import annotations

import math
import operator
import os
import warnings

import torch
from torch import Tensor, nn

from torchik._progress import Progress
from torchik.exceptions import NotFittedError
from torchik.geometry import pose_feature
from torchik.ik import _torch, backends, calibrated, files, implicit, motion, tables
from torchik.ik.backends import Caches
from torchik.ik.checks import POSITION_MASK, check_mask, check_pose_targets, check_position_targets
from torchik.ik.checks import position_targets
from torchik.ik.solution import IKSolution, PathSolution
from torchik.ik.spec import IKSettings, default_prototypes
from torchik.robots import Robot

__all__ = ["PoseIK"]

SAMPLES_PER_PROTOTYPE = 8
"""Joint samples per prototype that :meth:`PoseIK.fit` draws by default."""
FIT_ITERATIONS = 30
"""Lloyd iterations of the seed model (cells barely move after that)."""
MAX_SAMPLES = 50_000_000
"""Most joint samples :meth:`PoseIK.fit` accepts (each costs about 200 bytes while the seed model is fitted)."""

_TABLE_BUFFERS = operator.itemgetter(*(n + "_" for n in files.TABLES))
_SIBLINGS = ("sibling", "sibling_ok")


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
        backend: One of :data:`~torchik.ik.backends.BACKENDS`; may be changed after ``fit`` (``solver.backend = "torch"``).
        settings: An :class:`~torchik.ik.spec.IKSettings` record (default: its defaults).
        collision: A :class:`~torchik.collision.CollisionModel` of ``robot`` (None: no collision checks). With it,
            every answer is checked against the arm itself, and against the ``scene`` a query passes
            (:mod:`torchik.collision.ik`); the answers gain ``clearance``. It is saved with the solver.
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
        collision=None,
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
        self.collision = None if collision is None else _collision().check_collision(robot, collision)
        # The engine works on the chain; a calibrated robot's learned joint correction is applied at the edges
        # (readings in, readings out; see _readings). Kept out of nn.Module's registry: not part of the state.
        self.__dict__["_kin"] = robot.geometric
        self.__dict__["_map"] = robot.joint_map
        self.prototypes = prototypes
        self.samples = samples
        self.seed = seed
        self.settings = settings
        self.backend = backend
        self._caches = Caches()
        self._siblings: tuple[Tensor, ...] = ()

    # ------------------------------------------------------------------ state
    @property
    def backend(self) -> str:
        """The backend in use (see :data:`~torchik.ik.backends.BACKENDS`); ``"auto"`` reads ``"torch"`` for an arm whose
        mimic joints the compiled kernels cannot express (:attr:`Robot.exports_serial_chain`)."""
        return self._backend

    @backend.setter
    def backend(self, value: str) -> None:
        value = backends.check_backend(value)
        if value != "torch" and not self._kin.exports_serial_chain:
            # mimic joints that the compiled kernels' chain arrays cannot express (a leader moving two joints,
            # a multiplier other than ±1): the torch backend runs any coupling
            if value == "compiled":
                raise ValueError(f"PoseIK: backend 'compiled' cannot run {self._kin.name!r}'s mimic joints "
                                 "(see Robot.exports_serial_chain); use backend='torch' or 'auto'")
            value = "torch"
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
    def fit(self, theta: Tensor | None = None, *, progress: bool = False) -> "PoseIK":
        """Fit the seed model on joint samples and build the seed tables and the sibling table.

        The quantizer is fitted on ``[feature; θ · L / 2π]``, so that a joint distance of 2π weighs like a feature
        distance of the reach and prototypes of different branches stay apart. Each prototype's θ is projected onto
        the limits and keyed by the pose it actually reaches (a cell mean is not a kinematic pair). The sibling
        table (the other solutions of each prototype's pose, :func:`torchik.ik.tables.sibling_table`), which
        :meth:`solve_all`, ``near`` and :meth:`solve_path` read, is built here and saved with the solver (seconds:
        the whole fit took 4.8 s on the UR5 and 6.3 s on the iiwa 14 on one idle thread with the compiled
        backend, 2026-12-22).

        Args:
            theta: Joint samples to fit on, e.g. configurations the robot uses. Default: ``samples`` uniform within
                the limits. Shape ``[N, dof]``.
            progress: Show the stages on stderr (:class:`torchik._progress.Progress`: a bar on a terminal, plain
                lines otherwise); quiet by default, ``torchik ik fit`` shows them unless ``--quiet``.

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
        x = torch.cat([pose_feature(robot.fk_pose(theta, check_finite=False), length), scale * theta], dim=-1)
        with Progress(2, f"PoseIK.fit {robot.name}", enabled=progress, unit="stage") as bar:
            km = KMeans(units, max_iter=FIT_ITERATIONS, seed=self.seed).fit(x)
            bar.update(1, f"seed model: {units} prototypes")
            proto = _torch.project(km.prototypes.detach()[:, 9:] / scale, b)
            feature = pose_feature(robot.fk_pose(proto, check_finite=False), length)
            g = torch.Generator().manual_seed(self.seed + 1 if self.seed < 2**63 - 1 else 0)
            restarts = lo + (hi - lo) * torch.rand(self.settings.restarts, dof, generator=g, dtype=torch.float64)
            seeded = tables.seed_tables(robot, feature, proto, restarts, self.settings, self.seed)
            bar.update(1, "seed tables")
            wanted = backends.wants_siblings(self.settings)
            with Progress(tables.SIBLING_STEPS, f"PoseIK.fit {robot.name} sibling table", enabled=progress and wanted,
                          unit="stage") as sib:
                self._set_tables(backends.sibling_tables(robot, seeded, self.settings, self._backend,
                                                         step=lambda what: sib.update(1, what)))
        return self

    def _set_tables(self, t: _torch.Tables) -> None:
        """Register ``fit``'s seed tables as buffers; the sibling fields of ``t`` become the sibling table beside
        them (saved with them by :meth:`save`)."""
        for name in files.TABLES:
            self.register_buffer(name + "_", getattr(t, name).contiguous())
        self.register_buffer("domain_radius_", _domain_radius(t.feature))
        self.register_buffer("position_radius_", _domain_radius(t.feature[:, :3]))
        self._siblings = tuple(getattr(t, name).contiguous() for name in _SIBLINGS)
        self._caches = Caches()

    def _table_tensors(self) -> tuple[Tensor, ...]:
        """The fields of :class:`torchik.ik._torch.Tables`: the buffers, then the sibling table."""
        return _TABLE_BUFFERS(self._buffers) + self._siblings

    def _ensure_siblings(self) -> None:
        """Build the sibling table where the solver has none that its settings read: only after ``settings`` were
        changed to read one (:meth:`fit` and :meth:`load` build it), with a warning, since it takes seconds."""
        if self._siblings[0].shape[1] == 0 and backends.wants_siblings(self.settings):
            warnings.warn(
                "PoseIK: the solver's settings now read a sibling table, which it was fitted without; building it "
                "(seconds). Fit the solver with these settings to build it once, in fit", stacklevel=3,
            )
            self._build_siblings()

    def _build_siblings(self) -> None:
        robot = self._kin.to(dtype=torch.float64, device="cpu")
        master = _torch.Tables(*(t.detach().cpu() for t in self._table_tensors()))
        full = backends.sibling_tables(robot, master, self.settings, self._backend)
        self._siblings = tuple(getattr(full, name).contiguous() for name in _SIBLINGS)

    def _torch_tables(self, dtype: torch.dtype, device: torch.device) -> tuple[_torch.Tables, _torch.Bounds]:
        """The tables and bounds for the torch backend in ``dtype`` on ``device``."""
        return self._caches.torch_tables(self._table_tensors(), self._kin, self.settings, dtype, device)

    def _record(self) -> backends.CompiledRecord:
        """The compiled backend's record of the tables, the arm and the settings (rebuilt when one changed)."""
        buffers = self._buffers  # not getattr: nn.Module's attribute lookup costs more than the whole check
        return self._caches.compiled_record(_TABLE_BUFFERS(buffers) + self._siblings, self._kin, self.settings,
                                            buffers["domain_radius_"])

    def _full_compiled(self, target: object, mask: object) -> bool:
        """Whether ``target`` is a float64 CPU batch of full poses for the fitted compiled backend."""
        return backends.full_compiled(self._backend, target, mask) and "feature_" in self._buffers

    def _radius2(self, full: Tensor) -> Tensor:
        r = torch.where(full.cpu(), self.domain_radius_.cpu(), self.position_radius_.cpu()) ** 2
        return r.to(full.device)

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
    def solve(self, target: Tensor, *, mask: Tensor | None = None, near: Tensor | None = None, scene=None,
              margin: float = 0.0) -> IKSolution:
        """Solve pose (or position) IK.

        Args:
            target: Poses ``[..., 4, 4]`` in the base frame, or positions ``[..., 3]`` (position-only).
            mask: Constrained error components ``(x, y, z, rx, ry, rz)`` in the target frame, 1 constrained and 0 free,
                ``[6]`` or ``[..., 6]``: ``(1, 1, 1, 0, 0, 0)`` position only, ``(1, 1, 1, 1, 1, 0)`` free spin about the
                tool's z axis. Default: all constrained.
            near: Current joints ``[..., dof]`` (broadcast against the targets): the answer is the converged in-limit
                solution nearest to them (:meth:`solve_near`).
            scene: Obstacles (:class:`~torchik.collision.Scene`, the target's dtype and device) the answer must
                clear; needs ``collision``. Self-collision is checked whenever the solver has a collision model.
            margin: Least clearance (m, >= 0) of a free answer; needs ``collision``.

        Returns:
            :class:`IKSolution` with every field ``[...]`` (``theta [..., dof]``): ``theta`` always finite and within
            the limits, ``pos_err``/``rot_err`` of the returned ``theta`` (constrained components, m and rad). With a
            collision model, a free answer where the seeds, the branches or (on redundant targets) the null space
            hold one (:mod:`torchik.collision.ik`); ``converged`` then also requires ``clearance > margin``.

        Raises:
            TypeError, ValueError: For bad targets, masks, scenes or margins (a scene or margin without a collision
                model); NotFittedError before :meth:`fit`.
        """
        if self.collision is not None or scene is not None or margin != 0:
            margin = _collision().check_query(self, target, scene, margin, "PoseIK.solve")
            with torch.no_grad():
                plain = self._solve_chain(target, mask, near)
                return _collision().solve(self, plain, target, mask, near, scene, margin, "PoseIK.solve")
        if self._map is None and near is None and self._full_compiled(target, mask):
            return backends.solve_full(self, target)  # the batch-1 path: no torch call before the kernel
        with torch.no_grad():
            if self._map is None:
                return self._solve_chain(target, mask, near)
            sol = self._solve_chain(target, mask, calibrated.chain_joints(self, near))
            return calibrated.readings(self, sol, target, mask, "PoseIK.solve")

    def _solve_chain(self, target: Tensor, mask: Tensor | None, near: Tensor | None) -> IKSolution:
        if near is not None:
            return motion.solve_near(self, target, mask, near, "PoseIK.solve")
        if self._full_compiled(target, mask):
            return backends.solve_full(self, target)
        goal, mask, lead = self._prepare(target, mask, "PoseIK.solve")
        flat, m = goal.reshape(-1, 4, 4), mask.reshape(-1, 6)
        if flat.shape[0] == 0:
            return IKSolution.empty(lead, self._kin.dof, goal)
        partial = (m == 0).any(-1)
        full = (m[:, 3:] != 0).any(-1)
        theta, ok, d2, iters, seeds, pe, re = backends.solve(self, flat, m, partial)
        inside = d2.to(flat.device) <= self._radius2(full).to(d2)
        sol = IKSolution(theta, ok, inside, pe, re, iters, seeds)
        return sol.to(flat.device).reshape(lead)

    @torch.no_grad()
    def solve_path(self, target: Tensor, q0: Tensor, *, mask: Tensor | None = None, scene=None,
                   margin: float = 0.0) -> "PathSolution":
        """Follow a path of targets: each pose solved near the previous answer (the first near ``q0``).

        A smooth joint-space path mapped through forward kinematics is recovered as it is on 6-joint arms and
        continuously on redundant ones. Where a pose cannot be reached continuously (a joint limit or a singularity
        forces another branch), ``jump`` is True for it: some joint moved by more than ``jump`` (a setting, rad or m).

        Args:
            target: Poses ``[..., N, 4, 4]`` (or positions ``[..., N, 3]``), N along the path.
            q0: The joints before the first pose ``[..., dof]``.
            mask: As in :meth:`solve` (``[6]``, or broadcast against ``[..., N, 6]``).
            scene, margin: As in :meth:`solve`: with a collision model each pose takes the free answer nearest to the
                previous one where there is one (:mod:`torchik.collision.ik`).

        Returns:
            :class:`PathSolution`: the fields of :class:`IKSolution` ``[..., N]`` and ``jump [..., N]``; with a
            collision model ``clearance [..., N]`` and ``collision [..., N]`` (no free answer found for the pose).
        """
        if self.collision is not None or scene is not None or margin != 0:
            margin = _collision().check_query(self, target, scene, margin, "PoseIK.solve_path")
            return motion.solve_path(self, target, q0, mask, scene=scene, margin=margin, free=_collision().solve)
        if self._map is None:
            return motion.solve_path(self, target, q0, mask)
        path = motion.solve_path(self, target, calibrated.chain_joints(self, q0), mask)
        sol = calibrated.readings(self, IKSolution(*path[:7]), target, mask, "PoseIK.solve_path")
        return PathSolution(*sol[:7], path.jump)

    @torch.no_grad()
    def solve_all(self, target: Tensor, *, max_solutions: int = 8, mask: Tensor | None = None, scene=None,
                  margin: float = 0.0) -> IKSolution:
        """Distinct solutions of every target, from its seed list (:mod:`torchik.ik.spec`, Siblings) refined seed by seed.

        On a 6R arm whose last three axes meet in a point, or whose second, third and fourth axes are parallel (most
        industrial arms, the UR family), a full pose's seed list starts with its solutions in closed form and, where
        that geometry is exact, ends there (``decouple``; :mod:`torchik.ik.decoupled`).

        Two solutions are distinct when some joint differs by more than ``separation`` (modulo 2π for revolute and
        continuous joints: the same arm configuration).

        Args:
            target: Poses ``[..., 4, 4]`` or positions ``[..., 3]``.
            max_solutions: S, the number of solution slots.
            mask: As in :meth:`solve`.
            scene, margin: As in :meth:`solve`: with a collision model every solution gets its ``clearance`` and only
                the free ones (``clearance > margin``) count as ``converged``.

        Returns:
            :class:`IKSolution` with a solutions axis: ``theta [..., S, dof]`` (invalid slots NaN), ``converged [..., S]``
            (the valid mask; valid solutions first, in seed order; with a collision model the colliding ones stay in
            their slots with ``converged`` False), ``pos_err``/``rot_err``/``iterations [..., S]``,
            ``in_domain [..., S]`` (the target's), ``seeds [..., S]`` (seeds refined for the target), ``clearance
            [..., S]`` with a collision model (NaN in the empty slots).
        """
        if self.collision is not None or scene is not None or margin != 0:
            margin = _collision().check_query(self, target, scene, margin, "PoseIK.solve_all")
            return _collision().solve_all(self, self._solve_all_chain(target, max_solutions, mask), scene, margin)
        sol = self._solve_all_chain(target, max_solutions, mask)
        if self._map is None:
            return sol
        return calibrated.readings(self, sol, target, mask, "PoseIK.solve_all", slots=True)

    def _solve_all_chain(self, target: Tensor, max_solutions: int, mask: Tensor | None) -> IKSolution:
        if isinstance(max_solutions, bool) or not isinstance(max_solutions, int) or max_solutions < 1:
            raise ValueError(f"PoseIK.solve_all: max_solutions must be an int >= 1, got {max_solutions!r}")
        if self._full_compiled(target, mask):
            return backends.solve_all_full(self, target, max_solutions)
        goal, mask, lead = self._prepare(target, mask, "PoseIK.solve_all")
        flat, m = goal.reshape(-1, 4, 4), mask.reshape(-1, 6)
        dof, s = self._kin.dof, max_solutions
        if flat.shape[0] == 0:
            return IKSolution.empty((*lead, s), dof, goal)
        partial = (m == 0).any(-1)
        full = (m[:, 3:] != 0).any(-1)
        chunk = _torch.CHUNK
        chunks = [backends.candidates(self, flat[i : i + chunk], m[i : i + chunk], partial[i : i + chunk], s)
                  for i in range(0, flat.shape[0], chunk)]
        picked, kept, iters, pos_err, rot_err, used, _, d2 = (
            chunks[0] if len(chunks) == 1 else (torch.cat(x) for x in zip(*chunks))
        )
        picked, kept, iters, pos_err, rot_err = backends.pad_slots(s, picked, kept, iters, pos_err, rot_err)
        cast = goal.dtype
        picked, pos_err, rot_err = picked.to(cast), pos_err.to(cast), rot_err.to(cast)
        inside = (d2 <= self._radius2(full).to(d2))[:, None].expand(-1, s)
        seeds = used.to(iters.device)[:, None].expand(-1, s)
        sol = IKSolution(picked, kept, inside, pos_err, rot_err, iters, seeds)
        return sol.to(goal.device).reshape((*lead, s))

    def forward(self, target: Tensor, *, mask: Tensor | None = None, near: Tensor | None = None) -> Tensor:
        """Joint angles of :meth:`solve`, differentiable with respect to the target.

        The gradient is the implicit-function theorem's at the solution, ``dθ = J⁺ ξ`` with ``ξ`` the target's twist
        (the constrained components, in the target frame, for a partial mask) and ``J⁺`` the minimum-norm
        pseudo-inverse of the matching Jacobian rows. Meaningful where ``converged`` is True.

        Shape:
            - target: ``[..., 4, 4]`` or ``[..., 3]``
            - output: ``[..., dof]``
        """
        return implicit.forward(self, target, mask, near)

    # ------------------------------------------------------------------ persistence
    def save(self, path: str | os.PathLike, *, overwrite: bool = False) -> None:
        """Write the solver (seed and sibling tables, settings, seed, its chain's identity) to ``path``, atomically.

        The file is written next to ``path`` and renamed into place, so an interrupted save leaves the old file or
        none. It carries a digest of the chain it was fitted for and of its tensors, which :meth:`load` checks.

        Raises:
            ValueError: For a directory, a missing folder, an existing file without ``overwrite=True``, or an
                unwritable location; NotFittedError before :meth:`fit`.
        """
        self._check_fitted("PoseIK.save")
        state = files.Saved({n: getattr(self, n + "_") for n in files.TABLES}, self.settings, self.seed,
                            self.prototypes, self.samples, siblings=self._siblings,
                            collision=None if self.collision is None else self.collision.to_dict())
        files.save(path, self._kin, state, overwrite=overwrite)

    @classmethod
    def load(cls, path: str | os.PathLike, robot: Robot, *, backend: str = "auto") -> "PoseIK":
        """Read a solver written by :meth:`save` for ``robot`` (``torch.load(weights_only=True)``: no code runs).

        A file of an older format without the sibling table (:mod:`torchik.ik.files`) gets it built here, with a
        warning (seconds; save the solver again to store it).

        Raises:
            TypeError: If ``robot`` is not a :class:`Robot`.
            ValueError: If the file is unreadable, not a saved solver, of another format version, corrupted (digest
                mismatch, missing or malformed fields, non-finite tensors) or fitted for another chain (the message
                names what differs).
        """
        if not isinstance(robot, Robot):
            raise TypeError(f"PoseIK.load: robot must be a torchik Robot, got {type(robot).__name__}")
        saved = files.load(path, robot)
        collision = None
        if saved.collision is not None:
            from torchik.collision import CollisionModel

            try:
                collision = CollisionModel.from_dict(robot, saved.collision)
            except (KeyError, TypeError, ValueError) as err:
                raise ValueError(f"PoseIK.load: {str(path)!r} holds an unreadable collision model: {err}") from err
        solver = cls(robot, prototypes=saved.prototypes, samples=saved.samples, seed=saved.seed, backend=backend,
                     settings=saved.settings, collision=collision)
        theta = saved.tables["theta"]
        q, dof = theta.shape
        siblings = saved.siblings or (theta.new_zeros(q, 0, dof), torch.zeros(q, 0, dtype=torch.bool))
        solver._set_tables(_torch.Tables(*(saved.tables[n] for n in files.TABLES), *siblings))
        if saved.siblings is None and backends.wants_siblings(solver.settings):
            warnings.warn(
                f"PoseIK.load: {str(path)!r} was saved by an older torchik without the sibling table that near, "
                "solve_path and solve_all read; building it now (seconds). Save the solver again to store it",
                stacklevel=2,
            )
            solver._build_siblings()
        return solver.to(robot.device)


def _collision():
    """:mod:`torchik.collision.ik`, imported on first use (a solver without a collision model never needs it)."""
    from torchik.collision import ik

    return ik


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
