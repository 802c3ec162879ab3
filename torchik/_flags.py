"""Error messages of library calls, worded for the command line.

The library names its Python arguments (``pass end_link``); a command-line user knows the flags
(``--end-link``). The command-line layer translates the message of an error it reports, so the library stays
free of command-line wording.
"""

from __future__ import annotations

import re
from collections.abc import Iterable

__all__ = ["flag_message"]


def flag_message(exc: BaseException, flags: Iterable[str]) -> str:
    """The message of ``exc`` on one line, each argument named by one of ``flags`` written as that flag.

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
