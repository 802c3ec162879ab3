"""The optional compiled kernels' common switch (numba, ``pip install torchik[fast]``).

:data:`AVAILABLE` says whether numba imports; :data:`ENV_ENABLED` whether the environment variable
``TORCHIK_NUMBA`` leaves the compiled paths on (any value but ``0``). Each compiled path keeps its own
``ENABLED`` switch, set from these two, so that a test can turn one off and check its fallback.
:func:`threads` is the thread count a parallel kernel may use: torch's intra-op setting, so that
``torch.set_num_threads(1)`` also makes the compiled kernels single-threaded.
"""

from __future__ import annotations

import os

try:  # the optional extra
    import numba
    from numba import njit, prange
except ImportError:  # pragma: no cover - exercised by the fallback tests through each path's ENABLED
    numba = njit = prange = None

__all__ = ["AVAILABLE", "ENV_ENABLED", "njit", "numba", "prange", "set_threads", "threads"]

AVAILABLE = numba is not None
"""Whether numba could be imported."""
ENV_ENABLED = AVAILABLE and os.environ.get("TORCHIK_NUMBA", "1") != "0"
"""Whether numba imports and ``TORCHIK_NUMBA`` is not ``0``."""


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
