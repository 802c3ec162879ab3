"""What every ``torchik`` command shares: the argument parser, the seed flag, and one way to end.

Every command runs its body through :func:`run`, which turns every way a command can end into its exit status:

* 0, or the status ``--help`` and argparse's own exits give;
* 2 and one ``torchik: error: ...`` line on stderr for a usage error (:class:`UsageError`, raised by
  :class:`Parser` for an argparse error) or a ``ValueError``, ``TypeError`` or ``OSError`` of the library, which
  raises those only for the user's input (a bad URDF, an existing output file, a full disk); the library's
  argument names in the message are written as the command's flags (:func:`flag_message`);
* 130 and one ``torchik: interrupted`` line after Ctrl-C; a command that keeps something says what in the
  ``KeyboardInterrupt`` it raises (``torchik study``: the finished cells).

This module imports only the standard library and the torch-free :mod:`torchik.study.options`, so that
``torchik --help`` and every command's ``--help`` answer without importing torch.
"""

from __future__ import annotations

import argparse
import re
import sys
from collections.abc import Callable, Iterable

from torchik.study.options import MAX_SEED

__all__ = ["MAX_SEED", "Parser", "UsageError", "flag_message", "run", "seed"]


class UsageError(Exception):
    """A command line that cannot run: reported by :func:`run` as one error line, exit status 2."""


class Parser(argparse.ArgumentParser):
    """``argparse.ArgumentParser`` that raises :class:`UsageError` instead of printing the usage and exiting.

    The message names the parser's program (``torchik ik fit: ...``), except the top-level ``torchik`` one, whose
    name the error line already starts with. Its sub-parsers are of this class too (argparse's default).
    """

    def error(self, message: str):
        raise UsageError(message if self.prog == "torchik" else f"{self.prog}: {message}")


def seed(text: str) -> int:
    """The ``--seed`` flag's type: an integer in [0, :data:`MAX_SEED`].

    Raises:
        argparse.ArgumentTypeError: If ``text`` is not such an integer.
    """
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
    if not 0 <= value <= MAX_SEED:
        raise argparse.ArgumentTypeError(f"must lie in [0, 2**63 - 1], got {text}")
    return value


def flag_message(exc: BaseException, flags: Iterable[str]) -> str:
    """The message of ``exc`` on one line, each argument named by one of ``flags`` written as that flag.

    The library names its Python arguments (``pass end_link``); a command-line user knows the flags
    (``--end-link``). The command line translates the message of an error it reports, so the library stays free
    of command-line wording.

    Args:
        exc: The error a library call raised.
        flags: The command's flags that pass a library argument of the same name, e.g. ``["--end-link"]``
            for ``end_link``.

    Returns:
        ``"load_robot: ... pass --end-link"`` for ``"load_robot: ... pass end_link"``. A name inside quotes
        (a link that happens to be called ``end_link``) is left as it is.
    """
    text = " ".join(str(exc).split()) or type(exc).__name__
    for flag in flags:
        name = flag.lstrip("-").replace("-", "_")
        text = re.sub(rf"(?<![\w'\"-]){re.escape(name)}(?![\w'\"-])", flag, text)
    return text


def run(body: Callable[[], int], flags: Iterable[str] = ()) -> int:
    """Run a command's ``body`` and return its exit status (see the module's docstring).

    Args:
        body: The command; returns its exit status.
        flags: The command's flags that pass a library argument of the same name (see :func:`flag_message`).

    Returns:
        ``body()``'s status; 0 or argparse's status for ``--help``; 1 (the message printed) for a ``SystemExit``
        with a message; 2 for a usage or value error; 130 after Ctrl-C.
    """
    try:
        return body()
    except SystemExit as exc:
        if exc.code is None or isinstance(exc.code, int):
            return int(exc.code or 0)
        print(exc.code, file=sys.stderr)
        return 1
    except KeyboardInterrupt as exc:
        print("torchik: interrupted" + (f": {exc}" if str(exc) else ""), file=sys.stderr)
        return 130
    except (UsageError, ValueError, TypeError, OSError) as exc:
        print(f"torchik: error: {flag_message(exc, flags)}", file=sys.stderr)
        return 2
