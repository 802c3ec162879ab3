"""``Robot``: a serial-chain arm's forward kinematics, Jacobian, limits and (for the built-ins) closed-form IK.

Every method validates at the edge and calls the unchecked kernel of :mod:`torchik.robots.kinematics` (or of
:mod:`torchik.robots.closed_form`); :func:`torchik.robots.load_robot` builds the robot from a URDF.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import torch

from torchik._checks import check_float_dtype, check_number, resolve_device
from torchik.geometry import wrap
from torchik.robots.closed_form import END_LINK, BUILTIN_ROBOTS
from torchik.robots.kinematics import CHUNK, run_kernel, Kernel, kernel_from_chain

if TYPE_CHECKING:
    import pytorch_kinematics as pk

__all__ = ["MimicJoint", "Robot"]


@dataclass(frozen=True)
class MimicJoint:
    """A joint of the chain that follows another (URDF ``<mimic joint multiplier offset>``): ``q = multiplier ·
    q_leader + offset``, in radians or metres as each joint's type says.

    Attributes:
        name: The mimic joint (a joint of the chain; not one of :attr:`Robot.joint_names`).
        leader: The joint it follows, one of :attr:`Robot.joint_names` (a mimic of a mimic is resolved to the first
            joint that mimics none: the multipliers multiply and the offsets add up); it may lie off the chain, e.g.
            the other finger of a gripper whose finger tip is the end link.
        multiplier: ``m``.
        offset: ``o``.
    """

    name: str
    leader: str
    multiplier: float
    offset: float


def _full_names(motions: list[str], joint_names: list[str], mimic: tuple[MimicJoint, ...]) -> tuple[str, ...]:
    """:attr:`Robot.full_joint_names`: the chain's actuated joints, each off-chain leader before its first follower."""
    follows = {m.name: m.leader for m in mimic}
    out: list[str] = []
    for name in motions:
        leader = follows.get(name)
        if leader is not None and leader not in motions and leader not in out:
            out.append(leader)
        out.append(name)
    return tuple(out)


def _motion(axis: np.ndarray, value: float, prismatic: bool) -> np.ndarray:
    """The 4x4 motion of a joint about (rotation, Rodrigues) or along (translation) the unit ``axis`` by ``value``."""
    out = np.eye(4)
    if prismatic:
        out[:3, 3] = value * axis
        return out
    k = np.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]])
    out[:3, :3] = np.eye(3) + math.sin(value) * k + (1.0 - math.cos(value)) * (k @ k)
    return out


class Robot:
    """A serial-chain robot: forward kinematics, Jacobian and (for the built-ins) closed-form IK.

    Create it with :func:`load_robot`. All methods accept arbitrary leading batch dimensions, work in float32
    and float64 on any device (computations follow the dtype and device of the input, with no host
    synchronisation unless ``check_finite``) and are differentiable with respect to ``theta``.

    Attributes:
        name: Robot name (``"planar2r"``, ``"puma560"``, ``"hp6"`` or the URDF's robot name, used as is).
        dof: Number of actuated joints (mimic joints excluded: they follow others, see ``mimic``).
        joint_names: Names of the actuated joints, base to tip (a mimic joint's leader where the chain first moves it).
        joint_types: Types of the actuated joints, base to tip: ``"revolute"``, ``"continuous"`` or
            ``"prismatic"``.
        joint_limits: Tensor ``[dof, 2]`` of (lower, upper) limits: radians for revolute joints (one turn,
            (-pi, pi), where the URDF gives none), metres for prismatic ones, and the sampling window (-pi, pi)
            for continuous joints, which have no limits and wrap (see :meth:`wrap`).
        reach: Upper bound of the distance from the base to the end link, in metres: the sum of the joint
            origins' translation lengths along the chain plus the largest travel of each prismatic joint.
        task_dim: 2 for the planar arm (x, y), 3 otherwise (x, y, z).
        end_link: Name of the end-effector link.
        base_link: Name of the link whose frame the poses are expressed in (the chain's first link).
        urdf_path: The URDF file the robot was loaded from.
        orientation: Tensor ``[3, 3]``, the fixed end-effector orientation that :meth:`ik` solves for
            (columns: tool axes in the base frame), or ``None`` (planar arm, robots without closed-form IK).
        dtype: dtype of ``joint_limits`` and ``orientation``.
        device: device of ``joint_limits`` and ``orientation``.
        mimic: The chain's mimic joints, base to tip, as :class:`MimicJoint` records (empty without): they are not
            among the ``dof`` joints of ``theta``; forward kinematics and the Jacobian go through their coupling
            (the leader's Jacobian column gains ``multiplier`` times the mimic joint's), every solver works on the
            independent joints, and :meth:`full_joints` gives every joint's value.
        full_joint_names: The joints that :meth:`full_joints` returns: the chain's actuated joints base to tip,
            mimic joints included, with a leader that lies off the chain just before its first follower; equal to
            ``joint_names`` without mimic joints.
    """

    def __init__(
        self,
        *,
        name: str,
        chain: pk.SerialChain,
        joint_names: list[str],
        joint_types: tuple[str, ...],
        joint_limits: torch.Tensor,
        reach: float,
        task_dim: int,
        end_link: str,
        urdf_path: Path,
        base_link: str | None = None,
        orientation: torch.Tensor | None,
        ik_solver: Callable[[torch.Tensor, torch.Tensor | None], tuple[torch.Tensor, torch.Tensor]] | None,
        dtype: torch.dtype,
        device: torch.device | str,
        mimic: tuple[MimicJoint, ...] = (),
    ) -> None:
        self.name = name
        self.dof = len(joint_names)
        self.joint_names = list(joint_names)
        self.joint_types = tuple(joint_types)
        self.reach = float(reach)
        self.task_dim = task_dim
        self.end_link = end_link
        self.base_link = base_link
        self.urdf_path = urdf_path
        self.dtype = dtype
        self.device = torch.device(device)
        self.joint_limits = joint_limits.to(dtype=dtype, device=self.device)
        self.orientation = None if orientation is None else orientation.to(dtype=dtype, device=self.device)
        self._chain = chain
        self.mimic = tuple(mimic)
        motions = list(chain.get_joint_parameter_names())
        self.full_joint_names = _full_names(motions, self.joint_names, self.mimic)
        self._full = None
        coupling = None
        if self.mimic:
            index = {n: i for i, n in enumerate(self.full_joint_names)}
            full = torch.zeros(len(self.full_joint_names), self.dof, dtype=torch.float64)
            offset = torch.zeros(len(self.full_joint_names), dtype=torch.float64)
            follows = {m.name: m for m in self.mimic}
            for j, n in enumerate(self.full_joint_names):
                m = follows.get(n)
                if m is None:
                    full[j, self.joint_names.index(n)] = 1.0
                else:
                    full[j, self.joint_names.index(m.leader)], offset[j] = m.multiplier, m.offset
            self._full = (full, offset)
            rows = [index[n] for n in motions]
            coupling = (full[rows], offset[rows])
        # float64 CPU master; per-(dtype, device) copies are cast from it, never from each other, so a float32
        # detour does not lose the float64 offsets.
        master = kernel_from_chain(chain, self.joint_types, coupling)
        self._kernels: dict[tuple[torch.dtype, torch.device], Kernel] = {(torch.float64, torch.device("cpu")): master}
        self._chain_arrays: tuple | None = None
        self._ik_solver = ik_solver

    def __repr__(self) -> str:
        return (
            f"Robot(name={self.name!r}, dof={self.dof}, task_dim={self.task_dim}, end_link={self.end_link!r}, "
            f"dtype={self.dtype}, device={self.device})"
        )

    @property
    def geometric(self) -> Robot:
        """The chain alone, without a learned correction: the robot itself (a calibrated robot's corrected URDF)."""
        return self

    @property
    def joint_map(self):
        """None: the poses are the chain's at the readings (a calibrated robot's learned correction otherwise,
        :class:`torchik.calibration.JointResidual`)."""
        return None

    @property
    def has_ik(self) -> bool:
        """Whether :meth:`ik` (closed form) is available."""
        return self._ik_solver is not None

    @property
    def chain(self) -> pk.SerialChain:
        """The pytorch-kinematics serial chain (float64, CPU, origins from yourdfpy) the kinematics is read from.

        For comparisons and for pytorch-kinematics' own tools; copy it before changing it (``copy.deepcopy``). With
        mimic joints its joint parameters are the chain's actuated joints, mimic ones included (pytorch-kinematics
        does not couple them): feed it :meth:`full_joints` without the leaders that lie off the chain.
        """
        return self._chain

    def to(self, dtype: torch.dtype | None = None, device: torch.device | str | None = None) -> Robot:
        """Return a copy whose ``joint_limits`` and ``orientation`` live in ``dtype`` / on ``device``.

        The computations always follow the input's dtype and device; this only moves the attributes.

        Args:
            dtype: New floating-point dtype; ``None`` keeps the current one.
            device: New device; ``None`` keeps the current one.

        Returns:
            A new :class:`Robot` (``self`` is unchanged).

        Raises:
            TypeError: If ``dtype`` is not a floating-point dtype.
            ValueError: If ``device`` is not available.
        """
        new = copy.copy(self)
        new.dtype = self.dtype if dtype is None else check_float_dtype("Robot.to", "dtype", dtype)
        new.device = self.device if device is None else resolve_device("Robot.to", "device", device)
        new.joint_limits = self.joint_limits.to(dtype=new.dtype, device=new.device)
        if self.orientation is not None:
            new.orientation = self.orientation.to(dtype=new.dtype, device=new.device)
        return new

    def _kernel(self, like: torch.Tensor) -> Kernel:
        key = (like.dtype, like.device)
        kernel = self._kernels.get(key)
        if kernel is None:
            kernel = self._kernels[(torch.float64, torch.device("cpu"))].to(like.dtype, like.device)
            self._kernels[key] = kernel
        return kernel

    def _check_theta(self, theta: torch.Tensor, method: str, check_finite: bool) -> None:
        if not isinstance(theta, torch.Tensor):
            raise TypeError(f"Robot.{method}: theta must be a torch.Tensor, got {type(theta).__name__}")
        if not theta.is_floating_point():
            raise TypeError(f"Robot.{method}: theta must be a floating-point tensor, got {theta.dtype}")
        if theta.ndim == 0 or theta.shape[-1] != self.dof:
            raise ValueError(
                f"Robot.{method}: theta must have shape [..., {self.dof}] for {self.name!r}, "
                f"got {tuple(theta.shape)}"
            )
        if check_finite and theta.device.type == "meta":
            raise ValueError(f"Robot.{method}: theta is a 'meta' tensor, which holds no values to check; expected a "
                             "CPU or CUDA tensor (or check_finite=False)")
        if check_finite and not bool(torch.isfinite(theta).all()):
            raise ValueError(f"Robot.{method}: theta must be finite, got NaN or inf")

    def _run(self, theta: torch.Tensor, jacobian: bool) -> tuple[torch.Tensor, torch.Tensor | None]:
        kernel = self._kernel(theta)
        flat = theta if theta.ndim == 2 else theta.reshape(-1, self.dof)
        if flat.shape[0] <= CHUNK:
            pose, jac = run_kernel(kernel, flat, jacobian)
        else:
            parts = [run_kernel(kernel, chunk, jacobian) for chunk in flat.split(CHUNK)]
            pose = torch.cat([p for p, _ in parts])
            jac = torch.cat([j for _, j in parts]) if jacobian else None
        if theta.ndim == 2:  # at batch 1 a reshape costs as much as a small product
            return pose, jac
        lead = theta.shape[:-1]
        return pose.reshape(*lead, 4, 4), None if jac is None else jac.reshape(*lead, 6, self.dof)

    def serial_chain_arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The chain as plain float64 arrays, base to tip: the one export of the kinematics that the compiled IK
        kernels and calibration's chain model read.

        Read from the same pytorch-kinematics chain as the torch kernel: step s multiplies the pose by
        ``origins[s]`` and then, if ``joint[s] >= 0``, by the motion of actuated joint ``joint[s]`` about (or,
        prismatic, along) its unit ``axis`` in the joint frame (Rodrigues' rotation or the translation q·axis).

        Returns:
            ``(origins [S, 4, 4], joint [S] int64, axis [dof, 3], prismatic [dof] bool)``, read-only arrays;
            ``joint[s]`` is -1 for a fixed joint, whose whole transform is ``origins[s]``.
        """
        if self._chain_arrays is None:
            master = self._kernels[(torch.float64, torch.device("cpu"))]
            why = self._unexported()
            if why:
                raise ValueError(
                    f"Robot.serial_chain_arrays: the chain of {self.name!r} cannot be exported: {why}; the arrays "
                    "move each joint of theta once, about a unit axis. Its forward kinematics and Jacobian, and "
                    "PoseIK with backend='torch', go through the coupling (see Robot.mimic)"
                )
            origins = np.empty((len(master.steps), 4, 4))
            joint = np.full(len(master.steps), -1, dtype=np.int64)
            motion_axis = master.axes[:, :3, 0].numpy()
            axis = np.empty((self.dof, 3))
            for s, step in enumerate(master.steps):
                if isinstance(step, int):
                    origins[s], joint[s], axis[joint[s]] = master.offsets[step].numpy(), step, motion_axis[step]
                    if master.coupling is not None:  # a mimic joint with multiplier ±1: the offset joins the origin
                        column = master.coupling[step].nonzero()[0, 0]
                        m, o = float(master.coupling[step, column]), float(master.coupling_offset[step])
                        origins[s] = origins[s] @ _motion(motion_axis[step], o, self._moves_along(step))
                        joint[s], axis[column] = int(column), m * motion_axis[step]
                else:
                    origins[s] = step[0].numpy()
            prismatic = np.array([t == "prismatic" for t in self.joint_types], dtype=np.bool_)
            arrays = (origins, joint, axis, prismatic)
            for a in arrays:
                a.setflags(write=False)
            self._chain_arrays = arrays
        return self._chain_arrays

    def _moves_along(self, motion: int) -> bool:
        """Whether the chain's actuated joint ``motion`` is prismatic."""
        revolute = self._kernels[(torch.float64, torch.device("cpu"))].revolute
        return revolute is not None and not bool(revolute[motion, 0, 0])

    def _unexported(self) -> str:
        """Why :meth:`serial_chain_arrays` cannot express the chain ('' when it can): every mimic joint must be the
        only motion of its leader, of the leader's kind (turning or sliding), with multiplier ±1."""
        master = self._kernels[(torch.float64, torch.device("cpu"))]
        if master.coupling is None:
            return ""
        c = master.coupling
        for leader, count in zip(self.joint_names, (c != 0).sum(0).tolist()):
            if count != 1:
                return f"joint {leader!r} moves {count} joints of the chain (mimic joints {self._followers(leader)})"
        for m in self.mimic:
            k = self.step_names.index(m.name)
            motion = master.steps[k]
            kind = self.joint_types[self.joint_names.index(m.leader)] == "prismatic"
            if abs(m.multiplier) != 1.0 or self._moves_along(motion) != kind:
                return (f"mimic joint {m.name!r} follows {m.leader!r} with multiplier {m.multiplier} "
                        f"({'the same' if self._moves_along(motion) == kind else 'another'} joint type)")
        return ""

    def _followers(self, leader: str) -> list[str]:
        return [m.name for m in self.mimic if m.leader == leader]

    @property
    def exports_serial_chain(self) -> bool:
        """Whether :meth:`serial_chain_arrays` can express the chain: always without mimic joints; with them, when
        each mimic joint is the only joint of the chain that its leader moves, of the leader's type, with multiplier
        ±1 (a gripper's mirrored finger). The compiled kernels read those arrays; where this is False, use
        ``PoseIK(..., backend='torch')``."""
        return not self._unexported()

    def full_joints(self, theta: torch.Tensor) -> torch.Tensor:
        """Every joint's value: ``theta`` with the mimic joints' ``multiplier · q_leader + offset`` added, in the
        order of :attr:`full_joint_names` (for a ROS ``joint_states`` message, say).

        Args:
            theta: Values of the independent joints (:attr:`joint_names`).

        Returns:
            The values of :attr:`full_joint_names`; ``theta`` itself without mimic joints.

        Shape:
            - theta: ``[..., dof]``
            - output: ``[..., len(full_joint_names)]``

        Raises:
            TypeError: If ``theta`` is not a floating-point tensor.
            ValueError: If the last dimension of ``theta`` is not :attr:`dof`.
        """
        self._check_theta(theta, "full_joints", check_finite=False)
        if self._full is None:
            return theta
        full, offset = self._full
        return theta @ full.t().to(theta) + offset.to(theta)

    @property
    def step_names(self) -> tuple[str, ...]:
        """The URDF joint of each step of :meth:`serial_chain_arrays`, base to tip (fixed joints included)."""
        return self._kernels[(torch.float64, torch.device("cpu"))].names

    def fk_pose_with_origins(self, theta: torch.Tensor, origins: torch.Tensor) -> torch.Tensor:
        """End-effector poses of variants of the chain: the same joints and axes, with other step origins (the
        corrected chains of a calibration, several at once). The chain's kinematics alone (a calibrated robot's
        learned joint correction is not applied); values unchecked; differentiable in both arguments.

        Args:
            theta: Joint values: radians, metres for prismatic joints.
            origins: Per variant, the origin of every step, as in :meth:`serial_chain_arrays`; in the dtype and on
                the device of ``theta``.

        Returns:
            The 4x4 pose of :attr:`end_link` of every variant at every ``theta``.

        Shape:
            - theta: ``[N, dof]``
            - origins: ``[K, S, 4, 4]``
            - output: ``[K, N, 4, 4]``

        Raises:
            TypeError: If ``theta`` is not a floating-point tensor or ``origins`` not a tensor.
            ValueError: If ``theta`` is not ``[N, dof]`` or ``origins`` not ``[K, S, 4, 4]``.
        """
        self._check_theta(theta, "fk_pose_with_origins", check_finite=False)
        if not isinstance(origins, torch.Tensor):
            raise TypeError(f"Robot.fk_pose_with_origins: origins must be a torch.Tensor, got {type(origins).__name__}")
        kernel = self._kernel(theta)
        steps = len(kernel.steps)
        if theta.ndim != 2 or origins.ndim != 4 or origins.shape[1:] != (steps, 4, 4):
            raise ValueError(
                f"Robot.fk_pose_with_origins: theta must be [N, {self.dof}] and origins [K, {steps}, 4, 4], got "
                f"{tuple(theta.shape)} and {tuple(origins.shape)}"
            )
        chunks = theta.split(CHUNK)
        poses = []
        for o in origins.unbind(0):
            variant = kernel.with_origins(o)
            parts = [run_kernel(variant, chunk, False)[0] for chunk in chunks]
            poses.append(parts[0] if len(parts) == 1 else torch.cat(parts))
        return torch.stack(poses)

    def fk_pose(self, theta: torch.Tensor, *, check_finite: bool = True) -> torch.Tensor:
        """End-effector pose (homogeneous transform in the base frame).

        Args:
            theta: Joint values: radians, metres for prismatic joints.
            check_finite: Refuse NaN and inf in ``theta``. This costs one device-to-host synchronisation;
                loops whose iterates are known to be finite pass ``False``.

        Returns:
            The 4x4 pose of :attr:`end_link`.

        Shape:
            - theta: ``[..., dof]``
            - output: ``[..., 4, 4]``

        Raises:
            TypeError: If ``theta`` is not a floating-point tensor.
            ValueError: If the last dimension of ``theta`` is not :attr:`dof`, or (``check_finite``) ``theta``
                holds NaN or inf.
        """
        self._check_theta(theta, "fk_pose", check_finite)
        return self._run(theta, jacobian=False)[0]

    def fk(self, theta: torch.Tensor, *, check_finite: bool = True) -> torch.Tensor:
        """End-effector position (forward kinematics).

        Args:
            theta: Joint values: radians, metres for prismatic joints.
            check_finite: As in :meth:`fk_pose`.

        Returns:
            The end-effector position in metres: (x, y) for the planar arm, (x, y, z) otherwise.

        Shape:
            - theta: ``[..., dof]``
            - output: ``[..., task_dim]``

        Raises:
            TypeError: If ``theta`` is not a floating-point tensor.
            ValueError: As in :meth:`fk_pose`.
        """
        self._check_theta(theta, "fk", check_finite)
        return self._run(theta, jacobian=False)[0][..., : self.task_dim, 3]

    def jacobian(self, theta: torch.Tensor, *, check_finite: bool = True) -> torch.Tensor:
        """Geometric Jacobian of the end-effector in the base frame.

        Rows 0-2 are the linear velocity, rows 3-5 the angular velocity: ``[v; w] = J @ dtheta``. A revolute or
        continuous joint with world axis z at p contributes ``[z x (p_end - p); z]``, a prismatic one ``[z; 0]``.

        Args:
            theta: Joint values: radians, metres for prismatic joints.
            check_finite: As in :meth:`fk_pose`.

        Returns:
            The 6 x dof geometric Jacobian.

        Shape:
            - theta: ``[..., dof]``
            - output: ``[..., 6, dof]``

        Raises:
            TypeError: If ``theta`` is not a floating-point tensor.
            ValueError: As in :meth:`fk_pose`.
        """
        self._check_theta(theta, "jacobian", check_finite)
        return self._run(theta, jacobian=True)[1]

    def pose_and_jacobian(
        self, theta: torch.Tensor, *, check_finite: bool = True
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """End-effector pose and geometric Jacobian from one forward-kinematics pass.

        Iterative IK needs both at every step; computing them together shares the chain product.

        Args:
            theta: Joint values: radians, metres for prismatic joints.
            check_finite: As in :meth:`fk_pose`.

        Returns:
            ``(pose, jacobian)`` as returned by :meth:`fk_pose` and :meth:`jacobian`.

        Shape:
            - theta: ``[..., dof]``
            - pose: ``[..., 4, 4]``
            - jacobian: ``[..., 6, dof]``

        Raises:
            TypeError: If ``theta`` is not a floating-point tensor.
            ValueError: As in :meth:`fk_pose`.
        """
        self._check_theta(theta, "pose_and_jacobian", check_finite)
        return self._run(theta, jacobian=True)

    def position_jacobian(self, theta: torch.Tensor, *, check_finite: bool = True) -> torch.Tensor:
        """Jacobian of :meth:`fk` (the first ``task_dim`` rows of :meth:`jacobian`).

        Args:
            theta: Joint values: radians, metres for prismatic joints.
            check_finite: As in :meth:`fk_pose`.

        Returns:
            d fk / d theta.

        Shape:
            - theta: ``[..., dof]``
            - output: ``[..., task_dim, dof]``

        Raises:
            TypeError: If ``theta`` is not a floating-point tensor.
            ValueError: As in :meth:`fk_pose`.
        """
        self._check_theta(theta, "position_jacobian", check_finite)
        return self._run(theta, jacobian=True)[1][..., : self.task_dim, :]

    def wrap(self, theta: torch.Tensor) -> torch.Tensor:
        """Wrap the continuous joints into (-pi, pi]; other joints are returned unchanged.

        Args:
            theta: Joint values.

        Returns:
            ``theta`` with each continuous joint's value replaced by the angle in (-pi, pi] of the same
            direction; ``theta`` itself when the robot has no continuous joint.

        Shape:
            - theta: ``[..., dof]``
            - output: ``[..., dof]``

        Raises:
            TypeError: If ``theta`` is not a floating-point tensor.
            ValueError: If the last dimension of ``theta`` is not :attr:`dof`.
        """
        self._check_theta(theta, "wrap", check_finite=False)
        continuous = self._kernel(theta).continuous
        if continuous is None:
            return theta
        return torch.where(continuous, wrap(theta), theta)

    def within_limits(self, theta: torch.Tensor, tol: float = 0.0) -> torch.Tensor:
        """Whether every joint lies within its limits (continuous joints always do).

        Args:
            theta: Joint values.
            tol: Slack added on both sides of each limit (radians or metres), >= 0.

        Returns:
            One bool per configuration; False wherever a value is NaN or infinite.

        Shape:
            - theta: ``[..., dof]``
            - output: ``[...]``, bool

        Raises:
            TypeError: If ``theta`` is not a floating-point tensor or ``tol`` is not a real number.
            ValueError: If the last dimension of ``theta`` is not :attr:`dof`, or ``tol`` is negative or
                not finite.
        """
        self._check_theta(theta, "within_limits", check_finite=False)
        tol = check_number("Robot.within_limits", "tol", tol, positive=False)
        limits = self.joint_limits.to(dtype=theta.dtype, device=theta.device)
        inside = (theta >= limits[:, 0] - tol) & (theta <= limits[:, 1] + tol)
        continuous = self._kernel(theta).continuous
        if continuous is not None:
            inside = inside | (continuous & torch.isfinite(theta))
        return inside.all(dim=-1)

    def ik(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Closed-form inverse kinematics on the documented branch (built-in robots only).

        For the 6R arms the end-effector orientation is held at :attr:`orientation`; the branch is described
        in :data:`IK_BRANCHES`. Each angle is returned in the one-turn window
        [m - pi, m + pi) with m the middle of the joint's limits, so the map is continuous over the data sets.

        Args:
            x: End-effector positions in metres.

        Returns:
            ``(theta, reachable)``: joint angles, and whether each position is reachable. Where ``reachable``
            is False, ``theta`` is finite but meaningless (the square roots and arc cosines are clamped).

        Shape:
            - x: ``[..., task_dim]``
            - theta: ``[..., dof]``
            - reachable: ``[...]``, bool

        Raises:
            TypeError: If ``x`` is not a floating-point tensor.
            ValueError: If the robot has no closed-form IK, or ``x`` has the wrong last dimension or holds
                NaN or inf.
        """
        if self._ik_solver is None:
            raise ValueError(
                f"Robot.ik: no closed-form IK for {self.name!r} with end link {self.end_link!r}; "
                f"it exists only for the built-ins {list(BUILTIN_ROBOTS)} with end link {END_LINK!r}"
            )
        if not isinstance(x, torch.Tensor):
            raise TypeError(f"Robot.ik: x must be a torch.Tensor, got {type(x).__name__}")
        if not x.is_floating_point():
            raise TypeError(f"Robot.ik: x must be a floating-point tensor, got {x.dtype}")
        if x.ndim == 0 or x.shape[-1] != self.task_dim:
            raise ValueError(
                f"Robot.ik: x must have shape [..., {self.task_dim}] for {self.name!r}, got {tuple(x.shape)}"
            )
        if not bool(torch.isfinite(x).all()):
            raise ValueError("Robot.ik: x must be finite, got NaN or inf")
        rot = None if self.orientation is None else self.orientation.to(dtype=x.dtype, device=x.device)
        theta, reachable = self._ik_solver(x, rot)
        # One-turn window centred on the middle of each joint's limits: contains the whole data set, so grid
        # neighbours never differ by 2 pi (e.g. the PUMA's theta3 lies in [-4.67, -1.52] on the elbow-up branch).
        centre = self.joint_limits.to(dtype=x.dtype, device=x.device).mean(dim=-1)
        return centre + torch.remainder(theta - centre + math.pi, 2 * math.pi) - math.pi, reachable
