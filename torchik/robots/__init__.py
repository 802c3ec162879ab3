"""Robots: forward kinematics from URDF and closed-form inverse kinematics for the study's three arms.

The package's modules, one job each:

* :mod:`torchik.robots.kinematics`: the serial-chain kernel (end pose and geometric Jacobian, batched).
* :mod:`torchik.robots.robot`: :class:`Robot`, the checked face of the kernel, the limits and the wrap.
* :mod:`torchik.robots.closed_form`: the closed-form IK of the built-in arms (:data:`IK_BRANCHES`).
* :mod:`torchik.robots.urdf`: :func:`load_robot` and the URDF parsing and checks. It is the only module of torchik
  that imports ``pytorch_kinematics``, ``yourdfpy`` and ``lxml``, lazily (pytorch-kinematics imports matplotlib and
  takes seconds to import), so ``import torchik.robots`` and ``import torchik.data`` stay light. Everything it
  returns is a plain :class:`torch.Tensor`.

The three built-in robots of the reference study ship as URDF files in ``torchik/urdf``:

* ``"planar2r"``: planar 2R arm, L1 = 0.10 m, L2 = 0.07 m; task space (x, y).
* ``"puma560"``: Unimation PUMA 560, standard DH of the Robotics Toolbox ``mdl_puma560`` with d1 = 0.
* ``"hp6"``: Motoman HP6, standard DH of the Robotics Toolbox ``mdl_motomanHP6``.

Each joint origin in the URDF carries the previous link's standard-DH transform Tz(d) Tx(a) Rx(alpha) and each
joint rotates about its z axis, so the URDF chain equals the DH product Rz(theta_i) Tz(d_i) Tx(a_i) Rx(alpha_i).
A fixed joint adds the end-effector link ``tool0``.

Any other URDF loads too: revolute, continuous, prismatic and fixed joints along the chain from a base link (by
default the root of its tree) to the end link; the rest of the tree, and any other tree of the file (an
unconnected sensor tree, say), is ignored. :func:`load_robot` refuses what would give wrong kinematics (zero or
non-finite axes, non-finite origins, limits that are non-finite or have lower > upper, mimic joints that cannot be
followed, XML entities) with a ``ValueError`` naming the file and the joint.

Mimic joints (``<mimic joint multiplier offset>``) on the chain are not degrees of freedom: ``theta`` holds the
independent joints, forward kinematics and the Jacobian go through the coupling ``q = m q_leader + o``
(:attr:`Robot.mimic`, :class:`MimicJoint`) and :meth:`Robot.full_joints` gives every joint's value.

Precision: pytorch-kinematics parses URDF origins in float32. :func:`load_robot` replaces every joint offset
and axis of the parsed chain with float64 values computed from the origins that yourdfpy parses (float64), so
float64 forward kinematics is exact to rounding (about 1e-16 m), not to 2e-8 m.

Speed: forward kinematics and the Jacobian run through a lean serial-chain kernel whose joint transforms
(offsets, axes, joint types) are read from that pytorch-kinematics chain; on the CPU its poses equal
pytorch-kinematics' bit for bit for axis-aligned joint axes (all shipped URDFs), and to rounding otherwise, in a
few dozen torch operations per call instead of pytorch-kinematics' hundreds.

Closed-form inverse kinematics (:meth:`Robot.ik`) uses one documented branch and, for the 6R arms, one fixed
end-effector orientation (:attr:`Robot.orientation`); see :data:`IK_BRANCHES`.
"""

from torchik.robots.closed_form import BUILTIN_ROBOTS, IK_BRANCHES
from torchik.robots.robot import MimicJoint, Robot
from torchik.robots.urdf import JOINT_TYPES, builtin_urdf_path, load_robot, parse_urdf_xml, robot_from_urdf_text

__all__ = [
    "BUILTIN_ROBOTS", "IK_BRANCHES", "JOINT_TYPES", "MimicJoint", "Robot", "load_robot", "builtin_urdf_path",
    "parse_urdf_xml", "robot_from_urdf_text",
]
