"""The pose-IK algorithm, specified once; :mod:`torchik.ik._torch` and :mod:`torchik.ik._compiled` implement it.

**Units.** Every step works in the arm's own scale: positions are divided by ``L``, the arm's reach
(:attr:`torchik.robots.Robot.reach`), and prismatic joint values too, so an arm expressed in millimetres takes the
same steps as the same arm in metres. Tolerances are absolute (metres and radians) unless the solver is built with
``relative=True``, which multiplies ``tol`` by ``L``.

**Error.** For a current pose ``(R, p)`` and a target ``(R*, p*)`` the error is ``e = [(p* − p) / L; log(R* Rᵀ)]`` (base
frame, rotation vector of angle in [0, π], :func:`torchik.geometry.pose_error`). With a partial ``mask`` ``m`` (six 0/1
entries over ``(x, y, z, rx, ry, rz)`` of the target frame) both halves are rotated into the target frame by ``R*ᵀ`` and
the free components are set to zero, in the error and in the Jacobian's rows alike; a full mask skips the rotation.
What the rotation half then measures depends on how many rotation components ``m`` constrains
(:func:`torchik.geometry.rotation_mode`, :func:`torchik.geometry.partial_error`):

- *two* (one axis ``k`` free; ``[1, 1, 1, 1, 1, 0]`` frees the spin about the tool z axis): the **swing** of the tool's
  axis ``k``, ``φ a`` with ``u = R*ᵀ R e_k`` the current axis in the target frame, ``φ = atan2(|u × e_k|, u · e_k)``
  the angle between the axes and ``a = (u × e_k) / |u × e_k|``: zero exactly when the axes agree, whatever the spin
  about them (the components of ``log(R* Rᵀ)`` are not: for a large spin they are no tilt of the axis, and the
  landscape has false minima). Its component ``k`` is zero. Exactly opposite axes take ``a = e_i``. Its Jacobian
  rows are the angular rows projected off the current axis, ``(I − u uᵀ) R*ᵀ Jω``: exact at zero swing (where they
  are the masked log's rows); at any swing, the angular velocity that these rows map onto the error turns the axis
  along the great circle onto the target's.
- *one* (axis ``k`` constrained; ``[1, 1, 1, 0, 0, 1]`` for a SCARA arm, whose tool axis is fixed): the **twist**
  about axis ``k``, ``ψ e_k`` with ``E = R*ᵀ R``, ``(i, j, k)`` cyclic and ``ψ = atan2(E_ij − E_ji, E_ii + E_jj)`` in
  (−π, π], the angle about the axis from the current pose to the target's (the twist of the swing-twist
  decomposition); its Jacobian row is ψ's exact derivative (:func:`torchik.geometry.partial_jacobian`).
- *none or all three*: the masked components of ``R*ᵀ log(R* Rᵀ)`` (position-only targets; a full rotation with some
  position components free).

A target is reached when the constrained position components are within ``tol`` (their norm, in metres) and the
constrained rotation components within ``rot_tol`` (radians). ``pos_err`` reports that norm (m) and ``rot_err`` the
norm of the rotation half (rad): the angle between the orientations for a full rotation, the swing angle ``φ`` for
two constrained components, ``|ψ|`` for one. A mask that constrains more components than the arm has joints (a full
pose on a 5-joint arm) is solved as far as the least-squares step takes it and answers ``converged=False`` with these
errors where it cannot reach the target.

**Step** (Levenberg-Marquardt with Sugihara's damping, T. Sugihara, IEEE T-RO 27(5), 2011). With ``J`` the
geometric Jacobian in the same scaled units (rows as the error, prismatic columns times ``L``),
``λ = error_damping · |e|² + damping`` and ``Δ = S Jᵀ (J Jᵀ + λ I)⁻¹ e`` (``S`` the prismatic column scale), solved
by Cholesky of the 6×6 matrix. Then :func:`torchik.geometry.project`: continuous joints are wrapped into
``(upper − 2π, upper]`` (:func:`torchik.geometry.wrap`; ``(−π, π]`` for the usual window, the convention of
:meth:`torchik.robots.Robot.wrap` and of every joint difference) and every joint is clipped to its limits. A
Cholesky failure or a non-finite step ends the seed as failed.

**Give-up rule** (``stall=True`` in :meth:`PoseIK.solve`, off in :func:`refine_pose`): after step ``k``
(``k > stall_window``), with ``s_i`` the squared scaled errors, a seed is given up when
``min(s_{k−W+1..k}) > stall_factor · min(s_{0..k−W})``. A seed also ends after ``max_iter`` steps.

**Seed order** of a target ``T``, from the solver's tables (:func:`torchik.ik.tables.seed_tables`), one list for
every backend:

1. The ``top_seeds`` prototypes nearest to ``T``'s feature in what the mask constrains (``torchik.ik._torch.features``):
   the 9-D :func:`torchik.geometry.pose_feature` with ``L`` for a full rotation or a twist; the position part alone
   for a target with no rotation component constrained; for a swing about axis ``k``, the position and ``L · r_k``,
   the direction of the free axis (for the tool z axis, ``r3`` of the prototypes' stored poses; ``r1`` and ``r2`` are
   columns of their features). Exact squared Euclidean distance, ties to the lower index. Each candidate ``k`` becomes
   ``θ_k + seed_map_k e_k`` (its local linear model's correction, with
   ``e_k`` the error from its stored pose to ``T``, masked as above), and the candidates are ordered by the length
   of ``rank_map_k e_k`` (stable).
2. The further prototypes in distance order, corrected the same way, up to ``max_seeds`` in all.
3. The ``restarts`` joint vectors drawn uniformly within the limits (a fixed draw of the solver's seed).

**Siblings.** Each prototype also has the other solutions of its own pose (up to ``siblings``, one per branch;
:func:`torchik.ik.tables.sibling_table`), built by :meth:`PoseIK.fit` and saved in the solver file, in float64 on
the compiled backend where numba is installed, else on the torch one (the same LM: the tables agree to rounding):
its own θ and its first ``max(all_seeds, 32)`` ordinary seeds refined towards its pose, then twice its
``sibling_neighbours`` nearest prototypes' siblings refined towards its pose too, distinct modulo 2π
(``separation``), all with the revolute joints' limits *lifted* (each wrapped into (−π, π] like a continuous joint).
Each sibling is then moved *into the limits*: a revolute joint outside its limits moves by −2π, else +2π, where that
lands inside, else by the one of 0, −2π, +2π that lies the least beyond them. It is kept when no joint then lies
more than ``sibling_margin`` beyond its limits.

**solve_all** first tries, for a full-pose target of a 6R arm whose last three axes meet in one point or whose second,
third and fourth axes are parallel (``decouple``), the *decoupled* seeds (:mod:`torchik.ik.decoupled`), every solution
of the pose in closed form, in a fixed order. With a wrist centre, fixed in the fourth joint's frame and in the tool
frame, the first three joints solve a position problem: the roots of one trigonometric polynomial of ``q2`` of degree
2, or where the first two axes meet one sinusoid in ``q2`` and one in ``q1``; the wrist then has two solutions. With
three parallel axes, the direction of the parallel axes and the height along them of the fifth joint's origin fix
``q0`` and ``q5`` (the roots of one trigonometric polynomial of ``q5``), then ``q4``, and a planar elbow has two
solutions. Roots are bracketed on a grid of 64 points, with a cell whose ends agree in sign checked at its extremum,
and refined by the Illinois rule. The decoupled seeds are wrapped into the lifted limits, refined like the others but
never skipped, and capped only by a ``branches`` that is set (not by the count from the table). Where the axes meet
(are parallel) within 1e-9 reaches (rad) the search ends there; where they only come within 1e-3, it goes on as
follows. Then it takes the ``sibling_sources`` nearest prototypes (by distance, at most ``top_seeds``) one after the
other. The first one's siblings are all refined. A later source's siblings are first *matched* to the distinct answers
found so far: the (answer, sibling) pair at the smallest squared joint distance (modulo 2π for angular joints,
prismatic joints in reaches) is matched first, then the closest pair of the rest, each answer and each sibling once;
only the unmatched siblings are refined (the others lie on branches already solved). Then, for a full-pose target of
an arm with at most 6 joints, the *twins*: near a fold of the inverse map two solutions lie close together, and a seed
between or beside them converges to the one found, so each of the first ``S`` answers found so far (in the order
found) gets one seed on the far side of its fold, ``θ + δ w`` (:func:`torchik.ik._compiled.branches.twin_seed`: ``w``
the least singular direction of the scaled Jacobian, ``δ`` the other root of the pose's second-order model along it),
tried when ``|δ| <= twin_radius`` and never skipped. Then the *flips*, for a full-pose target of an arm of 3 to 6
joints whose last three are angular (``wrist_flips``): each of the first ``S`` answers found so far, with its last
three joints ``(a, b, c)`` turned to ``(a + π, −b, c + π)`` (:func:`torchik.ik._compiled.branches.flipped`, wrapped
into the lifted limits), the exact other solution of a wrist whose three axes meet in one point at right angles
(PUMA-type arms) and a seed near it for a wrist close to that. Then come the first ``all_seeds`` seeds of the ordinary
order, projected. Every seed but a twin, in this order, is skipped when it starts within ``skip_radius`` of an answer
found (every joint, modulo 2π for angular joints); otherwise it is refined with the limits lifted and moved into the
limits. A converged answer distinct from those found (``separation``) is added to them, inside the limits or not (a
branch that leaves the limits at the target is solved too: later sources need not try it again); it is a solution when
it lies inside the limits. The search stops once ``max_solutions`` solutions are found, or, for a full-pose target,
once ``branches`` answers are found (inside the limits or not: a pose has no more), or once ``fail_streak`` seeds
after the first source's have failed to converge in a row while the answers found are even in number (an odd count is
not all of them). The lifted limits let LM follow a branch that the prototype has just beyond a limit and the target
just inside.

Every seed of the ordinary order is projected first (a sibling starts as stored). :meth:`PoseIK.solve` answers with the
first seed, in this order, that converges; when none does, with the first seed's last iterate. Targets farther from the
base than ``L`` cannot be reached: they answer with the projected first seed, unrefined (``solve_all``: with none).
:meth:`PoseIK.solve_all` returns the solutions in the order found, each distinct from the answers found before it by the
``separation`` rule above. A backend may refine several seeds of a target at once, as long as its answer is the one of
this order.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields

__all__ = ["IKSettings", "PROTOTYPES_6DOF", "PROTOTYPES_REDUNDANT", "default_prototypes"]

PROTOTYPES_6DOF, PROTOTYPES_REDUNDANT = 2048, 4096
"""Default prototype counts of :class:`torchik.ik.PoseIK` for arms of at most 6 joints and for redundant arms."""


def default_prototypes(dof: int) -> int:
    """Prototypes of :class:`torchik.ik.PoseIK`'s default seed model for an arm with ``dof`` joints."""
    return PROTOTYPES_6DOF if dof <= 6 else PROTOTYPES_REDUNDANT


_INTS = {"max_iter": 0, "stall_window": 1, "top_seeds": 1, "max_seeds": 1, "restarts": 0, "all_seeds": 0, "siblings": 1,
         "sibling_sources": 0, "sibling_neighbours": 0, "fail_streak": 0, "branches": 0, "posture_steps": 0}
_POSITIVE = ("tol", "rot_tol", "separation", "jump")
_NON_NEGATIVE = ("damping", "error_damping", "rank_damping", "seed_damping", "near_accept", "skip_radius",
                 "sibling_margin", "posture_tol", "twin_radius")


@dataclass(frozen=True)
class IKSettings:
    """Every setting of the pose solver: one frozen record, validated, saved with the solver.

    Attributes:
        tol: Position tolerance (m; times the reach when ``relative``).
        rot_tol: Orientation tolerance (rad, the angle between the orientations).
        max_iter: Levenberg-Marquardt steps at most per seed. 12: measured from the corrected seeds, 3000 poses per
            arm, 100 % success on the UR5, PUMA, HP6 and iiwa 14 at 10, 12 and 15, with 6-10 % fewer steps at 12.
        damping: λ̄, the constant part of the damping (unitless: positions are in reaches).
        error_damping: w of the damping ``w |e|² + λ̄``. Sugihara's ½ damps seeds a few tenths away more than
            they need (UR5, nearest prototype: 10.7 steps on average at ½, 7.6 at 0.05, equal success).
        stall_window: W of the give-up rule.
        stall_factor: The give-up rule's factor (4 and 0.9: measured from the first seeds of 1500 poses, HP6 27 %
            of the seeds fail and the rule saves 2.2 steps per target while 1 % of the seeds that would converge
            are given up and the next seed is tried).
        top_seeds: Nearest prototypes ordered by their correction.
        max_seeds: Prototype seeds tried at most per target by ``solve``.
        restarts: Uniform joint vectors tried after the prototypes (the rare target no prototype reaches, e.g. a
            PUMA pose with θ1 9 mrad from its limit: 1 in 1000).
        all_seeds: Seeds of the ordinary order that ``solve_all`` refines after the siblings and twins (``near``
            compares all of them too). 0: with the twins and ``fail_streak=10``, 4 gave the same recall on the UR5
            (99.3 against 99.3 %, 300 poses) and the unseen 6R arm of seed 0 (92.9 %) for 2-10 % more time.
        siblings: S, the sibling slots per prototype: the other solutions of the prototype's own pose
            (:func:`torchik.ik.tables.sibling_table`), one per branch.
        sibling_sources: The nearest prototypes whose siblings seed ``solve_all``, at most ``top_seeds`` (UR5 / PUMA,
            300 poses, recall: 97.1 / 98.0 % with 4, 99.3 / 98.2 % with 8; each later source refines only the
            siblings left unmatched, 1-2 on average).
        sibling_neighbours: Neighbouring prototypes whose siblings are carried over when the table is built.
        sibling_margin: The sibling table is built with the revolute joints' limits lifted; a sibling is kept when,
            moved by 2π into the limits where that lands inside, no joint lies more than this (rad or m) beyond its
            limits. Near a limit the target's branch can be one that the prototype has just beyond it (PUMA,
            ``solve_all`` recall: 95 % within the limits alone, 98 % with 0.5).
        fail_streak: ``solve_all`` stops once this many seeds after the first source fail to converge in a row
            while the answers found (inside the limits or not) are even in number (0: never; full-pose targets
            only: a partial one has a continuum of solutions, not branches). A generic pose of a 6R arm has an even
            number of solutions (the real roots of a polynomial whose complex ones come in pairs), so an odd count is
            never all of them. Where the target has fewer solutions than its nearest prototypes (a UR5 pose with 4
            against their 8), every later source's unmatched siblings fail. UR5, 1000 poses, ``solve_all`` recall
            of EAIK's solutions and time per pose: 99.0 % at 0; 98.8 / 98.6 / 98.4 % at 10 / 8 / 6, for 12 / 17 /
            24 % fewer LM steps (6: 18-19x EAIK's time instead of 23-26x). With the twins and no ordinary seeds
            (300 poses): UR5 99.3 % at 8 and 10; the unseen 6R arm of seed 0 92.0 % at 8, 92.9 % at 10 (+2 % time).
        branches: The most distinct solutions a full pose can have without limits (a 6R arm at most 16; a UR5 or a
            PUMA 560 8): ``solve_all`` stops once it has found this many answers, inside the limits or not. 0: the
            most siblings that at least 1 % of the prototypes hold (8 on the UR5 and the PUMA). Where the limits
            exclude some answers (the PUMA), this ends the search that ``max_solutions`` cannot. The decoupled seeds
            stop at a set value only, not at the table's count (which the limits can make smaller than a pose's).
        twin_radius: ``solve_all``'s twin seeds (see Twins above): an answer's twin across a fold is tried when
            it lies at most this far along the least singular direction (rad, scaled joint units). 0: no twins.
            On two random 6R arms with a spherical wrist (``scripts/bench_pose_ik.py --unseen``, 300 poses), half
            of the analytic solutions that the siblings miss lie within 0.5 rad of another solution of the same
            pose; recall 88.8 / 95.2 % without twins, 91.2 / 96.5 % at 0.6, 92.1 / 96.9 % at 1.0 (UR5: 98.8, 98.9,
            99.1 %), for 6-15 % more time; with ``all_seeds=0, fail_streak=10``, 92.9 / 96.5 % at 1.0 and 94.1 /
            96.8 % at 2.0 for the same time (UR5 99.3 and 99.4 %, PUMA 560 99.5 % both); with the second difference
            corrected for the error at the answer (``e(θ)``), 97.5 / 97.1 % at 2.0 (200 poses).
        wrist_flips: ``solve_all``'s flip seeds (see Flips above): each answer with its last three joints turned to
            ``(a + π, −b, c + π)``. Measured with the twins (``scripts/bench_pose_ik.py``, 200 poses): recall 97.5 →
            97.9 % and 97.1 → 98.9 % on the two unseen 6R arms, 99.5 → 99.6 % on the PUMA 560 and 99.6 → 99.8 % on
            the UR5 (whose wrist axes do not meet, so its flips are seeds only), for 0-7 % more time.
        decouple: ``solve_all``'s decoupled seeds (see solve_all above) on 6R arms whose last three axes meet in a
            point or whose second, third and fourth axes are parallel; where that holds within 1e-9, the search ends
            with them. ``scripts/bench_pose_ik.py``, 200 poses, recall of EAIK's in-limit solutions and CPU time per
            pose against EAIK's: UR5 99.8 → 100 % and 17.0x → 4.0x, PUMA 560 99.6 → 100 % and 10.8x → 4.0x, two
            unseen 6R arms 97.9 / 98.9 → 100 % and 27.2 / 21.5x → 4.1 / 3.9x. No effect on other arms.
        skip_radius: ``solve_all`` refines its seeds in order and skips one that starts within this distance (every
            joint, rad or m, modulo 2π for angular joints) of an answer already found: it would converge to it.
            0 refines every seed.
        rank_damping: λ of the pseudo-inverse that orders the candidates (``J⁺ = Jᵀ (J Jᵀ + λ I)⁻¹``).
        seed_damping: λ of the pseudo-inverse that corrects the seeds (UR5 / iiwa 14: 87 / 89 % of the first
            seeds converge instead of 81 / 83 % uncorrected).
        separation: Joint-wise distance (rad or m) above which two answers of ``solve_all`` are distinct.
        near_accept: With ``near=q``, an answer refined from ``q`` itself within this joint distance of ``q`` is
            taken without searching the other branches (the control-loop case: a 0.05 rad step costs one LM run).
            0 always searches.
        posture_steps: With ``near=q`` on a redundant target (more joints than constrained components), the most
            iterations of the projected descent of ½|θ − q|² on the target's solution set: null-space steps
            ``θ + (I − J⁺J)(q − θ)``, each refined back onto the target and halved until it lands nearer to ``q``,
            until ``posture_tol`` stops it. The only secondary objective; weight 1. 0: no posture.
        posture_tol: With ``near=q`` on a redundant target, the posture descent stops once the null-space gradient
            ``|(I − J⁺J)(θ − q)|`` (rad or m) is below this.
        jump: Largest joint step (rad or m) between consecutive poses of :meth:`PoseIK.solve_path` not flagged as a
            jump.
        relative: Whether ``tol`` is in reaches instead of metres.
    """

    tol: float = 1e-6
    rot_tol: float = 1e-6
    max_iter: int = 12
    damping: float = 1e-9
    error_damping: float = 0.05
    stall_window: int = 4
    stall_factor: float = 0.9
    top_seeds: int = 8
    max_seeds: int = 64
    restarts: int = 64
    all_seeds: int = 0
    siblings: int = 16
    sibling_sources: int = 8
    sibling_neighbours: int = 8
    sibling_margin: float = 0.5
    fail_streak: int = 10
    branches: int = 0
    twin_radius: float = 2.0
    wrist_flips: bool = True
    decouple: bool = True
    skip_radius: float = 0.2
    rank_damping: float = 1e-3
    seed_damping: float = 1e-2
    separation: float = 1e-3
    near_accept: float = 0.1
    posture_steps: int = 64
    posture_tol: float = 1e-5
    jump: float = 0.5
    relative: bool = False

    def __post_init__(self) -> None:
        for name, low in _INTS.items():
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int):
                raise TypeError(f"IKSettings: {name} must be an int, got {type(value).__name__}")
            if value < low:
                raise ValueError(f"IKSettings: {name} must be >= {low}, got {value}")
        for name in (*_POSITIVE, *_NON_NEGATIVE, "stall_factor"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise TypeError(f"IKSettings: {name} must be a number, got {type(value).__name__}")
            object.__setattr__(self, name, float(value))
        for name in _POSITIVE:
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"IKSettings: {name} must be a finite number > 0, got {value!r}")
        for name in _NON_NEGATIVE:
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"IKSettings: {name} must be a finite number >= 0, got {value!r}")
        if not 0 < self.stall_factor <= 1:
            raise ValueError(f"IKSettings: stall_factor must be in (0, 1], got {self.stall_factor!r}")
        for name in ("relative", "wrist_flips", "decouple"):
            if not isinstance(getattr(self, name), bool):
                raise TypeError(f"IKSettings: {name} must be a bool, got {type(getattr(self, name)).__name__}")

    def __hash__(self) -> int:
        # computed once: solvers key their compiled records by the settings on every call
        cached = self.__dict__.get("_hash")
        if cached is None:
            cached = hash(tuple(getattr(self, f.name) for f in fields(self)))
            object.__setattr__(self, "_hash", cached)
        return cached

    def replace(self, owner: str = "IKSettings", **changes) -> "IKSettings":
        """A copy with some settings changed (unknown names raise a ValueError naming ``owner``)."""
        unknown = sorted(set(changes) - {f.name for f in fields(self)})
        if unknown:
            raise ValueError(f"{owner}: unknown setting(s) {unknown}; expected some of {self.names()}")
        return IKSettings(**{**asdict(self), **changes})

    def to_dict(self) -> dict:
        """The settings as plain numbers (what a saved solver stores)."""
        return asdict(self)

    @classmethod
    def names(cls) -> list[str]:
        """The setting names, in declaration order."""
        return [f.name for f in fields(cls)]

    def position_tol(self, reach: float) -> float:
        """The position tolerance in metres for an arm of ``reach``."""
        return self.tol * reach if self.relative else self.tol
