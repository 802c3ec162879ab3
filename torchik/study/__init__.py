"""The reference study's comparative protocol: ``torchik study``.

Run it from the command line (``torchik study --robot planar2r --quick``) or from Python::

    from torchik.study import main
    main(["--robot", "planar2r", "--quick", "--out", "results"])

See :mod:`torchik.study.runner` for the protocol, :mod:`torchik.study.grids` for the grids and
:mod:`torchik.study.report` for the outputs.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from torchik.study.grids import MODEL_NAMES

__all__ = ["main", "ROBOTS"]

#: Robots the study runs on.
ROBOTS: tuple[str, ...] = ("planar2r", "puma560", "hp6")


class _UsageError(Exception):
    pass


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):  # one line, exit code 2 (argparse's convention)
        raise _UsageError(message)


def _parser() -> argparse.ArgumentParser:
    p = _Parser(prog="torchik study", description="Run the reference study's protocol and write its report.")
    p.add_argument("--robot", default="planar2r", help=f"one of {', '.join(ROBOTS)} or 'all'")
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


def _parse(argv: list[str]):
    args = _parser().parse_args(argv)
    robots = list(ROBOTS) if args.robot == "all" else [args.robot]
    if args.robot != "all" and args.robot not in ROBOTS:
        raise _UsageError(f"--robot: unknown robot {args.robot!r}; expected one of {', '.join(ROBOTS)}, all")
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
    from torchik.study.runner import StudyConfig, run_study

    try:
        args, robots, models, runs, noise, jobs = _parse(sys.argv[1:] if argv is None else list(argv))
    except _UsageError as exc:
        print(f"torchik study: error: {exc}", file=sys.stderr)
        return 2
    except SystemExit as exc:  # --help
        return int(exc.code or 0)
    for robot in robots:
        cfg = StudyConfig(robot=robot, models=models, runs=runs, quick=args.quick, seed=args.seed, out=args.out,
                          input_noise=noise, progress=not args.no_progress, jobs=jobs)
        results, _ = run_study(cfg)
        best = results["ranking"][0]
        print(f"{robot}: best {best} test MS {results['models'][best]['test_ms']:.4e} rad² -> "
              f"{Path(args.out) / results['robot']}")
    return 0
