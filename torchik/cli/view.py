"""``torchik view``: the arm in a browser (:class:`torchik.viz.Viewer`, served by viser).

Example::

    torchik view ur5
    torchik view panda.urdf --package-dir robots/ --end-link panda_hand_tcp --scene cell.json --solver panda_ik.pt
    torchik view ur5 --calibration ur5_cal.pt --port 8081

The page listens on 127.0.0.1 only unless ``--host`` names another address. Starting prints the address (and the
mesh files that could not be read, whose links are drawn from their collision meshes or as capsules); Ctrl-C ends it
with one ``torchik: interrupted`` line and exit status 130; a busy port is one ``torchik: error: ...`` line and exit
status 2. Needs the ``viz`` extra (``pip install 'torchik[viz]'``).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from torchik.cli.common import Parser, run

__all__ = ["build_parser", "main"]

#: Flags that pass a library argument of the same name (``--end-link``: ``end_link``), named so in errors.
_LIBRARY_FLAGS = ("--base-link", "--end-link", "--port", "--host")


def _port(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
    if not 0 <= value <= 65535:
        raise argparse.ArgumentTypeError(f"must lie in [0, 65535], got {text}")
    return value


def build_parser() -> Parser:
    """The ``torchik view`` argument parser."""
    p = Parser(prog="torchik view", description="Show the arm in a browser: a draggable target solved live, every "
               "branch, paths, the scene and the collision cover, a calibration's nominal and calibrated arms.")
    p.add_argument("robot", metavar="ROBOT", help="URDF file or shipped robot name")
    p.add_argument("--solver", default=None, help="a saved PoseIK for ROBOT (default: one fitted at start)")
    p.add_argument("--scene", default=None, help="obstacles: a JSON scene file (torchik.collision.Scene.save)")
    p.add_argument("--calibration", default=None, help="a calibration of ROBOT (torchik calibrate --out)")
    p.add_argument("--path", default=None, help="target poses of a path to play, a .npy file of shape [N, 4, 4]")
    p.add_argument("--package-dir", action="append", default=[], metavar="DIR",
                   help="folder holding the packages of package:// mesh paths (repeatable)")
    p.add_argument("--base-link", default=None, help="first link of the chain (default: the URDF's root)")
    p.add_argument("--end-link", default=None, help="end link (default: the chain's only leaf)")
    p.add_argument("--port", type=_port, default=8080, help="port to listen on (default 8080; 0: any free one)")
    p.add_argument("--host", default="127.0.0.1",
                   help="address to listen on (default 127.0.0.1: this machine only)")
    return p


def _load_path(file: str):
    import numpy as np
    import torch

    try:
        poses = np.load(file, allow_pickle=False)
    except (OSError, ValueError) as err:
        raise ValueError(f"--path {file!r} cannot be read as a .npy array: {err}") from None
    if poses.ndim != 3 or poses.shape[1:] != (4, 4) or len(poses) == 0 or not np.isfinite(poses).all():
        raise ValueError(f"--path {file!r} must hold finite poses of shape [N, 4, 4], got {poses.shape}")
    return torch.as_tensor(poses, dtype=torch.float64)


def _run(args: argparse.Namespace) -> int:
    import importlib.util

    if importlib.util.find_spec("viser") is None:  # before the robot and the solver: say it first
        raise SystemExit("torchik: error: torchik view needs viser: pip install 'torchik[viz]'")
    from torchik.robots import load_robot
    from torchik.viz import Viewer

    robot = load_robot(args.robot, base_link=args.base_link, end_link=args.end_link)
    shown = robot
    if args.calibration is not None:
        from torchik.calibration import load_calibration

        shown = load_calibration(args.calibration)
        if shown.name != robot.name or list(shown.step_names) != list(robot.step_names):
            raise ValueError(f"--calibration {args.calibration!r} calibrates {shown.name!r} with the joints "
                             f"{list(shown.step_names)}, not ROBOT's {robot.name!r} with {list(robot.step_names)}")
    solver = scene = None
    if args.solver is not None:
        from torchik.ik import PoseIK

        solver = PoseIK.load(args.solver, shown)
    if args.scene is not None:
        from torchik.collision import Scene

        scene = Scene.load(args.scene)
    path = None if args.path is None else _load_path(args.path)
    viewer = Viewer(shown, solver, scene, package_dirs=args.package_dir, path=path, host=args.host, port=args.port)
    viewer.start()
    if viewer.missing_:
        print(f"torchik view: {len(viewer.missing_)} mesh file(s) not read, their links drawn from other geometry "
              f"or as capsules: {'; '.join(viewer.missing_)}", file=sys.stderr)
    print(f"torchik view: {robot.name} at {viewer.url_} (Ctrl-C to stop)", flush=True)
    viewer.serve_forever()
    return 0


def main(argv: Sequence[str]) -> int:
    """Entry point of ``torchik view``.

    Args:
        argv: The arguments after ``view``.

    Returns:
        0 when stopped otherwise than by Ctrl-C, 1 without viser, 2 on an argument or value error or a busy port
        (one ``torchik: error: ...`` line on stderr for each), 130 after Ctrl-C (one ``torchik: interrupted`` line).
    """
    return run(lambda: _run(build_parser().parse_args(list(argv))), _LIBRARY_FLAGS)
