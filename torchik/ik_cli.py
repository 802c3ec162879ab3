"""``torchik ik fit``: fit a pose IK solver for any serial URDF (or a built-in robot), test it and save it.

Example::

    torchik ik fit --robot urdf/ur5.urdf --out ur5_ik.pt
    torchik ik fit --robot puma560 --samples 20000 --seed 1 --out puma_ik.pt

It prints the held-out success rate (poses from uniform joint samples the fit never saw, counted as solved
when forward kinematics of the answer is within the tolerances and the answer within the joint limits),
the tolerances and the timings. Every argument or value error ends in one ``torchik: error: ...`` line on
stderr and exit status 2.
"""

from __future__ import annotations

import argparse
import math
import statistics
import sys
import time
from pathlib import Path

_MAX_SEED = 2**63 - 1


class _UsageError(Exception):
    pass


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):  # argparse would print the usage and exit; one line is the promise
        raise _UsageError(f"{self.prog}: {message}")


def build_parser() -> argparse.ArgumentParser:
    """The ``torchik ik`` argument parser."""
    parser = _Parser(prog="torchik ik", description="Pose inverse kinematics for serial arms.")
    sub = parser.add_subparsers(dest="action", required=True, metavar="ACTION", parser_class=_Parser)
    fit = sub.add_parser("fit", help="fit a LearnedIK solver, report its held-out success and save it")
    fit.add_argument("--robot", required=True, help="URDF file or built-in robot name (planar2r, puma560, hp6)")
    fit.add_argument("--end-link", default=None, help="end-effector link (default: the chain's only leaf)")
    fit.add_argument("--task", choices=("pose", "position"), default="pose", help="target kind (default pose)")
    fit.add_argument("--samples", type=int, default=None, help="joint samples for the seed model (default: auto)")
    fit.add_argument("--seed", type=int, default=0, help="seed of the samples and the seed model (default 0)")
    fit.add_argument("--test", type=int, default=1000, help="held-out poses to test on (default 1000)")
    fit.add_argument("--out", required=True, help="file to save the solver to (LearnedIK.load reads it)")
    return parser


def _check_args(args: argparse.Namespace) -> None:
    if args.samples is not None and args.samples < 1:
        raise _UsageError(f"--samples: must be >= 1, got {args.samples}")
    if not 0 <= args.seed <= _MAX_SEED:
        raise _UsageError(f"--seed: must be in [0, 2**63 - 1], got {args.seed}")
    if not 1 <= args.test <= 1_000_000:
        raise _UsageError(f"--test: must be in [1, 1000000], got {args.test}")
    out = Path(args.out)
    if out.is_dir():
        raise _UsageError(f"--out: {str(out)!r} is a directory; expected a file path")
    if not out.parent.is_dir():
        raise _UsageError(f"--out: folder {str(out.parent)!r} does not exist")


def _reached(robot, theta, target, tol: float, rot_tol: float):
    """Independent check of an answer: forward kinematics within the tolerances and joints within limits."""
    import torch

    pose = robot.fk_pose(theta)
    if target.shape[-1] == 4:
        pos = (pose[..., :3, 3] - target[..., :3, 3]).norm(dim=-1)
        # ‖R − R*‖_F = 2√2 sin(φ/2)
        chord = (pose[..., :3, :3] - target[..., :3, :3]).flatten(-2).norm(dim=-1) / (2 * math.sqrt(2))
        ok = (pos <= tol) & (2 * torch.asin(chord.clamp(max=1.0)) <= rot_tol)
    else:
        ok = (pose[..., : target.shape[-1], 3] - target).norm(dim=-1) <= tol
    lo, hi = robot.joint_limits.unbind(-1)
    return ok & ((theta >= lo) & (theta <= hi)).all(dim=-1)


def _run_fit(args: argparse.Namespace) -> int:
    from torchik.data import make_dataset
    from torchik.ik import LearnedIK
    from torchik.robots import load_robot

    robot = load_robot(args.robot, end_link=args.end_link)
    start = time.perf_counter()
    solver = LearnedIK.fit(robot, task=args.task, n_samples=args.samples, seed=args.seed)
    fit_s = time.perf_counter() - start
    theta = make_dataset(robot, sampling="joint", n=args.test, seed=(args.seed + 1) % (_MAX_SEED + 1)).theta
    target = robot.fk_pose(theta) if args.task == "pose" else robot.fk(theta)
    start = time.perf_counter()
    sol = solver.solve(target)
    batch_us = (time.perf_counter() - start) / args.test * 1e6
    single = []
    for i in range(min(args.test, 50)):
        start = time.perf_counter()
        solver.solve(target[i : i + 1])
        single.append(time.perf_counter() - start)
    ok = _reached(robot, sol.theta, target, solver.tol, solver.rot_tol) & sol.converged
    solver.save(args.out)
    print(f"robot {robot.name} ({robot.dof} joints, end link {robot.end_link}), task {args.task}")
    print(f"seed model: {solver.prototypes.shape[0]} K-means prototypes; fit {fit_s:.1f} s")
    tolerances = f"{solver.tol:g} m" + (f", {solver.rot_tol:g} rad" if args.task == "pose" else "")
    print(f"held-out success: {ok.double().mean().item():.2%} of {args.test} poses (tolerance {tolerances}, within limits)")
    print(f"solve: {batch_us:.0f} us/query at batch {args.test}, {statistics.median(single) * 1e6:.0f} us median at batch 1")
    print(f"saved to {args.out}")
    return 0


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``torchik ik``.

    Args:
        argv: Arguments after ``ik`` (``["fit", "--robot", ...]``); None reads ``sys.argv[2:]``.

    Returns:
        0 on success, 2 on an argument or value error (one ``torchik: error: ...`` line on stderr).
    """
    try:
        args = build_parser().parse_args(sys.argv[2:] if argv is None else list(argv))
        _check_args(args)
        return _run_fit(args)
    except SystemExit as exc:  # --help
        return int(exc.code or 0)
    except (_UsageError, ValueError, TypeError, OSError) as exc:
        # torchik raises ValueError/TypeError only for user mistakes (a bad URDF, end link or sample count).
        print(f"torchik: error: {exc}", file=sys.stderr)
        return 2
