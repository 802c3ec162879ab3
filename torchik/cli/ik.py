"""``torchik ik fit``: fit a pose IK solver for any serial URDF (or a built-in robot), test it and save it.

Example::

    torchik ik fit --robot urdf/ur5.urdf --out ur5_ik.pt
    torchik ik fit --robot puma560 --samples 20000 --seed 1 --out puma_ik.pt

The fit shows its stages on stderr (the seed model, the seed tables and the sibling table that ``near``,
``solve_path`` and ``solve_all`` read, saved with the solver) unless ``--quiet``. It prints the held-out success
rate (poses from uniform joint samples the fit never saw, counted as solved when forward kinematics of the answer is
within the tolerances and the answer within the joint limits), the tolerances and the timings. Every argument or
value error ends in one ``torchik: error: ...`` line on stderr and exit status 2, Ctrl-C in one
``torchik: interrupted`` line and exit status 130 (nothing is saved).
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from collections.abc import Sequence

from torchik.cli.common import MAX_SEED, Parser, UsageError, check_interrupt, run, seed

__all__ = ["build_parser", "main"]

#: Flags that pass a library argument of the same name (``--end-link``: ``end_link``), named so in errors.
_LIBRARY_FLAGS = ("--base-link", "--end-link")


def build_parser() -> Parser:
    """The ``torchik ik`` argument parser."""
    parser = Parser(prog="torchik ik", description="Pose inverse kinematics for serial arms.")
    sub = parser.add_subparsers(dest="action", required=True, metavar="ACTION")
    fit = sub.add_parser("fit", help="fit a PoseIK solver, report its held-out success and save it",
        description="Fit a PoseIK solver for a URDF or built-in robot, report its held-out success and warm timings, "
        "and save it (PoseIK.load reads the file).")
    fit.add_argument("--robot", required=True, help="URDF file or shipped robot name (planar2r, puma560, hp6, ur5, iiwa14)")
    fit.add_argument("--base-link", default=None, help="first link of the chain (default: the URDF's root)")
    fit.add_argument("--end-link", default=None, help="end-effector link (default: the chain's only leaf)")
    fit.add_argument("--task", choices=("pose", "position"), default="pose", help="target kind (default pose)")
    fit.add_argument("--samples", type=int, default=None, help="joint samples for the seed model (default: auto)")
    fit.add_argument("--seed", type=seed, default=0, help="seed of the samples and the seed model (default 0)")
    fit.add_argument("--test", type=int, default=1000, help="held-out poses to test on (default 1000)")
    fit.add_argument("--out", required=True, help="file to save the solver to (PoseIK.load reads it)")
    fit.add_argument("--overwrite", action="store_true", help="replace --out if it exists")
    fit.add_argument("--quiet", action="store_true", help="no progress display on stderr")
    fit.add_argument("--backend", choices=("auto", "compiled", "torch"), default="auto",
                     help="solver backend (default auto: compiled when numba is installed)")
    return parser


def _check_args(args: argparse.Namespace) -> None:
    if args.samples is not None and args.samples < 1:
        raise UsageError(f"--samples: must be >= 1, got {args.samples}")
    if not 1 <= args.test <= 1_000_000:
        raise UsageError(f"--test: must be in [1, 1000000], got {args.test}")


def _reached(robot, theta, target, tol: float, rot_tol: float):
    """Independent check of an answer: forward kinematics within the tolerances and joints within limits."""
    from torchik.geometry import rotation_log

    pose = robot.fk_pose(theta)
    if target.shape[-1] == 4:
        pos = (pose[..., :3, 3] - target[..., :3, 3]).norm(dim=-1)
        rel = target[..., :3, :3] @ pose[..., :3, :3].transpose(-1, -2)
        angle = rotation_log(rel.reshape(-1, 3, 3)).norm(dim=-1).reshape(pos.shape)
        ok = (pos <= tol) & (angle <= rot_tol)
    else:
        ok = (pose[..., : target.shape[-1], 3] - target).norm(dim=-1) <= tol
    return ok & robot.within_limits(theta)


def _run_fit(args: argparse.Namespace) -> int:
    import torch

    from torchik._io import check_output_path
    from torchik.data import make_dataset
    from torchik.ik import PoseIK
    from torchik.robots import load_robot

    out = check_output_path(args.out, args.overwrite, "--out")
    robot = load_robot(args.robot, base_link=args.base_link, end_link=args.end_link)
    # IK steps are a few dozen operations on tiny tensors: a second intra-op thread only adds synchronisation
    # (measured on a loaded 2-core machine: a batch-1 iiwa solve took 150 ms with two threads, 7 ms with one).
    torch.set_num_threads(1)
    start = time.perf_counter()
    solver = PoseIK(robot, samples=args.samples, seed=args.seed, backend=args.backend).fit(progress=not args.quiet)
    fit_s = time.perf_counter() - start
    theta = make_dataset(robot, sampling="joint", n=args.test, seed=(args.seed + 1) % (MAX_SEED + 1)).theta
    target = robot.fk_pose(theta) if args.task == "pose" else robot.fk(theta)
    if not args.quiet:
        print("compiling or loading the IK kernels (the first run on a machine compiles them: about a minute) ...",
              file=sys.stderr, flush=True)
    start = time.perf_counter()
    solver.solve(target[:1])
    solver.solve(target[: min(args.test, 16)])
    warm_s = time.perf_counter() - start
    start = time.perf_counter()
    sol = solver.solve(target)
    batch_us = (time.perf_counter() - start) / args.test * 1e6
    single = []
    for i in range(min(args.test, 50)):
        start = time.perf_counter()
        solver.solve(target[i : i + 1])
        single.append(time.perf_counter() - start)
    s = solver.settings
    tol = s.position_tol(robot.reach)
    ok = _reached(robot, sol.theta, target, tol, s.rot_tol) & sol.converged
    tolerances = f"{tol:g} m" + (f", {s.rot_tol:g} rad" if args.task == "pose" else "")
    report = [
        f"robot {robot.name} ({robot.dof} joints, end link {robot.end_link}), task {args.task}",
        f"seed model: {solver.feature_.shape[0]} K-means prototypes; fit {fit_s:.1f} s (seed model, seed and sibling "
        f"tables); backend {args.backend}",
        f"held-out success: {ok.double().mean().item():.2%} of {args.test} poses (tolerance {tolerances}, "
        "within limits)",
        f"solve (warm, one thread): {batch_us:.0f} us/query at batch {args.test}, "
        f"{statistics.median(single) * 1e6:.0f} us median at batch 1 (warm-up and compilation: {warm_s:.1f} s)",
        f"saved to {out}",
    ]
    check_interrupt()
    solver.save(out, overwrite=args.overwrite)  # the report only once the file is saved
    print("\n".join(report), flush=True)
    return 0


def main(argv: Sequence[str]) -> int:
    """Entry point of ``torchik ik``.

    Args:
        argv: The arguments after ``ik`` (``["fit", "--robot", ...]``).

    Returns:
        0 on success, 2 on an argument or value error (one ``torchik: error: ...`` line on stderr), 130 after
        Ctrl-C.
    """
    return run(lambda: _main(list(argv)), _LIBRARY_FLAGS)


def _main(argv: list[str]) -> int:
    args = build_parser().parse_args(argv)
    _check_args(args)
    return _run_fit(args)
