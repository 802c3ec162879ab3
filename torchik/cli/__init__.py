"""Command-line interface: ``torchik <command>``, one module per command.

Commands:
    study     The reference study's whole comparative protocol, report and figures (:mod:`torchik.cli.study`).
    ik        Pose IK for serial arms: ``torchik ik fit`` (:mod:`torchik.cli.ik`).
    calibrate Identify an arm from measured poses and save the calibrated robot (:mod:`torchik.cli.calibrate`).
    view      The arm in a browser: target, branches, paths, scene, calibration (:mod:`torchik.cli.view`).
    fit, validate, test, predict
              One model on one robot from a YAML config, through the LightningCLI (:mod:`torchik.cli.lightning`).
    data      Summary table of the study's three data sets (:mod:`torchik.cli.data`).
    figures   PNG figures of the data sets and trajectories (``--out DIR``, :mod:`torchik.cli.data`).

:func:`main` hands the command line of a command with a module of its own (:data:`_DELEGATED`) to that module's
``main``, which parses it; ``data`` and ``figures`` are sub-parsers of the ``torchik`` parser itself. Every command
shares :mod:`torchik.cli.common`: the parser class, the ``--seed`` type and one way to end (exit status 2 and one
``torchik: error: ...`` line for a usage error, 130 and one ``torchik: interrupted`` line after Ctrl-C). To add a
command, write its module with a ``main(argv) -> int`` that runs its body through :func:`torchik.cli.common.run`,
and add it to :data:`_DELEGATED`. A module imports torch, Lightning and the rest of torchik inside its functions
only: ``torchik --help`` and every command's ``--help`` import neither torch nor Lightning.
"""

from __future__ import annotations

import importlib
import os
import signal
import sys
from collections.abc import Sequence

from torchik.cli.common import Parser, run
from torchik.cli.data import add_commands
from torchik.cli.lightning import SUBCOMMANDS

__all__ = ["build_parser", "main"]

#: The commands whose module parses its own command line: name -> (module of ``torchik.cli``, help line).
_DELEGATED: dict[str, tuple[str, str]] = {
    "study": ("study", "the reference study's protocol, report and figures (torchik study -h)"),
    "ik": ("ik", "fit and test a pose IK solver for a URDF (torchik ik fit -h)"),
    "calibrate": ("calibrate", "identify the arm from measured poses (torchik calibrate -h)"),
    "view": ("view", "show the arm in a browser, solved live (torchik view -h)"),
    **{name: ("lightning", f"LightningCLI {name} from a YAML config (torchik {name} -h)") for name in SUBCOMMANDS},
}


def build_parser() -> Parser:
    """The ``torchik`` argument parser: every command listed, ``data`` and ``figures`` parsed."""
    parser = Parser(prog="torchik", description="Learning robot inverse kinematics with local models.")
    subparsers = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name, (_, help_line) in _DELEGATED.items():
        # Listed for ``torchik --help``; main() hands these command lines over before this parser sees them.
        subparsers.add_parser(name, help=help_line)
    add_commands(subparsers)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``torchik`` console script.

    Args:
        argv: Arguments without the program name; ``None`` reads ``sys.argv``.

    Returns:
        The exit status: 0 on success, 2 with one ``torchik: error: ...`` line on stderr for an argument or value
        error, 130 with one ``torchik: interrupted`` line after Ctrl-C.
    """
    script = argv is None
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] in _DELEGATED:
        module = importlib.import_module(f"torchik.cli.{_DELEGATED[argv[0]][0]}")
        # The LightningCLI takes its subcommand as the first argument; the other commands take what follows it.
        status = module.main(argv if argv[0] in SUBCOMMANDS else argv[1:])
    else:
        status = run(lambda: _own(argv))
    if script and status == 130:
        _exit_interrupted()
    if script:
        # The command has finished and written its outputs: a Ctrl-C while the interpreter shuts down (which
        # resets Python's handlers to the default action) would otherwise kill the finished process (status -2).
        signal.signal(signal.SIGINT, signal.SIG_IGN)
    return status


def _exit_interrupted() -> None:
    """End the process with status 130 after Ctrl-C. A Ctrl-C that landed inside a C extension's import leaves
    CPython's "unhandled KeyboardInterrupt" flag set, and CPython would then end by raising SIGINT on itself
    (status -2 to the parent) however the interrupt was handled; the outputs are flushed and the process ends
    here instead. Only the console script does this: ``main([...])`` called from Python returns 130."""
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):
            pass
    os._exit(130)


def _own(argv: list[str]) -> int:
    args = build_parser().parse_args(argv)
    return args.func(args)
