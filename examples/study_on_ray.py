"""The study's protocol from Python, on this machine or on a Ray cluster.

Runs a quick study (small grids, 3 runs per column) of two models on the planar arm and prints the
selected settings, the test MS and where the report went. The same call runs the full protocol with
``quick=False``; ``--backend ray`` fits every (model, grid point) cell as a Ray task, on a Ray instance
started here (127.0.0.1 only) or, with ``--address HEAD:6379``, on a running cluster. Both backends give the
same numbers.

Run:  python examples/study_on_ray.py --out /tmp/torchik-results [--backend ray] [--address HEAD:6379]
"""

from __future__ import annotations

import argparse
from pathlib import Path

from torchik.study.backends import make_backend
from torchik.study.config import StudyConfig
from torchik.study.runner import run_study


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("results"), help="output folder (default results/)")
    parser.add_argument("--robot", default="planar2r", help="planar2r, puma560, hp6 or a URDF path")
    parser.add_argument("--models", default="RBFN,LWR", help="comma-separated models (default RBFN,LWR)")
    parser.add_argument("--backend", choices=("local", "ray"), default="local")
    parser.add_argument("--address", default=None, help="a running Ray cluster (default: start one here)")
    parser.add_argument("--full", action="store_true", help="the full protocol instead of the quick one")
    args = parser.parse_args(argv)

    cfg = StudyConfig(robot=args.robot, models=tuple(args.models.split(",")), quick=not args.full,
                      out=args.out, progress=False, figures=False, tensorboard=False, overwrite=True)
    # One backend can serve several studies (one Ray instance for every robot); `with` closes it.
    with make_backend(args.backend, address=args.address) as backend:
        result = run_study(cfg, backend)

    summary = result.summary
    for name in summary["ranking"]:
        model = summary["models"][name]
        print(f"{name:5s} selected {model['selected']}  test MS {model['test_ms']:.3e} rad²")
    print(f"report: {result.root / 'report.md'}")


if __name__ == "__main__":
    main()
