"""``torchik calibrate``: identify an arm from a measurement file and save the calibrated robot.

Example::

    torchik calibrate --robot nominal.urdf --data measurements.csv --out cal.pt
    torchik calibrate --robot hp6 --data cal.npz --out cal.pt --holdout 0.2 --urdf hp6_calibrated.urdf --figure err.png

The measurement file holds one sample per row: joint readings and the measured end-link pose (file formats:
:mod:`torchik.calibration.io`). A seeded ``--holdout`` fraction is kept out of the fit and reported. The summary
fits on one screen: errors of the nominal URDF, the geometric identification and the full calibration, the
residual model, the largest corrections. Measurements that cannot come from the arm (positions beyond its reach, in
millimetres for instance, or a median residual above 1 mm or 1 deg after identification) are an error; ``--force``
keeps an implausible fit, with a warning in the summary. Every argument or value error ends in one
``torchik: error: ...`` line on stderr and exit status 2, Ctrl-C in one ``torchik: interrupted`` line and exit status
130; output files are written atomically, so an interrupted run leaves none half-written.
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from pathlib import Path

from torchik.cli.common import Parser, check_interrupt, run, seed

__all__ = ["build_parser", "main"]

#: Flags that pass a library argument of the same name (``--end-link``: ``end_link``), named so in errors.
_LIBRARY_FLAGS = ("--base-link", "--end-link")


def build_parser() -> Parser:
    """The ``torchik calibrate`` argument parser."""
    p = Parser(prog="torchik calibrate", description="Identify the arm as it is from measured poses "
                "(geometric corrections and a learned residual) and save the calibrated robot.")
    p.add_argument("--robot", required=True, help="nominal URDF file or built-in robot name")
    p.add_argument("--data", required=True, help="measurements, .csv or .npz (see torchik.calibration.io)")
    p.add_argument("--out", required=True, help="file to save the calibration to (load_calibration reads it)")
    p.add_argument("--base-link", default=None, help="first link of the chain (default: the URDF's root)")
    p.add_argument("--end-link", default=None, help="measured link (default: the chain's only leaf)")
    p.add_argument("--holdout", type=float, default=0.2, help="fraction held out and reported (default 0.2)")
    p.add_argument("--residual", choices=("auto", "none"), default="auto",
                   help="learned residual: auto (chosen on a validation split, kept if it helps) or none")
    p.add_argument("--seed", type=seed, default=0, help="seed of the splits and the residual (default 0)")
    p.add_argument("--urdf", default=None, help="also write the corrected URDF (the geometric part) here")
    p.add_argument("--figure", default=None, help="also write the error-over-workspace figure (PNG) here")
    p.add_argument("--overwrite", action="store_true", help="replace existing output files")
    p.add_argument("--quiet", action="store_true", help="no progress display on stderr")
    p.add_argument("--force", action="store_true",
                   help="keep a calibration whose median residual stays above 1 mm or 1 deg (poses that cannot come "
                        "from this arm), with a warning in the summary; without it such a fit is an error")
    return p


def _run(args: argparse.Namespace) -> int:
    from torchik._io import check_output_path
    from torchik.calibration import calibrate, read_measurements
    from torchik.robots import load_robot

    if not 0.0 <= args.holdout < 1.0:
        raise ValueError(f"--holdout must be in [0, 1), got {args.holdout}")
    outputs = [check_output_path(args.out, args.overwrite, "torchik calibrate --out")]
    for flag, value in (("--urdf", args.urdf), ("--figure", args.figure)):
        if value is not None:
            outputs.append(check_output_path(value, args.overwrite, f"torchik calibrate {flag}"))
    robot = load_robot(args.robot, base_link=args.base_link, end_link=args.end_link)
    theta, poses = read_measurements(args.data, robot)
    cal = calibrate(robot, theta, poses, holdout=args.holdout, residual=None if args.residual == "none" else "auto",
                    seed=args.seed, force=args.force, progress=not args.quiet)
    check_interrupt()
    print(cal.report.summary())
    cal.save(args.out, overwrite=args.overwrite)
    print(f"saved to {Path(args.out)}")
    if args.urdf is not None:
        cal.export_urdf(args.urdf, overwrite=args.overwrite)
        print(f"corrected URDF (geometric part) written to {args.urdf}")
    if args.figure is not None:
        cal.report.figure(args.figure)
        print(f"figure written to {args.figure}")
    return 0


def main(argv: Sequence[str]) -> int:
    """Entry point of ``torchik calibrate``.

    Args:
        argv: The arguments after ``calibrate``.

    Returns:
        0 on success, 2 on an argument or value error (one ``torchik: error: ...`` line on stderr), 130 after
        Ctrl-C.
    """
    return run(lambda: _run(build_parser().parse_args(list(argv))), _LIBRARY_FLAGS)
