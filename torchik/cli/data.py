"""``torchik data`` (a summary table of the study's three data sets) and ``torchik figures`` (their PNG figures).

Each is a sub-parser of the ``torchik`` parser (:func:`add_commands`) whose ``func`` default takes the parsed
``argparse.Namespace`` and returns the exit status; torch is imported inside ``func`` only.
"""

from __future__ import annotations

import argparse

from torchik.cli.common import seed

__all__ = ["add_commands"]


def add_commands(subparsers) -> None:
    """Add ``data`` and ``figures`` to the ``torchik`` parser's ``subparsers``."""
    parser = subparsers.add_parser("data", help="summary table of the study's three data sets")
    parser.add_argument("--seed", type=seed, default=0, help="seed of the train/val/test split (default 0)")
    parser.set_defaults(func=_run_data)
    parser = subparsers.add_parser("figures", help="PNG figures of the data sets and their trajectories")
    parser.add_argument("--out", required=True, help="output folder (created if missing)")
    parser.set_defaults(func=_run_figures)


def _run_data(args: argparse.Namespace) -> int:
    from torchik.data import make_dataset, split
    from torchik.robots import BUILTIN_ROBOTS

    header = f"{'robot':<9} {'samples':>7} {'train/val/test':>14}  {'x range (m)':<44} joint range seen (rad)"
    print(header)
    print("-" * len(header))
    for name in BUILTIN_ROBOTS:
        data = make_dataset(name)
        train, val, test = split(data, seed=args.seed)
        lo, hi = data.x.min(dim=0).values, data.x.max(dim=0).values
        x_range = " ".join(f"[{a:+.3f},{b:+.3f}]" for a, b in zip(lo.tolist(), hi.tolist()))
        tlo, thi = data.theta.min(dim=0).values, data.theta.max(dim=0).values
        theta_range = " ".join(f"[{a:+.2f},{b:+.2f}]" for a, b in zip(tlo.tolist(), thi.tolist()))
        sizes = f"{len(train)}/{len(val)}/{len(test)}"
        print(f"{name:<9} {len(data):>7} {sizes:>14}  {x_range:<44} {theta_range}")
    return 0


def _run_figures(args: argparse.Namespace) -> int:
    from torchik.data import plot_datasets
    from torchik.study.outputs import writable_dir

    try:
        writable_dir(args.out)
        paths = plot_datasets(args.out)
    except OSError as exc:  # e.g. the disk filled up while writing
        raise ValueError(f"--out: cannot write to {args.out!r}: {exc.strerror or exc}") from None
    for path in paths:
        print(path)
    return 0
