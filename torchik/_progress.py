"""One progress display for every step of torchik that can take more than a few seconds.

The study's grid fit, :meth:`torchik.ik.PoseIK.fit`, the sibling table of ``solve_all`` and calibration report
through :class:`Progress`. Library calls are quiet unless asked (``progress=True``, or the study's
``StudyConfig.progress``); the command line asks unless ``--quiet``. On a terminal the display is a tqdm bar on
stderr; elsewhere (a log file, a CI job, a pipe) it is plain lines, ``<desc>: <done>/<total> <unit>s``, one when the
step starts, then at most one every ``every_s`` seconds, and a last one with the elapsed time.
"""

from __future__ import annotations

import sys
import time
from typing import TextIO

__all__ = ["Progress"]


class Progress:
    """Progress of ``total`` units of work, shown on ``file`` (default stderr) when ``enabled``.

    Args:
        total: Units of work (>= 0).
        desc: What is running, e.g. ``"PoseIK.fit ur5"``.
        enabled: Show anything at all (False: every method is a no-op).
        unit: The unit's name, e.g. ``"run"``.
        file: Where to write (default ``sys.stderr``, read when the display starts).
        every_s: Plain lines (not a terminal): the least seconds between two lines.

    Example:
        >>> import io
        >>> out = io.StringIO()
        >>> with Progress(2, "demo", file=out, every_s=0.0) as bar:
        ...     bar.update()
        ...     bar.update()
        >>> out.getvalue().splitlines()[:3]
        ['demo: 0/2 steps', 'demo: 1/2 steps', 'demo: 2/2 steps']
    """

    def __init__(self, total: int, desc: str, *, enabled: bool = True, unit: str = "step", file: TextIO | None = None,
                 every_s: float = 10.0) -> None:
        self.total, self.desc, self.unit, self.every_s = int(total), desc, unit, every_s
        self.done = 0
        self._bar = None
        self._file = None
        if not enabled:
            return
        self._file = sys.stderr if file is None else file
        self._start = self._last = time.monotonic()
        isatty = getattr(self._file, "isatty", None)
        if isatty is not None and isatty():
            try:
                from tqdm.auto import tqdm
            except ImportError:  # tqdm is a dependency; a broken install still gets the plain lines
                tqdm = None
            if tqdm is not None:
                self._bar = tqdm(total=self.total, desc=desc, unit=unit, file=self._file, leave=False)
                return
        self._line("")

    def _line(self, postfix: str) -> None:
        text = f"{self.desc}: {self.done}/{self.total} {self.unit}s" + (f" ({postfix})" if postfix else "")
        print(text, file=self._file, flush=True)

    def update(self, n: int = 1, postfix: str = "") -> None:
        """``n`` more units done; ``postfix`` says which (shown beside the count)."""
        if self._file is None:
            return
        self.done += n
        if self._bar is not None:
            self._bar.set_postfix_str(postfix, refresh=False)
            self._bar.update(n)
            return
        now = time.monotonic()
        if now - self._last >= self.every_s or self.done >= self.total:
            self._last = now
            self._line(postfix)

    def close(self) -> None:
        """End the display (the bar is removed; plain lines end with the elapsed time)."""
        if self._file is None:
            return
        if self._bar is not None:
            self._bar.close()
        else:
            print(f"{self.desc}: done in {time.monotonic() - self._start:.1f} s", file=self._file, flush=True)
        self._file = None

    def __enter__(self) -> "Progress":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
