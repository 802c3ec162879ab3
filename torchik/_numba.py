"""The optional compiled kernels' common switch (numba, ``pip install torchik[fast]``).

:data:`AVAILABLE` says whether numba imports; :data:`ENV_ENABLED` whether the environment variable
``TORCHIK_NUMBA`` leaves the compiled paths on (any value but ``0``). Each compiled path keeps its own
``ENABLED`` switch, set from these two, so that a test can turn one off and check its fallback.
:func:`threads` is the thread count a parallel kernel may use: torch's intra-op setting, so that
``torch.set_num_threads(1)`` also makes the compiled kernels single-threaded.
"""

from __future__ import annotations

import os
import warnings
from contextlib import contextmanager

_OFF = os.environ.get("TORCHIK_NUMBA", "1") == "0"
if _OFF:  # switched off: numba is never imported
    numba = prange = None
else:
    try:  # the optional extra
        import numba
        from numba import prange
    except ImportError:  # pragma: no cover - exercised by the fallback tests through each path's ENABLED
        numba = prange = None

__all__ = ["AVAILABLE", "BACKENDS", "ENV_ENABLED", "check_backend", "keep_torch_threads", "njit", "numba", "prange", "set_threads", "threads"]

AVAILABLE = numba is not None
"""Whether numba could be imported (False, without importing it, when ``TORCHIK_NUMBA=0``)."""
ENV_ENABLED = AVAILABLE and not _OFF
"""Whether numba imports and ``TORCHIK_NUMBA`` is not ``0``."""

_warned = False


def njit(*args, **options):
    """``numba.njit`` that still compiles where no cache can be written (a read-only installation and home).

    With ``cache=True`` numba needs a writable ``__pycache__`` beside the source, or a user cache directory
    (``NUMBA_CACHE_DIR``); where neither exists it refuses at decoration time. The kernels are then compiled in
    memory for each process instead, with one warning.
    """
    if args and callable(args[0]):
        return njit(**options)(args[0])

    def decorate(fn):
        global _warned
        try:
            return numba.njit(**options)(fn)
        except RuntimeError as err:
            if not options.get("cache") or "cannot cache" not in str(err):
                raise
            if not _warned:
                _warned = True
                warnings.warn(
                    f"torchik: numba cannot cache the compiled kernels here ({err}); they are compiled in memory "
                    "for each process (set NUMBA_CACHE_DIR to a writable folder to keep them)",
                    RuntimeWarning,
                    stacklevel=3,
                )
            return numba.njit(**{**options, "cache": False})(fn)

    return decorate


def threads() -> int:
    """Threads a parallel kernel may use: torch's setting, at most numba's pool (1 without numba)."""
    import torch

    return max(1, min(torch.get_num_threads(), numba.config.NUMBA_NUM_THREADS)) if AVAILABLE else 1


def set_threads() -> int:
    """Give numba's parallel kernels :func:`threads` threads and return that count."""
    count = threads()
    if AVAILABLE:
        numba.set_num_threads(count)
    return count


@contextmanager
def keep_torch_threads():
    """Around a numba ``parallel=True`` call: put torch's thread count back afterwards.

    numba's OpenMP threading layer can share torch's OpenMP runtime, and its first parallel launch sets that runtime's
    thread count to numba's pool size, which torch then reports as its own: a ``torch.set_num_threads(1)`` made
    before a K-means fit was silently undone (measured: 1 before, 2 after).
    """
    import torch

    before = torch.get_num_threads()
    try:
        yield
    finally:
        if torch.get_num_threads() != before:
            torch.set_num_threads(before)


BACKENDS = ("auto", "compiled", "torch")
"""The backend names of every part with a compiled path (pose IK, collision queries)."""


def check_backend(owner: str, value: object) -> str:
    """``value`` if it names a usable backend of :data:`BACKENDS`.

    Raises:
        ValueError: Naming ``owner``, for another name, or ``"compiled"`` without numba (or with ``TORCHIK_NUMBA=0``).
    """
    if value not in BACKENDS:
        raise ValueError(f"{owner}: backend must be one of {BACKENDS}, got {value!r}")
    if value == "compiled" and not ENV_ENABLED:
        why = "numba is not installed" if not AVAILABLE else "TORCHIK_NUMBA=0 switches it off"
        raise ValueError(f"{owner}: backend 'compiled' is unavailable ({why}); pip install 'torchik[fast]'")
    return value
