"""What every ``torchik`` command shares: the argument parser, the seed flag, and one way to end.

Every command runs its body through :func:`run`, which turns every way a command can end into its exit status:

* 0, or the status ``--help`` and argparse's own exits give;
* 2 and one ``torchik: error: ...`` line on stderr for a usage error (:class:`UsageError`, raised by
  :class:`Parser` for an argparse error) or a ``ValueError``, ``TypeError`` or ``OSError`` of the library, which
  raises those only for the user's input (a bad URDF, an existing output file, a full disk); the library's
  argument names in the message are written as the command's flags (:func:`flag_message`);
* 130 and one ``torchik: interrupted`` line after Ctrl-C; a command that keeps something says what in the
  ``KeyboardInterrupt`` it raises (``torchik study``: the finished cells). Whatever error follows a Ctrl-C is its
  consequence and ends the same way: an interrupt that lands inside a third-party import (numpy, scipy) can leave
  that module half-initialised, and the next use then fails with an unrelated ``RecursionError`` or ``ImportError``.

This module imports only the standard library and the torch-free :mod:`torchik.study.options`, so that
``torchik --help`` and every command's ``--help`` answer without importing torch.
"""

from __future__ import annotations

import argparse
import re
import signal
import sys
import threading
from collections.abc import Callable, Iterable

from torchik.study.options import MAX_SEED

__all__ = ["MAX_SEED", "Parser", "UsageError", "check_interrupt", "flag_message", "run", "seed"]


class UsageError(Exception):
    """A command line that cannot run: reported by :func:`run` as one error line, exit status 2."""


class Parser(argparse.ArgumentParser):
    """``argparse.ArgumentParser`` that raises :class:`UsageError` instead of printing the usage and exiting.

    The message names the parser's program (``torchik ik fit: ...``), except the top-level ``torchik`` one, whose
    name the error line already starts with. Its sub-parsers are of this class too (argparse's default).
    """

    def __init__(self, *args, **kwargs):
        # No abbreviated flags: a misspelt flag is reported as unknown, never taken for another one.
        kwargs.setdefault("allow_abbrev", False)
        super().__init__(*args, **kwargs)

    def error(self, message: str):
        raise UsageError(message if self.prog == "torchik" else f"{self.prog}: {message}")

    def parse_known_args(self, args=None, namespace=None):
        """argparse's, except that an unknown flag is reported first: argparse checks the required flags before it
        looks at the unknown ones, so ``--output x`` for ``--out x`` said that ``--out`` is required."""
        tokens = sys.argv[1:] if args is None else list(args)
        unknown = self._unknown_flags(tokens)
        if unknown:
            self.error(f"unrecognized arguments: {' '.join(unknown)}")
        return super().parse_known_args(tokens, namespace)

    def _unknown_flags(self, tokens: list[str]) -> list[str]:
        """The flags among ``tokens`` (up to ``--`` or this parser's sub-command) that no action of it takes."""
        commands = {c for a in self._actions if isinstance(a, argparse._SubParsersAction) for c in a.choices}
        unknown = []
        for token in tokens:
            if token == "--" or token in commands:
                break
            if (token.startswith("-") and token != "-" and not self._negative_number_matcher.match(token)
                    and token.split("=", 1)[0] not in self._option_string_actions):
                unknown.append(token)
        return unknown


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


_INTERRUPTED: list[int] = []
"""The Ctrl-C signals :func:`run`'s handler received during the command now running."""


def check_interrupt() -> None:
    """Raise ``KeyboardInterrupt`` if Ctrl-C came during this command, even where a third-party module swallowed it
    (a bare ``except:`` around an import): a command calls it before it writes its outputs."""
    if _INTERRUPTED:
        raise KeyboardInterrupt


def run(body: Callable[[], int], flags: Iterable[str] = ()) -> int:
    """Run a command's ``body`` and return its exit status (see the module's docstring).

    Args:
        body: The command; returns its exit status.
        flags: The command's flags that pass a library argument of the same name (see :func:`flag_message`).

    Returns:
        ``body()``'s status; 0 or argparse's status for ``--help``; 1 (the message printed) for a ``SystemExit``
        with a message; 2 for a usage or value error; 130 after Ctrl-C.
    """
    interrupted = _INTERRUPTED
    interrupted.clear()

    def on_interrupt(signum: int, frame: object) -> None:
        interrupted.append(signum)
        raise KeyboardInterrupt

    main = threading.current_thread() is threading.main_thread()
    previous = signal.signal(signal.SIGINT, on_interrupt) if main else None
    try:
        status = body()
        if interrupted:  # swallowed on the way (a bare ``except:`` in a third-party import)
            raise KeyboardInterrupt
        return status
    except SystemExit as exc:
        if exc.code is None or isinstance(exc.code, int):
            return int(exc.code or 0)
        print(exc.code, file=sys.stderr)
        return 1
    except KeyboardInterrupt as exc:
        print("torchik: interrupted" + (f": {exc}" if str(exc) else ""), file=sys.stderr)
        return 130
    except (UsageError, ValueError, TypeError, OSError) as exc:
        if interrupted:
            print("torchik: interrupted", file=sys.stderr)
            return 130
        print(f"torchik: error: {flag_message(exc, flags)}", file=sys.stderr)
        return 2
    except Exception:
        if interrupted:
            print("torchik: interrupted", file=sys.stderr)
            return 130
        raise
    finally:
        if main:
            signal.signal(signal.SIGINT, previous)
