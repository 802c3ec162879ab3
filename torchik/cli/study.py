"""``torchik study``: the reference study's comparative protocol, its report and figures (:mod:`torchik.study`).

Examples::

    torchik study --robot planar2r --quick
    torchik study --robot all --out results

Any serial-chain URDF runs through the same protocol and grids, on joint-uniform samples and a joint-space
path (the study's comparison columns then read "—")::

    torchik study --robot urdf/ur5.urdf --samples 2000 \\
        --joint-ranges "-0.8:0.8,-1.3:-0.3,0.5:2.0,-pi/2:-pi/2,pi/2:pi/2,0:0"

From Python, :func:`torchik.study.runner.run_study` runs one :class:`~torchik.study.config.StudyConfig`.
Only the standard library and torch-free modules are imported at import time: ``torchik study --help`` then
answers in a fraction of a second; torch, the robots and the models are imported once a study is to run.
"""

from __future__ import annotations

import math
import os
import re
import sys
from collections.abc import Sequence
from pathlib import Path

from torchik.cli.common import Parser, UsageError, flag_message, run, seed
from torchik.study.options import BACKENDS, BUILTIN_ROBOTS, CONNECT_TIMEOUT
from torchik.study.reference import MODELS

__all__ = ["main"]

#: Flags of ``torchik study`` that pass a library argument of the same name (``--end-link``: ``end_link``).
_LIBRARY_FLAGS = ("--end-link", "--joint-ranges")

#: Largest magnitude of a --joint-ranges bound: far beyond any joint's travel (±16 turns), small enough that
#: sampled angles and their forward kinematics stay accurate.
MAX_JOINT_BOUND = 100.0


def _parser() -> Parser:
    p = Parser(prog="torchik study", description="Run the reference study's protocol and write its report.")
    p.add_argument("--robot", default="planar2r",
                   help=f"one of {', '.join(BUILTIN_ROBOTS)}, 'all' or the path of a URDF file")
    p.add_argument("--samples", type=int, default=2000, help="URDF robots: joint-uniform samples (default 2000)")
    p.add_argument("--joint-ranges", default=None, help='URDF robots: "lo:hi,lo:hi,..." in radians, one per '
                   "joint (numbers or multiples of pi such as -pi/2); default the URDF limits")
    p.add_argument("--end-link", default=None, help="URDF robots: the end-effector link (default the chain's leaf)")
    p.add_argument("--models", default=",".join(MODELS), help="comma-separated subset of " + ",".join(MODELS))
    p.add_argument("--runs", type=int, default=None, help="runs per grid point (default 10; 3 with --quick)")
    p.add_argument("--quick", action="store_true", help="small grids and few runs, for a smoke run")
    p.add_argument("--seed", type=seed, default=0, help="study seed; every (model, hp, run) seed derives from it")
    p.add_argument("--out", type=Path, default=Path("results"), help="output directory (default results/)")
    p.add_argument("--input-noise", default="", help="comma-separated std devs in metres of Gaussian noise added "
                   "to the training inputs, e.g. 0.001,0.005")
    p.add_argument("--jobs", type=int, default=None, help="worker processes for the fits (default: the CPU count, "
                   "at most 8; 1 with --quick, where starting workers costs more than it saves)")
    p.add_argument("--backend", choices=BACKENDS, default="local", help="where the cells are fitted: local "
                   "(--jobs processes) or ray (one Ray task per cell; needs the ray extra)")
    p.add_argument("--address", default=None, help="--backend ray: a running Ray cluster's address, e.g. "
                   "HEAD:6379 (default: start a Ray instance on this machine, on 127.0.0.1 only)")
    p.add_argument("--ray-timeout", type=float, default=CONNECT_TIMEOUT, help="--address: seconds the Ray cluster "
                   f"has to answer (default {CONNECT_TIMEOUT:g})")
    p.add_argument("--no-progress", action="store_true", help="no progress display (bar or lines)")
    p.add_argument("--quiet", action="store_true", help="no progress display and no status lines")
    p.add_argument("--no-baselines", action="store_true", help="do not fit the GP and MLP baselines")
    p.add_argument("--no-tuned", action="store_true", help="do not run the tuned variants of the models (extended "
                   "grids, 3 runs per column; tiny grids with --quick)")
    p.add_argument("--no-ard", action="store_true", help="do not fit the local models with the ARD input metric "
                   "selected on validation (configs/tuned_ard.yaml), once each on run 0's split")
    p.add_argument("--ard-selection", type=Path, default=None, help="the ARD selection file (default: the shipped "
                   "one, configs/tuned_ard.yaml)")
    p.add_argument("--overwrite", action="store_true", help="replace the results of other settings in the robot's "
                   "folder under --out (default: refuse; the same settings resume)")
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
    if d and float(d) == 0:
        raise ValueError(text)
    value = (float(k) if k not in ("", ".") else 1.0) * math.pi / (float(d) if d else 1.0)
    return -value if sign == "-" else value


def _joint_ranges(text: str) -> tuple[tuple[float, float], ...]:
    ranges = []
    for part in text.split(","):
        bounds = part.split(":")
        if len(bounds) != 2:
            raise UsageError(f"--joint-ranges: expected 'lo:hi' per joint, got {part.strip()!r} in {text!r}")
        try:
            lo, hi = _angle(bounds[0]), _angle(bounds[1])
        except ValueError as exc:
            raise UsageError(f"--joint-ranges: {str(exc)!r} is not a number or multiple of pi") from None
        if not (math.isfinite(lo) and math.isfinite(hi)) or lo > hi:
            raise UsageError(f"--joint-ranges: need finite lo <= hi, got {part.strip()!r}")
        if max(abs(lo), abs(hi)) > MAX_JOINT_BOUND:
            raise UsageError(f"--joint-ranges: bounds must lie within ±{MAX_JOINT_BOUND:g} (rad, or m for a "
                              f"prismatic joint), got {part.strip()!r}")
        ranges.append((lo, hi))
    return tuple(ranges)


def _urdf_robot(args) -> str:
    """Check a URDF ``--robot`` (loadable, ranges one per joint) before anything is written."""
    import torch

    from torchik.robots import load_robot

    try:
        robot = load_robot(args.robot, end_link=args.end_link)
    except (ValueError, TypeError, OSError) as exc:
        raise UsageError(f"--robot: {flag_message(exc, _LIBRARY_FLAGS)}") from None
    limits = robot.joint_limits
    if not bool(torch.isfinite(limits).all()) or bool((limits[:, 0] > limits[:, 1]).any()):
        raise UsageError(f"--robot: {args.robot} has joint limits that are not finite or have lower > upper: "
                          f"{limits.tolist()}")
    if robot.dof == 0:
        raise UsageError(f"--robot: {args.robot} has no movable joint")
    with torch.no_grad():
        x = robot.fk(limits.mean(dim=-1, keepdim=True).T.to(torch.float64))
    if not bool(torch.isfinite(x).all()):
        raise UsageError(f"--robot: forward kinematics of {args.robot} is not finite (a joint axis of 0 0 0 or a "
                          "NaN origin?)")
    if args.joint_ranges is not None:
        ranges = _joint_ranges(args.joint_ranges)
        if len(ranges) != robot.dof:
            raise UsageError(f"--joint-ranges: {robot.name} has {robot.dof} joints "
                              f"({', '.join(robot.joint_names)}), got {len(ranges)} ranges")
        args.joint_ranges = ranges
    if args.samples < 10:
        raise UsageError(f"--samples: need at least 10 samples, got {args.samples}")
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
    from torchik.study.registry import MODEL_NAMES

    robots = list(BUILTIN_ROBOTS) if args.robot == "all" else [args.robot]
    is_urdf = args.robot not in (*BUILTIN_ROBOTS, "all") and (args.robot.lower().endswith(".urdf")
                                                               or os.path.exists(args.robot))
    if args.robot != "all" and args.robot not in BUILTIN_ROBOTS and not is_urdf:
        raise UsageError(f"--robot: unknown robot {args.robot!r}; expected one of {', '.join(BUILTIN_ROBOTS)}, all, "
                          "or the path of a URDF file")
    if is_urdf:
        _urdf_robot(args)
    elif args.joint_ranges is not None or args.end_link is not None:
        raise UsageError("--joint-ranges and --end-link apply to URDF robots only; the built-ins use the study's "
                          "data sets")
    models = tuple(m.strip() for m in args.models.split(",") if m.strip())
    unknown = [m for m in models if m not in MODEL_NAMES]
    if unknown or not models:
        raise UsageError(f"--models: unknown model(s) {', '.join(unknown) or '(none given)'}; expected a subset of "
                          f"{','.join(MODEL_NAMES)}")
    if len(set(models)) != len(models):
        raise UsageError(f"--models: duplicate names in {args.models!r}")
    runs = args.runs if args.runs is not None else (3 if args.quick else 10)
    if runs < 1:
        raise UsageError(f"--runs: must be >= 1, got {runs}")
    jobs = args.jobs if args.jobs is not None else (1 if args.quick else max(1, min(os.cpu_count() or 1, 8)))
    if jobs < 1:
        raise UsageError(f"--jobs: must be >= 1, got {jobs}")
    if args.address is not None and args.backend != "ray":
        raise UsageError(f"--address: applies to --backend ray only, got --backend {args.backend}")
    if not (math.isfinite(args.ray_timeout) and args.ray_timeout > 0):
        raise UsageError(f"--ray-timeout: must be a positive number of seconds, got {args.ray_timeout}")
    try:
        noise = tuple(float(s) for s in args.input_noise.split(",") if s.strip())
    except ValueError:
        raise UsageError(f"--input-noise: expected comma-separated numbers, got {args.input_noise!r}") from None
    if any(not (s > 0 and math.isfinite(s)) for s in noise):
        raise UsageError(f"--input-noise: noise levels must be positive and finite, got {args.input_noise!r}")
    return args, robots, models, runs, noise, jobs


def main(argv: Sequence[str]) -> int:
    """Entry point of ``torchik study``.

    Args:
        argv: The arguments after ``study``.

    Returns:
        0 on success, 2 on a usage error or a study that cannot run (one ``torchik: error: ...`` line on stderr),
        130 after Ctrl-C (one ``torchik: interrupted: ...`` line; the finished cells stay in the cache).
    """
    return run(lambda: _main(list(argv)), _LIBRARY_FLAGS)


def _main(argv: list[str]) -> int:
    args, robots, models, runs, noise, jobs = _parse(argv)
    from torchik.study.backends import make_backend
    from torchik.study.outputs import writable_dir

    writable_dir(args.out)
    try:
        backend = make_backend(args.backend, jobs=jobs, address=args.address, timeout=args.ray_timeout)
    except ImportError as exc:  # --backend ray without the ray extra
        raise UsageError(str(exc)) from None
    try:
        return _run(args, robots, models, runs, noise, jobs, backend)
    except KeyboardInterrupt:
        # The backend is closed by now (no Ray process left); every finished cell is in the cache.
        raise KeyboardInterrupt(f"the cells fitted so far are kept under {str(args.out)!r}; the same command "
                                "resumes from them") from None


def _run(args, robots, models, runs, noise, jobs, backend) -> int:
    from torchik.robots import load_robot
    from torchik.study.config import StudyConfig
    from torchik.study.runner import run_study
    from torchik.study.splits import multi_valued_note

    with backend:  # one backend (one Ray instance) for every robot
        for robot in robots:
            cfg = StudyConfig(robot=robot, models=models, runs=runs, quick=args.quick, seed=args.seed, out=args.out,
                              input_noise=noise, progress=not (args.no_progress or args.quiet), status=not args.quiet, jobs=jobs,
                              samples=args.samples, baselines=not args.no_baselines, tuned=not args.no_tuned,
                              metric_variants=not args.no_ard, metric_selection=args.ard_selection,
                              joint_ranges=args.joint_ranges, end_link=args.end_link, backend=args.backend,
                              address=args.address, overwrite=args.overwrite)
            if robot not in BUILTIN_ROBOTS:
                note = multi_valued_note(load_robot(robot, end_link=args.end_link), cfg)
                if note:
                    print(f"torchik: warning: {note}", file=sys.stderr)
            # A library call that refuses these settings (too few samples for a model, a folder of other
            # settings) raises ValueError: the user's input, reported by run() as such.
            result = run_study(cfg, backend)
            results = result.summary
            best = results["ranking"][0]
            print(f"{results['robot']}: best {best} test MS {results['models'][best]['test_ms']:.4e} rad² -> "
                  f"{result.root}")
            print(f"report: {result.root / 'report.md'}")
    return 0
