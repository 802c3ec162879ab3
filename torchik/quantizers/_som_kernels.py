"""The SOM's numerical kernels: the online epoch loop (TorchScript), its threading, and exact squared distances.

Kept apart from :mod:`torchik.quantizers.som` (the map, its schedules and state) because they are the part
tuned for speed; see that module's docstring for why the online loop looks the way it does.
"""

from __future__ import annotations

import contextlib
import functools
import threading
import warnings
from typing import Optional

import torch
from torch import Tensor

from torchik._checks import warn

__all__ = ["online_epoch", "one_thread", "sq_distances"]


def _online_epoch_impl(coords: Tensor, table: Optional[Tensor], kernel: Tensor, xs: Tensor, w: Tensor) -> Tensor:
    # xs [R, T, d] in visiting order; w [R, d, Q], updated in place; coords [Q, 2] (long) the units' grid
    # coordinates and table [Q, Q] (long) their squared grid distances, or None for a map too large for one;
    # kernel [T, G], row t the step's eta(k) h as a function of the squared grid distance.
    # Every op writes into a buffer allocated once: at these sizes (R Q d of 100 to 10^4 elements) allocation
    # is a good part of an op's cost, and the loop is nothing but tiny ops.
    r, q = w.shape[0], w.shape[2]
    diff = torch.empty_like(w)
    sq = torch.empty_like(w)
    dist = torch.empty((r, q), dtype=w.dtype, device=w.device)
    win = torch.empty((r,), dtype=torch.long, device=w.device)
    cell = torch.empty((r, q), dtype=torch.long, device=w.device)
    pair = torch.empty((r, q, 2), dtype=torch.long, device=w.device)
    h = torch.empty((r, 1, q), dtype=w.dtype, device=w.device)
    h_rows = h.view(r, q)
    rows = kernel.unbind(0)
    for t, xt in enumerate(xs.unsqueeze(3).unbind(1)):
        torch.sub(xt, w, out=diff)
        torch.mul(diff, diff, out=sq)
        torch.sum(sq, 1, out=dist)
        torch.argmin(dist, -1, out=win)
        if table is not None:
            torch.index_select(table, 0, win, out=cell)
        else:
            # Integer arithmetic: the same squared distances as the table's, without its Q x Q memory.
            torch.sub(coords, coords.index_select(0, win).unsqueeze(1), out=pair)
            pair.mul_(pair)
            torch.sum(pair, -1, out=cell)
        torch.take(rows[t], cell, out=h_rows)
        w.addcmul_(h, diff)
    return w


@functools.cache
def online_epoch():
    # TorchScript takes the Python interpreter out of the per-update loop, which is most of an update's cost at
    # R = 1 (measured against the same loop run eagerly). It is deprecated in favour of torch.compile, which cannot
    # compile a sequential loop of tiny ops without unrolling it, so its deprecation warning is silenced
    # here; should scripting ever fail, the same loop runs eagerly, several times slower, and a warning says
    # so once (this function is cached). Compiled on first use.
    try:
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", category=DeprecationWarning)
            return torch.jit.script(_online_epoch_impl)
    except Exception as err:  # noqa: BLE001 - any failure to script means: run the plain function
        warn(
            f"SOM: TorchScript could not compile the online epoch loop ({type(err).__name__}: {err}); "
            "it runs eagerly, several times slower",
            RuntimeWarning,
        )
        return _online_epoch_impl


_thread_lock = threading.Lock()
_thread_users = 0
_saved_threads = 0


@contextlib.contextmanager
def one_thread():
    # An online epoch is thousands of tiny ops plus a few of 10^5 elements (the kernel table, the shuffle, the
    # finiteness check), which ATen splits over its threads. Waking a second thread costs more than such an op:
    # on a 2-core machine with one core busy (another process, or the study's parallel workers) an op of
    # 2 x 10^5 elements took 7-9 ms on two threads and 0.1-0.3 ms on one, a third of an epoch's time at
    # R = 1. The tiny ops are below ATen's grain size and run on one thread anyway.
    # The intra-op thread count is process-wide, so it is only lowered while the calling thread is the only
    # one alive: with other threads running, they might be doing large ops whose threads it would take away.
    # Nested and concurrent uses are counted, so the count is restored once, by the last one out.
    global _thread_users, _saved_threads
    with _thread_lock:
        switch = _thread_users > 0 or (threading.active_count() == 1 and torch.get_num_threads() > 1)
        if switch:
            if _thread_users == 0:
                _saved_threads = torch.get_num_threads()
                torch.set_num_threads(1)
            _thread_users += 1
    try:
        yield
    finally:
        if switch:
            with _thread_lock:
                _thread_users -= 1
                if _thread_users == 0:
                    torch.set_num_threads(_saved_threads)


def sq_distances(x: Tensor, w: Tensor, chunk_elems: int = 1 << 22) -> Tensor:
    """Squared distances from differences (not the ``|x|² - 2 x·w + |w|²`` expansion), chunked over ``B``.

    Exact to rounding, so winners agree with the online rule's own distances and with a brute-force argmin.

    Args:
        x: Points, one set per map. Shape ``[R, B, d]``.
        w: Prototypes. Shape ``[R, Q, d]``.

    Returns:
        Squared distances. Shape ``[R, B, Q]``.
    """
    r, b, d = x.shape
    q = w.shape[-2]
    step = max(1, chunk_elems // max(1, r * q))
    parts = []
    for s in range(0, b, step):
        xc = x[:, s : s + step]
        # A sum over the few coordinates in turn: much faster than a reduction over a tiny last dimension.
        acc = (xc[..., 0, None] - w[:, None, :, 0]).square()
        for j in range(1, d):
            acc += (xc[..., j, None] - w[:, None, :, j]).square()
        parts.append(acc)
    return torch.cat(parts, dim=1) if parts else x.new_zeros(r, 0, q)
