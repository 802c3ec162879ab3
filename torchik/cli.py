"""Command-line interface: ``torchik <subcommand>``.

Subcommands:
    study     The reference study's whole comparative protocol, report and figures (:mod:`torchik.study`).
    ik        Pose IK for serial arms: ``torchik ik fit`` (:mod:`torchik.ik_cli`).
    fit, validate, test, predict
              One model on one robot from a YAML config, through the LightningCLI (:mod:`torchik.lightning.cli`).
    data      Summary table of the study's three data sets.
    figures   PNG figures of the data sets and trajectories (``--out DIR``).

``study`` and the Lightning subcommands own their argument parsing; :func:`main` hands them the rest of the
command line. The Lightning subcommands' names live in :data:`torchik.lightning.commands.SUBCOMMANDS`, a module
that does not import Lightning: ``torchik --help``, ``torchik study --help`` and ``torchik ik --help`` import
neither Lightning nor torch.

``data`` and ``figures`` are each registered by one ``_add_<name>(subparsers)`` function that sets ``func`` (a
callable taking the parsed ``argparse.Namespace`` and returning an exit status) as the parser default; to add
such a subcommand, write one, import heavy dependencies inside its ``func`` only, and add it to
``_REGISTRARS`` under its name.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence


class _ArgumentError(Exception):
    pass


class _Parser(argparse.ArgumentParser):
    """argparse, with an argument error raised (and reported by :func:`main` as one line) instead of printed
    after the usage."""

    def error(self, message: str):
        raise _ArgumentError(message)


def _seed(text: str) -> int:
    from torchik.study.options import MAX_SEED

    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
    if not 0 <= value <= MAX_SEED:
        raise argparse.ArgumentTypeError(f"must lie in [0, 2**63 - 1], got {text}")
    return value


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


def _add_data(subparsers, name: str) -> None:
    parser = subparsers.add_parser(name, help="summary table of the study's three data sets")
    parser.add_argument("--seed", type=_seed, default=0, help="seed of the train/val/test split (default 0)")
    parser.set_defaults(func=_run_data)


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


def _add_figures(subparsers, name: str) -> None:
    parser = subparsers.add_parser(name, help="PNG figures of the data sets and their trajectories")
    parser.add_argument("--out", required=True, help="output folder (created if missing)")
    parser.set_defaults(func=_run_figures)


def _lightning_subcommands() -> tuple[str, ...]:
    from torchik.lightning.commands import SUBCOMMANDS

    return SUBCOMMANDS


def _add_delegated(subparsers, lightning: tuple[str, ...]) -> None:
    # Listed for ``torchik --help``; main() hands these command lines over before argparse sees them.
    subparsers.add_parser("study", help="the reference study's protocol, report and figures (torchik study -h)")
    subparsers.add_parser("ik", help="fit and test a pose IK solver for a URDF (torchik ik fit -h)")
    for name in lightning:
        subparsers.add_parser(name, help=f"LightningCLI {name} from a YAML config (torchik {name} -h)")


_REGISTRARS = {"data": _add_data, "figures": _add_figures}


def build_parser(*, with_lightning: bool = True) -> argparse.ArgumentParser:
    """The ``torchik`` argument parser with every registered subcommand.

    Args:
        with_lightning: List the Lightning subcommands (their names only; Lightning is not imported); ``main``
            leaves them out when the command is one of its own.
    """
    parser = _Parser(prog="torchik", description="Learning robot inverse kinematics with local models.")
    subparsers = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    _add_delegated(subparsers, _lightning_subcommands() if with_lightning else ())
    for name, add in _REGISTRARS.items():
        add(subparsers, name)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``torchik`` console script.

    Args:
        argv: Arguments without the program name; ``None`` reads ``sys.argv``.

    Returns:
        The exit status: 2 with one ``torchik: error: ...`` line on stderr for an argument error of ``data`` or
        ``figures`` (``study`` and the Lightning subcommands report their own the same way).
    """
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] == "study":
        from torchik.study import main as study_main

        return study_main(argv[1:])
    if argv and argv[0] == "ik":
        from torchik.ik_cli import main as ik_main

        return ik_main(argv[1:])
    own = bool(argv) and argv[0] in _REGISTRARS
    if argv and not own and argv[0] in _lightning_subcommands():
        from torchik.lightning.cli import main as lightning_main

        return lightning_main(argv)
    try:
        args = build_parser(with_lightning=not own).parse_args(argv)
        return args.func(args)
    except (_ArgumentError, ValueError) as exc:
        print(f"torchik: error: {' '.join(str(exc).split())}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
