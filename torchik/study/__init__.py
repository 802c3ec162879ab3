"""The reference study's comparative protocol: ``torchik study``.

Run it from the command line (``torchik study --robot planar2r --quick``) or from Python::

    from torchik.study import main
    main(["--robot", "planar2r", "--quick", "--out", "results"])

Any serial-chain URDF runs through the same protocol and grids, on joint-uniform samples and a joint-space
path (the study's comparison columns then read "—")::

    torchik study --robot urdf/ur5.urdf --samples 2000 \\
        --joint-ranges "-0.8:0.8,-1.3:-0.3,0.5:2.0,-pi/2:-pi/2,pi/2:pi/2,0:0"

Modules:

* :mod:`torchik.study.registry`: the models the study runs, one record each (class, grid, variants, seed
  family, diagnostic, report notes); add a model to the study here.
* :mod:`torchik.study.runner`: the protocol (fitting, selection, testing, ``run_study``).
* :mod:`torchik.study.cells`: one (model, fit point) cell, fitted by a pure function.
* :mod:`torchik.study.selection`: the selection rule, :func:`select`.
* :mod:`torchik.study.config`: the settings (``StudyConfig``) and the seed derivation.
* :mod:`torchik.study.records`: the frozen records that cross module borders.
* :mod:`torchik.study.grids`: the building blocks of the hyper-parameter grids.
* :mod:`torchik.study.splits`: the data set, the per-run splits, the noisy training inputs, the trajectories.
* :mod:`torchik.study.cache`: the per-fit-point cache files and their keys.
* :mod:`torchik.study.diagnostics`: the measurements behind the report's discussion of gaps.
* :mod:`torchik.study.report`: ``results.json`` and ``report.md``.
* :mod:`torchik.study.figures`: the PNG figures and TensorBoard event files.
* :mod:`torchik.study.reference`: the reference study's published numbers.
"""

from __future__ import annotations

import argparse
import math
import os
import re
import sys
from pathlib import Path

from torchik.robots import BUILTIN_ROBOTS, load_robot
from torchik.study.registry import MODEL_NAMES
from torchik.study.selection import select

__all__ = ["main", "select"]


class _UsageError(Exception):
    pass


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):  # one line, exit code 2 (argparse's convention)
        raise _UsageError(message)


def _parser() -> argparse.ArgumentParser:
    p = _Parser(prog="torchik study", description="Run the reference study's protocol and write its report.")
    p.add_argument("--robot", default="planar2r",
                   help=f"one of {', '.join(BUILTIN_ROBOTS)}, 'all' or the path of a URDF file")
    p.add_argument("--samples", type=int, default=2000, help="URDF robots: joint-uniform samples (default 2000)")
    p.add_argument("--joint-ranges", default=None, help='URDF robots: "lo:hi,lo:hi,..." in radians, one per '
                   "joint (numbers or multiples of pi such as -pi/2); default the URDF limits")
    p.add_argument("--end-link", default=None, help="URDF robots: the end-effector link (default the chain's leaf)")
    p.add_argument("--models", default=",".join(MODEL_NAMES), help="comma-separated subset of " + ",".join(MODEL_NAMES))
    p.add_argument("--runs", type=int, default=None, help="runs per grid point (default 10; 3 with --quick)")
    p.add_argument("--quick", action="store_true", help="small grids and few runs, for a smoke run")
    p.add_argument("--seed", type=int, default=0, help="study seed; every (model, hp, run) seed derives from it")
    p.add_argument("--out", type=Path, default=Path("results"), help="output directory (default results/)")
    p.add_argument("--input-noise", default="", help="comma-separated std devs in metres of Gaussian noise added "
                   "to the training inputs, e.g. 0.001,0.005")
    p.add_argument("--jobs", type=int, default=None, help="worker processes for the fits (default: the CPU count, "
                   "at most 8; 1 with --quick, where starting workers costs more than it saves)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    return p


_PI_TERM = re.compile(r"^([+-]?)(\d*\.?\d*)\*?pi(?:/(\d*\.?\d+))?$")


def _angle(text: str) -> float:
    """A number, or ``[-][k*]pi[/d]`` (radians)."""
    text = text.strip().replace(" ", "")
    try:
        return float(text)
    except ValueError:
        pass
    m = _PI_TERM.match(text)
    if m is None:
        raise ValueError(text)
    sign, k, d = m.groups()
    value = (float(k) if k not in ("", ".") else 1.0) * math.pi / (float(d) if d else 1.0)
    return -value if sign == "-" else value


def _joint_ranges(text: str) -> tuple[tuple[float, float], ...]:
    ranges = []
    for part in text.split(","):
        bounds = part.split(":")
        if len(bounds) != 2:
            raise _UsageError(f"--joint-ranges: expected 'lo:hi' per joint, got {part.strip()!r} in {text!r}")
        try:
            lo, hi = _angle(bounds[0]), _angle(bounds[1])
        except ValueError as exc:
            raise _UsageError(f"--joint-ranges: {str(exc)!r} is not a number or multiple of pi") from None
        if not (math.isfinite(lo) and math.isfinite(hi)) or lo > hi:
            raise _UsageError(f"--joint-ranges: need finite lo <= hi, got {part.strip()!r}")
        ranges.append((lo, hi))
    return tuple(ranges)


def _urdf_robot(args) -> str:
    """Check a URDF ``--robot`` (loadable, ranges one per joint) before anything is written."""
    try:
        robot = load_robot(args.robot, end_link=args.end_link)
    except ValueError as exc:
        raise _UsageError(f"--robot: {' '.join(str(exc).split())}") from None
    if args.joint_ranges is not None:
        ranges = _joint_ranges(args.joint_ranges)
        if len(ranges) != robot.dof:
            raise _UsageError(f"--joint-ranges: {robot.name} has {robot.dof} joints "
                              f"({', '.join(robot.joint_names)}), got {len(ranges)} ranges")
        args.joint_ranges = ranges
    if args.samples < 10:
        raise _UsageError(f"--samples: need at least 10 samples, got {args.samples}")
    return args.robot


def _glue_values(argv: list[str]) -> list[str]:
    # "--joint-ranges -0.8:0.8,..." would read the value as an unknown option (it starts with "-").
    out, i = [], 0
    while i < len(argv):
        if argv[i] == "--joint-ranges" and i + 1 < len(argv) and argv[i + 1].startswith("-"):
            out.append(f"--joint-ranges={argv[i + 1]}")
            i += 2
        else:
            out.append(argv[i])
            i += 1
    return out


def _parse(argv: list[str]):
    args = _parser().parse_args(_glue_values(argv))
    robots = list(BUILTIN_ROBOTS) if args.robot == "all" else [args.robot]
    is_urdf = args.robot not in (*BUILTIN_ROBOTS, "all") and (args.robot.lower().endswith(".urdf")
                                                               or os.path.exists(args.robot))
    if args.robot != "all" and args.robot not in BUILTIN_ROBOTS and not is_urdf:
        raise _UsageError(f"--robot: unknown robot {args.robot!r}; expected one of {', '.join(BUILTIN_ROBOTS)}, all, "
                          "or the path of a URDF file")
    if is_urdf:
        _urdf_robot(args)
    elif args.joint_ranges is not None or args.end_link is not None:
        raise _UsageError("--joint-ranges and --end-link apply to URDF robots only; the built-ins use the study's "
                          "data sets")
    models = tuple(m.strip() for m in args.models.split(",") if m.strip())
    unknown = [m for m in models if m not in MODEL_NAMES]
    if unknown or not models:
        raise _UsageError(f"--models: unknown model(s) {', '.join(unknown) or '(none given)'}; expected a subset of "
                          f"{','.join(MODEL_NAMES)}")
    if len(set(models)) != len(models):
        raise _UsageError(f"--models: duplicate names in {args.models!r}")
    runs = args.runs if args.runs is not None else (3 if args.quick else 10)
    if runs < 1:
        raise _UsageError(f"--runs: must be >= 1, got {runs}")
    jobs = args.jobs if args.jobs is not None else (1 if args.quick else max(1, min(os.cpu_count() or 1, 8)))
    if jobs < 1:
        raise _UsageError(f"--jobs: must be >= 1, got {jobs}")
    try:
        noise = tuple(float(s) for s in args.input_noise.split(",") if s.strip())
    except ValueError:
        raise _UsageError(f"--input-noise: expected comma-separated numbers, got {args.input_noise!r}") from None
    if any(not (s > 0) for s in noise):
        raise _UsageError(f"--input-noise: noise levels must be positive, got {args.input_noise!r}")
    return args, robots, models, runs, noise, jobs


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``torchik study``.

    Args:
        argv: Command-line arguments (without the program name); ``None`` reads ``sys.argv[1:]``.

    Returns:
        0 on success, 2 on a usage error (one line on stderr).
    """
    from torchik.study.config import StudyConfig
    from torchik.study.runner import run_study

    try:
        args, robots, models, runs, noise, jobs = _parse(sys.argv[1:] if argv is None else list(argv))
    except _UsageError as exc:
        print(f"torchik study: error: {exc}", file=sys.stderr)
        return 2
    except SystemExit as exc:  # --help
        return int(exc.code or 0)
    for robot in robots:
        cfg = StudyConfig(robot=robot, models=models, runs=runs, quick=args.quick, seed=args.seed, out=args.out,
                          input_noise=noise, progress=not args.no_progress, jobs=jobs, samples=args.samples,
                          joint_ranges=args.joint_ranges, end_link=args.end_link)
        results = run_study(cfg).summary
        best = results["ranking"][0]
        print(f"{results['robot']}: best {best} test MS {results['models'][best]['test_ms']:.4e} rad² -> "
              f"{Path(args.out) / results['robot']}")
    return 0
